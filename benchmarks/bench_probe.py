"""How much of the rotation the layers the heads share hold: a linear readout at the object's centre.

For a train.py run (``--weights RUN``), each image of its training split and
of its held-out split is passed through the model without augmentation; the
feature vector of the first annotated object is read at the pyramid cell of
its box centre on every BiFPN level (the rotation head's inputs there:
5 levels x the BiFPN width). A ridge regression from these vectors to the
object's rotation matrix is fitted on the training images; its predictions,
projected to the nearest rotation, are scored by the rotation error
(degrees) on both splits. The constant guess (the projected mean of the
training rotations) is the floor; ``--at init`` gives the same readout of the
model's fresh random weights. The rotation head's own prediction, averaged
over the object's positive anchors, is scored on the same images, with its
spread (the mean angle of its rotations from their own mean: 0 for a head
that gives every image one rotation). A readout well below the head's error
says that the information is in the features and that the head does not use
it. The translation head's prediction, averaged over the same anchors, is
scored per camera axis (mm): its error across the image (x, y), in depth (z),
the depth's mean bias, and the slope of the predicted on the true depth (1:
it follows the depth; 0: one depth for every image). Where the errors lie: the head's
median rotation error and the share of images within 10, 15 and 30 degrees, and the
depth's error and bias in each third of the images by their true depth (near,
middle, far). Which head keeps the poses from ADD: the share of images whose
pose from the two heads (the same averages) passes ADD(-S) at 10 % of the
diameter, and the share that would pass with the true rotation (only the
translation's error left) or with the true translation (only the rotation's), over all
images and in each third by their true depth. How well the object's size in pixels is read:
by the box head (the side of its predicted box) and by the depth (the side an object of the true size
would have at the predicted depth), per third of the images by their true depth.

    python benchmark.py probe --weights RUN [--at best|last|init] [--ridge 10] [--json probe.json]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from benchmarks.run_diagnostics import (add_run_options, check_run, load_run, mean_rotation, nearest_rotations,
                                        single_object_images, write_results)
from eval.metrics import add, add_s, rotation_error


def ridge_readout(train_x, train_y, test_x, ridge):
    """Predictions for ``test_x`` of a ridge regression fitted on (train_x (N, D), train_y (N, K)).

    The features are standardised on the training set, a bias column is added (not penalised).
    """
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6

    def design(x):
        return np.c_[(x - mean) / std, np.ones(len(x))]

    a = design(train_x)
    penalty = ridge * np.eye(a.shape[1])
    penalty[-1, -1] = 0.0
    weights = np.linalg.solve(a.T @ a + penalty, a.T @ train_y)
    return design(test_x) @ weights


def readout_errors(train_x, train_r, test_x, test_r, ridge):
    """Mean rotation errors (degrees): the constant guess and the ridge readout, on the held-out and training sets.

    ``train_r``, ``test_r``: (N, 3, 3) true rotations.
    """
    train_y, constant = train_r.reshape(len(train_r), 9), mean_rotation(train_r)
    return {
        "constant_test": float(np.mean(rotation_error(np.repeat(constant[None], len(test_r), 0), test_r))),
        "readout_test": float(np.mean(rotation_error(
            nearest_rotations(ridge_readout(train_x, train_y, test_x, ridge)), test_r))),
        "readout_train": float(np.mean(rotation_error(
            nearest_rotations(ridge_readout(train_x, train_y, train_x, ridge)), train_r))),
    }


def _parser():
    parser = argparse.ArgumentParser(prog="python benchmark.py probe", description=__doc__.split("\n\n")[0])
    add_run_options(parser, "probe.json")
    parser.add_argument("--ridge", type=float, default=10.0, help="ridge penalty on standardised features (10)")
    return parser


def _features(model, generator, image_size, num_rotation_parameters):
    """Per image with one object, as arrays by name: ``features`` (N, levels x width), ``rotation`` (N, 3, 3,
    the true one), ``head`` (N, 3, 3, the head's rotation), ``translation`` (N, 2, 3: the true one and the
    head's, dataset units), ``anchors`` (N,: positive anchors), ``level`` (N,: the pyramid level that holds
    most of them, 0 for P3 to 4 for P7, -1 without one), ``label`` (N,: the object's class) and ``box_side``
    (N, 2: the side sqrt(w * h) of the true box and the mean of the predicted ones, network-input pixels).

    The features are read at the pyramid cell of the object's box centre; the head's rotation is the
    mean over the object's positive anchors of its prediction there (the rotation mean: the nearest
    rotation to the mean matrix).
    """
    vectors, rotations, heads, translations, anchors, main_levels, labels, sides = [], [], [], [], [], [], [], []
    levels_of = anchor_levels(generator.translation_anchors)
    for levels, images in single_object_images(model, generator, num_rotation_parameters):
        for n, image in enumerate(images):
            x0, y0, x1, y1 = image["box"]
            cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
            cells = []
            for level in levels:
                stride = image_size / level.shape[1]
                row, column = min(int(cy // stride), level.shape[1] - 1), min(int(cx // stride), level.shape[2] - 1)
                cells.append(level[n, row, column])
            vectors.append(np.concatenate(cells))
            rotations.append(image["rotation"])
            heads.append(image["run_head"])
            translations.append((image["translation"], image["run_translation"]))
            anchors.append(len(image["positive"]))
            main_levels.append(main_level(image["positive"], levels_of))
            labels.append(image["label"])
            sides.append((np.sqrt((x1 - x0) * (y1 - y0)), image["run_box_side"]))
    return {"features": np.array(vectors), "rotation": np.array(rotations), "head": np.array(heads),
            "translation": np.array(translations).reshape(-1, 2, 3), "anchors": np.array(anchors, np.int64),
            "level": np.array(main_levels, np.int64), "label": np.array(labels, np.int64),
            "box_side": np.array(sides, np.float64).reshape(-1, 2)}


def anchor_levels(translation_anchors):
    """(A,) pyramid level of each anchor, 0 for the finest (P3), from the generator's (A, 3) translation
    anchors (x, y, stride): the rank of its stride."""
    return np.unique(np.asarray(translation_anchors)[:, 2], return_inverse=True)[1].reshape(-1)


def main_level(positive, levels):
    """The level (0 for the first) of most of the ``positive`` anchor indices (the lower level on a tie), from
    each anchor's level ``levels`` (A,); -1 for none."""
    if len(positive) == 0:
        return -1
    return int(np.argmax(np.bincount(np.asarray(levels)[positive])))


def head_errors(head, truth):
    """The head's mean rotation error (degrees) against ``truth`` and its spread: the mean angle of its
    rotations from their own mean (0 for a head that gives every image the same rotation). Images
    without a positive anchor (NaN) are left out."""
    kept = np.isfinite(head).all(axis=(1, 2))
    head, truth = head[kept], truth[kept]
    mean = np.repeat(mean_rotation(head)[None], len(head), 0)
    return float(np.mean(rotation_error(head, truth))), float(np.mean(rotation_error(head, mean)))


def run(argv=None) -> dict:
    """The figures as a dict; raises ``BadInput`` for bad input."""
    from epose.apps.runs import BadInput
    from epose.core.cli import check_output_file

    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    if not args.ridge > 0:
        raise BadInput(f"--ridge must be > 0, got {args.ridge}")
    check_run(args.weights)
    if args.json is not None:
        check_output_file(args.json, "--json", "probe.json")

    from epose.apps.training.run import create_generators
    from epose.core.config import ROTATION_PARAMETERS
    from eval.generator_view import GeneratorView

    train_args, model = load_run(args.weights, args.at)
    # The images as they are: each is read by its index, so the training split's shuffling does not matter.
    generators = create_generators(train_args, augment=False)
    splits = {name: _features(model, generators[split], train_args.image_size,
                              ROTATION_PARAMETERS[train_args.rotation])
              for name, split in (("test", "validation"), ("train", "train"))}
    train, test = splits["train"], splits["test"]
    figures = readout_errors(train["features"], train["rotation"], test["features"], test["rotation"], args.ridge)
    for name, split in splits.items():
        figures[f"head_{name}"], figures[f"head_spread_{name}"] = head_errors(split["head"], split["rotation"])
    view = GeneratorView(generators["validation"])
    by_split = {name: _split_figures(split, view) for name, split in splits.items()}
    return {"weights": str(args.weights), "at": args.at, "ridge": args.ridge, "train_images": len(train["features"]),
            "test_images": len(test["features"]), "feature_size": int(train["features"].shape[1]),
            "rotation_error_deg": figures,
            **{figure: {name: by_split[name][figure] for name in splits} for figure in by_split["test"]},
            "json": args.json}


def _split_figures(split, view):
    """The figures of one split (``_features``'s arrays), by name; ``view``: the run's
    ``eval.generator_view.GeneratorView`` (the points, diameters and symmetries ADD(-S) scores)."""
    truth, head = split["translation"][:, 0], split["translation"][:, 1]
    thresholds = {label: POSE_THRESHOLD * diameter for label, diameter in view.diameters.items()}
    return {"head_rotation_distribution": rotation_distribution(split["head"], split["rotation"]),
            "translation_error": translation_errors(truth, head),
            "depth_bands": depth_bands(truth, head, split["anchors"]),
            "depth_levels": depth_levels(truth, head, split["level"]),
            "size_reading": size_reading(truth, head, split["box_side"]),
            "pose_limits": pose_limits(split["rotation"], split["head"], truth, head, split["label"], view.points,
                                       thresholds, view.symmetric())}


# Rotation errors (degrees) whose share of images the probe reports: ADD at 10 % of the diameter
# needs about the first of them.
ROTATION_MARKS = (10, 15, 30)
# ADD(-S)'s threshold in the pose limits, a share of the object's diameter (the learning benchmark's).
POSE_THRESHOLD = 0.1
DEPTH_BANDS = ("near", "middle", "far")


def rotation_distribution(head, truth):
    """Where the head's rotation errors lie: their median (degrees) and the share of images within each of
    ``ROTATION_MARKS`` degrees (``within_10``, ...). Images without a positive anchor (NaN) are left out."""
    kept = np.isfinite(head).all(axis=(1, 2))
    errors = rotation_error(head[kept], truth[kept])
    return {"median": float(np.median(errors)),
            **{f"within_{mark}": float(np.mean(errors <= mark)) for mark in ROTATION_MARKS}}


def _depth_errors(truth, head, kept=True):
    """(kept (N,) bool, true depths, depth errors predicted - true) of the images with a prediction (not NaN)
    and ``kept``."""
    kept = np.isfinite(head).all(axis=1) & kept
    return kept, np.asarray(truth, np.float64)[kept, 2], (np.asarray(head, np.float64) - truth)[kept, 2]


def _depth_group(depth, error, part):
    """A group of images' true depths' ``range`` (min, max), ``images``, mean absolute depth error ``z`` and
    ``z_bias``; ``part`` indexes ``depth`` and ``error``."""
    return {"range": [float(depth[part].min()), float(depth[part].max())], "images": int(np.size(depth[part])),
            "z": float(np.abs(error[part]).mean()), "z_bias": float(error[part].mean())}


def depth_thirds(depth) -> dict:
    """{band: indices into ``depth`` (N,)} of each third of the images by their true depth
    (``DEPTH_BANDS``: near to far; ties keep their order)."""
    order = np.argsort(depth, kind="stable")
    return dict(zip(DEPTH_BANDS, np.array_split(order, len(DEPTH_BANDS))))


def depth_bands(truth, head, anchors):
    """The depth's error in each third of the images by their true depth (``DEPTH_BANDS``: near to far):
    per band its true depths' ``range`` (min, max), ``images``, mean absolute depth error ``z`` and
    ``z_bias`` (predicted - true), dataset units, and the median of the images' positive ``anchors``
    (``anchors``: (N,), the weight of each image in a pose loss averaged over anchors). A head that
    shrinks every depth towards the near objects' shows a bias that grows with the depth. Images
    without a positive anchor (NaN) are left out."""
    kept, depth, error = _depth_errors(truth, head)
    anchors = np.asarray(anchors)[kept]
    bands = {}
    for name, part in depth_thirds(depth).items():
        if len(part) == 0:
            bands[name] = {"range": None, "images": 0, "z": None, "z_bias": None, "anchors": None}
            continue
        bands[name] = dict(_depth_group(depth, error, part), anchors=float(np.median(anchors[part])))
    return bands


def depth_levels(truth, head, levels):
    """The depth's error by the pyramid level that holds most of an image's positive anchors (``levels``:
    (N,), 0 for P3, -1 without one): per level present (``"P3"``, ...) its ``images``, true depths'
    ``range`` (min, max), mean absolute depth error ``z`` and ``z_bias`` (predicted - true), dataset
    units. A head shared by the levels that told depth from the level would have a bias per level."""
    levels = np.asarray(levels)
    kept, depth, error = _depth_errors(truth, head, levels >= 0)
    levels = levels[kept]
    return {f"P{level + 3}": _depth_group(depth, error, levels == level) for level in np.unique(levels)}


def size_reading(truth, head, sides):
    """How well the box head and the translation head's depth read the object's size in pixels, in each
    third of the images by their true depth (``DEPTH_BANDS``: near to far) and over all (``all``).

    The depth is told from the object's apparent size: an object of true box side s (network-input
    pixels) at depth z, put at the predicted depth z', would look s * z / z' large. Per group:
    ``images``, the true box's mean side ``side``, the box head's mean absolute side error ``box_px``
    and relative error ``box_relative`` (|s' / s - 1|), and the depth's as the same two figures,
    ``depth_px`` (|s * z / z' - s|) and ``depth_relative`` (|z' / z - 1|). A box head that reads the
    size better than the depth does is what ``--depth box`` builds on.

    Args:
        truth, head: (N, 3) translations, dataset units. sides: (N, 2) the true box's side and the
            predicted boxes' mean side, network-input pixels.
    Images without a prediction (NaN) or a non-positive predicted depth are left out.
    """
    truth, head, sides = (np.asarray(a, np.float64) for a in (truth, head, sides))
    kept = np.isfinite(head).all(axis=1) & np.isfinite(sides).all(axis=1) & (head[:, 2] > 0)
    z, z_head, side, side_head = truth[kept, 2], head[kept, 2], sides[kept, 0], sides[kept, 1]

    def group(part):
        if len(part) == 0:
            return {"images": 0, **dict.fromkeys(("side", "box_px", "box_relative", "depth_px", "depth_relative"))}
        return {"images": int(len(part)), "side": float(side[part].mean()),
                "box_px": float(np.abs(side_head[part] - side[part]).mean()),
                "box_relative": float(np.abs(side_head[part] / side[part] - 1.0).mean()),
                "depth_px": float(np.abs(side[part] * z[part] / z_head[part] - side[part]).mean()),
                "depth_relative": float(np.abs(z_head[part] / z[part] - 1.0).mean())}

    return {"all": group(np.arange(len(z))), **{band: group(part) for band, part in depth_thirds(z).items()}}


def pose_limits(truth_r, head_r, truth_t, head_t, labels, points, thresholds, symmetric):
    """Which head keeps the poses from ADD(-S): the share of images whose pose passes it with the heads'
    rotation and translation (``heads``), with the true rotation and the head's translation
    (``true_rotation``: only the translation's error), and with the head's rotation and the true
    translation (``true_translation``: only the rotation's error); ``images`` counted. The same
    shares in each third of the images by their true depth (``depth_bands``, ``DEPTH_BANDS``: near
    to far), where a depth read from the object's size in pixels gets harder with the distance.

    Args:
        truth_r, head_r: (N, 3, 3) rotations. truth_t, head_t: (N, 3) translations, dataset units.
        labels: (N,) class of each image's object. points: {class: (P, 3) model points, dataset units}.
        thresholds: {class: ADD(-S)'s threshold, dataset units}. symmetric: {class: bool} (ADD-S if so).
    Images without a prediction (NaN) are left out; the shares are None without any image.
    """
    head_r, head_t = np.asarray(head_r, np.float64), np.asarray(head_t, np.float64)
    truth_t = np.asarray(truth_t, np.float64)
    kept = np.isfinite(head_r).all(axis=(1, 2)) & np.isfinite(head_t).all(axis=1)
    labels = np.asarray(labels).reshape(-1)
    passed = {name: np.zeros(len(labels), dtype=bool) for name in ("heads", "true_rotation", "true_translation")}
    for label in np.unique(labels[kept]):
        part = kept & (labels == label)
        distance = add_s if symmetric.get(int(label), False) else add
        R, t, Rp, tp = truth_r[part], truth_t[part], head_r[part], head_t[part]
        threshold, model = thresholds[int(label)], points[int(label)]
        for name, (rotation, translation) in (("heads", (Rp, tp)), ("true_rotation", (R, tp)),
                                              ("true_translation", (Rp, t))):
            passed[name][part] = np.atleast_1d(distance(rotation, translation, R, t, model)) < threshold

    def shares(rows):
        return {"images": len(rows), **{name: float(np.mean(values[rows])) if len(rows) else None
                                        for name, values in passed.items()}}

    rows = np.flatnonzero(kept)
    return dict(shares(rows), depth_bands={band: shares(rows[part])
                                           for band, part in depth_thirds(truth_t[rows, 2]).items()})


def translation_errors(truth, head):
    """The head's translation error against ``truth`` ((N, 3) each, camera frame, dataset units), images
    without a positive anchor (NaN) left out: the mean absolute error per axis (``x``, ``y``, ``z``), the
    mean distance, the depth's mean bias (``z_bias``: predicted - true) and ``depth_slope``, the
    least-squares slope of the predicted on the true depth (1: it follows the depth, 0: a constant)."""
    kept = np.isfinite(head).all(axis=1)
    truth, head = np.asarray(truth, np.float64)[kept], np.asarray(head, np.float64)[kept]
    error = head - truth
    spread = np.var(truth[:, 2])
    slope = float(np.cov(head[:, 2], truth[:, 2], bias=True)[0, 1] / spread) if spread > 0 else float("nan")
    x, y, z = np.abs(error).mean(axis=0)
    return {"x": float(x), "y": float(y), "z": float(z), "distance": float(np.linalg.norm(error, axis=1).mean()),
            "z_bias": float(error[:, 2].mean()), "depth_slope": slope}


def main(argv=None):
    """Prints the figures and writes the JSON; returns 0 (bad input raises ``BadInput``: exit 2 in benchmark.py)."""
    results = run(argv)
    errors = results["rotation_error_deg"]
    print(f"{results['weights']} ({results['at']}): {results['feature_size']} features at the object's centre, "
          f"ridge {results['ridge']:g}, {results['train_images']} training / {results['test_images']} held-out images")
    print(f"rotation error (deg): constant guess {errors['constant_test']:.1f} held out; linear readout "
          f"{errors['readout_test']:.1f} held out, {errors['readout_train']:.1f} on the training images; "
          f"the rotation head {errors['head_test']:.1f} held out, {errors['head_train']:.1f} on the training images "
          f"(its rotations {errors['head_spread_test']:.1f} deg from their mean)")
    for split, name in (("test", "held out"), ("train", "on the training images")):
        t = results["translation_error"][split]
        print(f"translation error {name} (dataset units): x {t['x']:.1f}, y {t['y']:.1f}, z {t['z']:.1f}, "
              f"distance {t['distance']:.1f}; depth bias {t['z_bias']:+.1f}, depth slope {t['depth_slope']:.2f}")
        spread = results["head_rotation_distribution"][split]
        print(f"  rotation head {name}: median {spread['median']:.1f} deg; within "
              + ", ".join(f"{mark} deg {spread[f'within_{mark}']:.0%}" for mark in ROTATION_MARKS))
        bands = results["depth_bands"][split].items()
        print("  depth " + "; ".join(
            f"{band} ({values['range'][0]:.0f}-{values['range'][1]:.0f}): error {values['z']:.1f}, "
            f"bias {values['z_bias']:+.1f}, {values['anchors']:.0f} positive anchors"
            for band, values in bands if values["images"]))
        print("  depth by the pyramid level of most positive anchors: " + "; ".join(
            f"{level} {values['images']} images ({values['range'][0]:.0f}-{values['range'][1]:.0f}): "
            f"error {values['z']:.1f}, bias {values['z_bias']:+.1f}"
            for level, values in results["depth_levels"][split].items()))
        print("  the object's size in pixels, read by the box head / by the depth: " + "; ".join(
            f"{band} (side {values['side']:.1f} px) {values['box_px']:.2f} / {values['depth_px']:.2f} px"
            for band, values in results["size_reading"][split].items() if values["images"]))
        limits = results["pose_limits"][split]
        if limits["images"]:
            print(f"  ADD(-S) at {POSE_THRESHOLD:.0%} of the diameter of the heads' averaged pose: "
                  f"{limits['heads']:.1%}; with the true rotation {limits['true_rotation']:.1%}, "
                  f"with the true translation {limits['true_translation']:.1%}")
            print("    by depth: " + "; ".join(
                f"{band} {values['heads']:.1%} / {values['true_rotation']:.1%} / {values['true_translation']:.1%}"
                for band, values in limits["depth_bands"].items() if values["images"]))
    write_results(results, results.pop("json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
