"""Speed of the evaluation metrics.

1. ADD-S of one detection with a 5,000-point model: the KD-tree implementation
   (eval.metrics.add_s) against brute-force pairwise distances in the same run
   (goal: >= 20x faster), as the ratio of medians.
2. The metric part of an evaluation of 1,000 detections (everything after the
   network: IoU matching per image, ADD, ADD-S, rotation, translation and 2D
   projection errors, aggregation; goal < 2 s).

Run: python benchmarks/bench_metrics.py [--points 5000] [--detections 1000] [--repeats 15]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.timing import time_calls  # noqa: E402
from eval.aggregate import Thresholds, aggregate  # noqa: E402
from eval.evaluate import _ClassAccumulator  # noqa: E402
from eval.matching import match_detections  # noqa: E402
from epose.core.geometry import axis_angle_to_matrix, transform_points  # noqa: E402
from eval.metrics import add_s, add_s_brute_force  # noqa: E402

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def surface_points(count, rng):
    """Points on an ellipsoid surface of 100 x 80 x 60 mm (a Linemod-sized object)."""
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return directions * [50.0, 40.0, 30.0]


def perturbed_poses(count, rng, degrees=5.0, millimetres=10.0):
    """Ground-truth poses and predictions off by about `degrees` and `millimetres`."""
    gt_vectors = rng.normal(size=(count, 3))
    R_gt = axis_angle_to_matrix(gt_vectors)
    axes = rng.normal(size=(count, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R_pred = axis_angle_to_matrix(axes * np.radians(degrees)) @ R_gt
    t_gt = rng.normal(size=(count, 3)) * [50, 50, 0] + [0, 0, 1000]
    offsets = rng.normal(size=(count, 3))
    t_pred = t_gt + offsets / np.linalg.norm(offsets, axis=1, keepdims=True) * millimetres
    return R_pred, t_pred, R_gt, t_gt


def naive_pairwise(R_pred, t_pred, R_gt, t_gt, points, block=500):
    """ADD-S from the (P, P) matrix of point distances, as a plain numpy user writes it."""
    pred = transform_points(points, R_pred, t_pred)
    gt = transform_points(points, R_gt, t_gt)
    nearest = [np.linalg.norm(gt[s : s + block, None] - pred[None], axis=-1).min(axis=1)
               for s in range(0, len(gt), block)]
    return float(np.concatenate(nearest).mean())


def bench_single(points, repeats, rng):
    R_pred, t_pred, R_gt, t_gt = (a[0] for a in perturbed_poses(1, rng))
    args = (R_pred, t_pred, R_gt, t_gt, points)
    fast = add_s(*args)
    assert np.isclose(fast, add_s_brute_force(*args)) and np.isclose(fast, naive_pairwise(*args))
    # Interleaved rounds, so that a change in the machine's load hits all three alike.
    samples = {"kd": [], "gemm": [], "naive": []}
    for _ in range(max(3, repeats // 3)):
        samples["kd"].append(time_calls(lambda: add_s(*args), runs=3, warmup=1)["median"])
        samples["gemm"].append(time_calls(lambda: add_s_brute_force(*args), runs=3, warmup=0)["median"])
        samples["naive"].append(time_calls(lambda: naive_pairwise(*args), runs=1, warmup=0)["median"])
    kd, gemm, naive = (statistics.median(samples[key]) for key in ("kd", "gemm", "naive"))
    print(f"ADD-S, one detection, {len(points)} points (ADD-S = {fast:.3f} mm):")
    print(f"  KD-tree (eval.metrics.add_s)              median {kd * 1e3:8.2f} ms")
    print(f"  brute force, matrix product (P x P)       median {gemm * 1e3:8.2f} ms   ratio {gemm / kd:6.1f}x")
    print(f"  brute force, pairwise differences (P x P) median {naive * 1e3:8.2f} ms   ratio {naive / kd:6.1f}x")
    return gemm / kd, naive / kd


def evaluation_metric_part(points_by_class, num_detections, rng):
    """Matching, errors and aggregation of num_detections, one detection per image."""
    labels = sorted(points_by_class)
    poses = perturbed_poses(num_detections, rng)
    image_labels = rng.integers(0, len(labels), size=num_detections)
    gt_boxes = np.array([[100.0, 100.0, 200.0, 180.0]])
    det_boxes = gt_boxes + rng.normal(size=(num_detections, 4)) * 3.0

    start = time.perf_counter()
    accumulators = {label: _ClassAccumulator() for label in labels}
    for i in range(num_detections):
        acc = accumulators[labels[image_labels[i]]]
        acc.num_annotations += 1
        found = match_detections(det_boxes[i : i + 1], [0.9], gt_boxes, 0.5)
        acc.scores.append(np.array([0.9]))
        acc.true_positives.append(found.true_positives)
        if found.true_positives[0]:
            acc.pred_axis_angle.append(_axis_angle(poses[0][i]))
            acc.pred_t.append(poses[1][i])
            acc.pred_scale.append(np.ones(3))
            acc.gt_axis_angle.append(_axis_angle(poses[2][i]))
            acc.gt_t.append(poses[3][i])
            acc.gt_scale.append(np.ones(3))
            acc.camera.append(K)
    class_matches = {label: acc.matches(points_by_class[label], False, False)
                     for label, acc in accumulators.items()}
    result = aggregate(class_matches, {label: 120.0 for label in labels}, {labels[-1]: True}, Thresholds())
    return time.perf_counter() - start, result


def _axis_angle(R):
    import cv2

    return cv2.Rodrigues(R)[0].ravel()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=5000)
    parser.add_argument("--detections", type=int, default=1000)
    parser.add_argument("--classes", type=int, default=13)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"numpy {np.__version__}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    points = surface_points(args.points, rng)
    bench_single(points, args.repeats, rng)

    models = {label: surface_points(args.points, rng) for label in range(args.classes)}
    times = []
    for _ in range(3):
        seconds, result = evaluation_metric_part(models, args.detections, rng)
        times.append(seconds)
    overall = result["overall"]
    print(f"Metric part of an evaluation: {args.detections} detections, {args.classes} classes of "
          f"{args.points}-point models, errors about 5 deg / 10 mm:")
    print(f"  median {statistics.median(times):.3f} s over {len(times)} runs "
          f"({', '.join(f'{t:.3f}' for t in times)}); "
          f"{statistics.median(times) / args.detections * 1e3:.2f} ms per detection")
    print(f"  (ADD(-S) {overall['ADD(-S)']:.3f}, mean ADD-S error {overall['mean_ADD-S_error']:.2f} mm, "
          f"{overall['num_matched']} matched)")


if __name__ == "__main__":
    main()
