"""End-to-end runtime of phi-0 models in Keras, ONNX Runtime, TFLite and OpenVINO, as the original's benchmark_runtime.py.

For EfficientPose phi 0, ePose phi 0 (BatchNorm heads, scale subnet) and the
detector alone (backbone, BiFPN, box and class nets), in each runtime:
preprocessing (resize/normalise a 640x480 RGB image, camera vector),
network, postprocessing (NMS where it is outside the graph, boxes to original
pixels, axis-angle to matrices, JSON records) and end to end, batch 1, median,
min and max, each also as a ratio to ``keras.applications.EfficientNetB0``
at 512 (Keras, compiled ``tf.function``) measured in the same run: timed
alternately with each row (paired, in blocks of 5 calls after an untimed
one), because a shared machine's load changes within a run and ONNX Runtime
suffers more from it than TensorFlow.
Goal (issue 6): ONNX Runtime end to end at phi 0 at most 0.8x the B0 line.
Goals (issue 14): OpenVINO f32 end to end no slower than ONNX Runtime f32;
EfficientPose end to end at most 0.45x the B0 line in the fastest precision
whose held-out ADD(-S) stays within 1 point of f32 (``benchmark.py precision``).

OpenVINO runs the IR of ``python -m efficientpose.export --format openvino``
in each precision: ``openvino-f32``, ``openvino-bf16`` (only on a CPU whose
OpenVINO plugin reports BF16; the row is skipped elsewhere) and
``openvino-int8``, calibrated on ``--calibration-images`` random images
preprocessed as inference does (latency does not depend on what the
calibration saw; accuracy is ``benchmark.py precision``'s). The detector
alone has no OpenVINO rows.

ONNX Runtime runs twice: ``onnxruntime-spin`` as ``ExportedModel`` loads it
by default, which is ONNX Runtime's own default (worker threads spin between
operators: faster on cores of their own, much slower beside a busy process),
and ``onnxruntime`` with ``spin=False`` (``inference.py --no-spin``: workers
sleep between operators, the safe choice on a shared machine).

Exports use ``epose.apps.export``: NMS in the graph for Keras and ONNX,
in numpy for TFLite and for the detector. Weights are random unless
``--weights`` gives a trained phi-0 file (then random scores leave no
detection above 0.5 and postprocessing measures its fixed cost only).

``--profile`` adds, for each OpenVINO row, where its network's time goes:
OpenVINO's per-node counters over ``--runs`` further calls of the same IR
(compiled again with the counters on), summed by node type and kernel, and by
the precision each kernel computes in.

    python benchmark.py runtime [--runs 15] [--runtimes keras,onnxruntime,tflite,openvino-f32,openvino-int8]
        [--int8-ignore REGEX] [--profile] [--json runtime.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import tempfile

import numpy as np

from benchmarks.timing import time_interleaved

OPENVINO_RUNTIMES = ("openvino-f32", "openvino-bf16", "openvino-int8")
RUNTIMES = ("keras", "onnxruntime", "onnxruntime-spin", "tflite", *OPENVINO_RUNTIMES)
CALIBRATION_IMAGES = 32
# Consecutive timed calls of one row before the paired baseline's turn (see time_interleaved).
BLOCK = 5
VARIANTS = {
    "EfficientPose": dict(),
    "ePose (BN, scale subnet)": dict(scale_subnet=True, norm="batch"),
    "detector only": "detector",
}
STAGES = ("preprocessing", "network", "postprocessing", "end to end")
SCORE_THRESHOLD = 0.5


def _image(seed=0):
    """(480, 640, 3) uint8 RGB, Linemod's image size."""
    return np.random.default_rng(seed).integers(0, 255, (480, 640, 3), dtype=np.uint8)


def detector_model(model):
    """keras.Model image (B, S, S, 3) -> {boxes (B, A, 4) clipped input pixels, classification (B, A, C)}."""
    import keras

    prediction = model.prediction
    image = prediction.inputs[0]
    boxes = prediction.get_layer("clipped_boxes").output
    classification = model.training.get_layer("classification").output
    return keras.Model(image, {"boxes": boxes, "classification": classification}, name="detector")


def _keras_network(graph, with_camera):
    import tensorflow as tf

    call = tf.function(lambda *x: graph(list(x) if with_camera else x[0], training=False), reduce_retracing=True)
    if with_camera:
        names = ("boxes", "scores", "labels", "rotations", "translations", "scalings")

        def run(image, camera):
            return {n: np.asarray(o) for n, o in zip(names, call(image, camera))}
    else:
        def run(image, camera):
            return {n: np.asarray(o) for n, o in call(image).items()}
    return run


def _detector_export(detector, runtime, folder):
    """(image, camera) -> dict runner of the detector in ONNX Runtime or TFLite."""
    import tensorflow as tf

    from epose.apps.export_writers import write_onnx, write_tflite
    from epose.apps.runtime import onnx_session, tflite_interpreter

    size = int(detector.inputs[0].shape[1])
    signature = [tf.TensorSpec((1, size, size, 3), tf.float32, name="image")]

    def serve(image):
        return {k: tf.identity(v, name=k) for k, v in detector(image, training=False).items()}

    if runtime.startswith("onnxruntime"):
        path = os.path.join(folder, "detector.onnx")
        write_onnx(serve, signature, path)
        session = onnx_session(path, spin=runtime == "onnxruntime-spin")
        name = session.get_inputs()[0].name
        outputs = [o.name for o in session.get_outputs()]
        return lambda image, camera: dict(zip(outputs, session.run(outputs, {name: image})))
    path = os.path.join(folder, "detector.tflite")
    write_tflite(detector, serve, signature, path)
    runner = tflite_interpreter(path, os.cpu_count()).get_signature_runner("serve")
    return lambda image, camera: runner(image=image)


def openvino_path(folder, precision):
    """Where ``pipeline`` writes the OpenVINO IR of ``precision`` ("f32", "bf16", "int8") in ``folder``."""
    return os.path.join(folder, f"model_{precision}.xml")


def kernel_precision(exec_type):
    """The precision an OpenVINO CPU kernel computes in, from its exec type: "brgconv_avx512_1x1_bf16" -> "bf16",
    "jit_avx512_I8" -> "i8", "ref_f32" -> "f32"; "" when the name carries none."""
    tail = str(exec_type).rsplit("_", 1)[-1].lower()
    return tail if re.fullmatch(r"[a-z]+[0-9]+", tail) else ""


def summarize_profile(calls):
    """OpenVINO's per-node counters of several calls, summed by node type and kernel.

    Args:
        calls: one entry per call, each an iterable of (node type, exec type, seconds) per node.
    Returns:
        {"total_ms": the median over the calls of all counters summed,
         "by_precision": {kernel precision: median over the calls of its nodes' sum, ms},
         "ops": [{"node_type", "exec_type", "precision", "ms", "share"}, ...] by descending ms}:
        an op's ms is the median over the calls of its nodes' sum, its share that over total_ms.
        Medians of the parts need not add up to the median of the whole.
    Raises:
        ValueError: no call.
    """
    calls = [list(call) for call in calls]
    if not calls:
        raise ValueError("summarize_profile needs the counters of at least one call")
    keys = sorted({(str(node), str(kernel)) for call in calls for node, kernel, _ in call})
    column = {key: k for k, key in enumerate(keys)}
    per_call = np.zeros((len(calls), len(keys)))
    for c, call in enumerate(calls):
        for node, kernel, seconds in call:
            per_call[c, column[(str(node), str(kernel))]] += float(seconds) * 1e3
    total = float(np.median(per_call.sum(axis=1)))
    ops = [{"node_type": node, "exec_type": kernel, "precision": kernel_precision(kernel),
            "ms": round(float(ms), 3), "share": round(float(ms) / total, 4) if total > 0 else 0.0}
           for (node, kernel), ms in zip(keys, np.median(per_call, axis=0))]
    by_precision = {}
    for precision in sorted({kernel_precision(kernel) for _, kernel in keys}):
        columns = [column[key] for key in keys if kernel_precision(key[1]) == precision]
        by_precision[precision] = round(float(np.median(per_call[:, columns].sum(axis=1))), 3)
    return {"total_ms": round(total, 3), "by_precision": by_precision,
            "ops": sorted(ops, key=lambda op: (-op["ms"], op["node_type"], op["exec_type"]))}


def openvino_profile(path, precision, image, camera, runs, warmup):
    """``summarize_profile`` of ``runs`` calls (after ``warmup`` untimed ones) of the OpenVINO IR at ``path``,
    compiled for ``precision`` with its counters on; inputs image (1, S, S, 3) and camera (1, 6)."""
    from epose.apps.export_openvino import compile_model

    request = compile_model(path, precision, profile=True).create_infer_request()
    inputs = {"image": image, "camera": camera}
    for _ in range(warmup):
        request.infer(inputs)
    calls = []
    for _ in range(runs):
        request.infer(inputs)
        calls.append([(info.node_type, info.exec_type, info.real_time.total_seconds())
                      for info in request.profiling_info])
    return summarize_profile(calls)


def profile_lines(variant, runtime, summary, top=8):
    """Printable lines of one ``summarize_profile``: the total, the precisions, the ``top`` node types."""
    precisions = ", ".join(f"{p or 'unnamed'} {ms:.1f} ms" for p, ms in
                           sorted(summary["by_precision"].items(), key=lambda item: -item[1]))
    lines = [f"Profile {variant} / {runtime}: {summary['total_ms']:.1f} ms in OpenVINO's counters; by kernel "
             f"precision: {precisions}"]
    lines += [f"  {op['node_type']} ({op['exec_type']}): {op['ms']:.2f} ms, {100 * op['share']:.1f} %"
              for op in summary["ops"][:top]]
    return lines


def pipeline(variant, runtime, folder, weights=None, calibration_images=CALIBRATION_IMAGES, int8_ignore=()):
    """(preprocess(rgb) -> (image, camera, scale), network, postprocess) callables.

    ``int8_ignore``: OpenVINO node-name patterns that ``openvino-int8`` leaves in float
    (``--int8-ignore`` of the export), so that the timed int8 is the one whose accuracy
    ``benchmark.py precision --int8-ignore`` checks.

    Raises:
        ValueError: ``openvino-bf16`` on a CPU without bfloat16 units.
    """
    import efficientpose as ep
    from epose.apps.detection_filter import filter_detections
    from epose.apps.export import export_model
    from epose.apps.export_graph import filter_config_of
    from epose.apps.inference import detection_records
    from epose.apps.runtime import ExportedModel
    from eval.detections import interpret_outputs, select_detections

    kind = VARIANTS[variant]
    model = ep.build_efficientpose(0, 1, score_threshold=SCORE_THRESHOLD, **({} if kind == "detector" else kind))
    if weights:
        ep.load_weights(model, weights, skip_mismatch=True, verbose=False)
    size = model.config.image_size
    K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
    filter_config = filter_config_of(model.prediction)

    def preprocess(rgb):
        image, scale = ep.preprocess_image(rgb, image_size=size)
        return image[None], ep.camera_parameters(K, scale)[None], scale

    def openvino_network(precision):
        calibration = None
        if precision == "int8":
            calibration = [preprocess(_image(seed))[:2] for seed in range(1, calibration_images + 1)]
        path = export_model(model, "openvino", openvino_path(folder, precision), precision=precision,
                            calibration=calibration, batch_size=1,
                            int8_ignore=int8_ignore if precision == "int8" else ())
        return ExportedModel(path).predict

    if kind == "detector":
        detector = detector_model(model)
        network = (_keras_network(detector, False) if runtime == "keras"
                   else _detector_export(detector, runtime, folder))

        def postprocess(outputs, scale):
            boxes, scores, labels = filter_detections(outputs["boxes"][0], outputs["classification"][0], [],
                                                      **filter_config)
            keep = scores > SCORE_THRESHOLD
            return [{"class_id": int(c), "score": float(s), "box": (b / scale).tolist()}
                    for b, s, c in zip(boxes[keep], scores[keep], labels[keep])]
    else:
        if runtime == "keras":
            network = _keras_network(model.prediction, True)
        elif runtime in OPENVINO_RUNTIMES:
            network = openvino_network(runtime.split("-")[1])
        else:
            fmt = "tflite" if runtime == "tflite" else "onnx"
            path = export_model(model, fmt, os.path.join(folder, f"model.{fmt}"))
            loaded = ExportedModel(path, num_threads=os.cpu_count() if fmt == "tflite" else None,
                                   spin=runtime == "onnxruntime-spin")
            network = loaded.predict

        def postprocess(outputs, scale):
            detections = select_detections(interpret_outputs(outputs), scale, SCORE_THRESHOLD,
                                           filter_config["max_detections"])
            return detection_records(detections, {0: "object"})

    return preprocess, network, postprocess


def time_paired(fn, baseline, runs, warmup):
    """Times ``fn`` and ``baseline`` alternately, so both see the same load of a shared machine.

    Returns:
        (stats of fn, stats of baseline), each dict median/min/max (seconds)/runs.
    """
    stats = time_interleaved({"fn": fn, "baseline": baseline}, runs, warmup, block=BLOCK)
    return stats["fn"], stats["baseline"]


def measure(preprocess, network, postprocess, runs, warmup, rgb, baseline):
    """{stage: (stats, paired baseline stats)} in seconds, for each stage and the whole."""
    image, camera, scale = preprocess(rgb)
    outputs = network(image, camera)

    def end_to_end():
        x, c, s = preprocess(rgb)
        return postprocess(network(x, c), s)

    calls = {"preprocessing": lambda: preprocess(rgb), "network": lambda: network(image, camera),
             "postprocessing": lambda: postprocess(outputs, scale), "end to end": end_to_end}
    return {stage: time_paired(call, baseline, runs, warmup) for stage, call in calls.items()}


def run(runs=15, warmup=5, runtimes=RUNTIMES, variants=tuple(VARIANTS), weights=None,
        calibration_images=CALIBRATION_IMAGES, int8_ignore=(), profile=False):
    """Measures every variant in every runtime; with ``profile``, each OpenVINO row's network by node type.

    Returns:
        {"baseline": stats, "baseline (end of run)": stats,
         (variant, runtime, stage): (stats, paired baseline stats),
         "skipped": [(variant, runtime, reason)],
         "profiles": [(variant, runtime, summarize_profile's dict)]}; seconds (the profiles in ms).
    """
    import keras
    import tensorflow as tf

    from benchmarks.timing import time_calls

    rgb = _image()
    results = {}
    b0 = keras.applications.EfficientNetB0(weights=None, input_shape=(512, 512, 3))
    call = tf.function(lambda x: b0(x, training=False))
    x = np.random.default_rng(0).standard_normal((1, 512, 512, 3)).astype(np.float32)
    results["baseline"] = time_calls(lambda: call(x).numpy(), runs, warmup)
    results["skipped"], results["profiles"] = [], []
    with tempfile.TemporaryDirectory(prefix="epose_bench_") as folder:
        for variant in variants:
            for runtime in runtimes:
                if VARIANTS[variant] == "detector" and runtime in OPENVINO_RUNTIMES:
                    continue
                try:
                    parts = pipeline(variant, runtime, folder, weights, calibration_images, int8_ignore)
                except ValueError as error:  # bf16 on a CPU without it
                    results["skipped"].append((variant, runtime, str(error)))
                    continue
                stages = measure(*parts, runs, warmup, rgb, lambda: call(x).numpy())
                for stage, stats in stages.items():
                    results[(variant, runtime, stage)] = stats
                if profile and runtime in OPENVINO_RUNTIMES:
                    image, camera, _ = parts[0](rgb)
                    precision = runtime.split("-")[1]
                    results["profiles"].append((variant, runtime, openvino_profile(
                        openvino_path(folder, precision), precision, image, camera, runs, warmup)))
    # The baseline again at the end: a drift between the two shows a noisy machine.
    results["baseline (end of run)"] = time_calls(lambda: call(x).numpy(), runs, warmup)
    return results


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--runtimes", default=",".join(RUNTIMES), help=f"comma-separated subset of {RUNTIMES}")
    parser.add_argument("--variants", nargs="+", default=None,
                        help=f"some of {list(VARIANTS)}, each by its name or its first word (e.g. ePose)")
    parser.add_argument("--weights", default=None, help="trained phi-0 weights (1 class) instead of random ones")
    parser.add_argument("--calibration-images", type=int, default=CALIBRATION_IMAGES,
                        help=f"openvino-int8: random images to calibrate on (default {CALIBRATION_IMAGES})")
    parser.add_argument("--int8-ignore", action="append", default=[], metavar="REGEX",
                        help="openvino-int8: OpenVINO node names left in float (repeatable), as the export's option")
    parser.add_argument("--profile", action="store_true",
                        help="OpenVINO rows: also where the network's time goes, by node type (OpenVINO's counters)")
    parser.add_argument("--json", default="runtime.json", help="results file (default runtime.json)")
    args = parser.parse_args(argv)
    from benchmarks.timing import format_row
    from epose.core.cli import check_output_file

    # Checked first: the timings take minutes, and a path found bad at the end would lose them.
    check_output_file(args.json, "--json", "runtime.json")

    runtimes = tuple(r for r in args.runtimes.split(",") if r)
    unknown = sorted(set(runtimes) - set(RUNTIMES))
    if unknown:
        parser.error(f"unknown runtimes {unknown}; choose from {RUNTIMES}")
    variants = tuple(VARIANTS)
    if args.variants:
        variants = tuple(v for v in VARIANTS if v in args.variants or v.split()[0] in args.variants)
        unknown = [w for w in args.variants if not any(w in (v, v.split()[0]) for v in VARIANTS)]
        if unknown:
            parser.error(f"unknown variants {unknown}; choose from {list(VARIANTS)} (or their first words)")
    results = run(args.runs, args.warmup, runtimes, variants, args.weights, args.calibration_images,
                  args.int8_ignore, args.profile)
    baseline = results["baseline"]
    print(format_row("keras.applications.EfficientNetB0 512 (baseline)", baseline))
    print("Each row's ratio is to the B0 baseline timed alternately with it (paired, same load):")
    for key, (stats, paired) in ((k, v) for k, v in results.items() if isinstance(k, tuple)):
        print(format_row(" / ".join(key), stats, paired) + f"  (B0 paired {paired['median'] * 1e3:.1f} ms)")
    print(format_row("EfficientNetB0 baseline again, end of run", results["baseline (end of run)"], baseline))
    for variant, runtime, reason in results["skipped"]:
        print(f"skipped {variant} / {runtime}: {reason}")
    for variant, runtime, summary in results["profiles"]:
        print("\n".join(profile_lines(variant, runtime, summary)))
    print("\n".join(goal_lines(results)))
    from epose.core.files import write_atomically

    write_atomically(args.json, json.dumps(to_json(results, args), indent=2))
    print(f"Written to {args.json}")
    return results


def to_json(results, args=None) -> dict:
    """The results as plain data: milliseconds, each row with its paired B0 line and the ratio."""
    def ms(stats):
        return {key: (round(value * 1e3, 3) if key != "runs" else value) for key, value in stats.items()}

    rows = [{"variant": variant, "runtime": runtime, "stage": stage, "ms": ms(stats), "paired_b0_ms": ms(paired),
             "ratio_to_b0": round(stats["median"] / paired["median"], 4)}
            for (variant, runtime, stage), (stats, paired) in
            ((key, value) for key, value in results.items() if isinstance(key, tuple))]
    return {"baseline_b0_512_ms": ms(results["baseline"]),
            "baseline_b0_512_end_of_run_ms": ms(results["baseline (end of run)"]),
            "rows": rows, "skipped": [list(entry) for entry in results["skipped"]],
            "profiles": [{"variant": variant, "runtime": runtime, **summary}
                         for variant, runtime, summary in results.get("profiles", [])],
            "goals": goal_lines(results), "cpus": os.cpu_count(),
            "options": None if args is None else {k: v for k, v in vars(args).items() if k != "json"}}


def _ratio(results, variant, runtime):
    """Median end-to-end time over its paired B0 line's, or None if not measured."""
    entry = results.get((variant, runtime, "end to end"))
    return None if entry is None else entry[0]["median"] / entry[1]["median"]


def goal_lines(results):
    """The goal lines of issues 6 and 14 for the rows that were measured."""
    lines = []
    for runtime in ("onnxruntime", "onnxruntime-spin"):
        ratio = _ratio(results, "EfficientPose", runtime)
        if ratio is not None:
            lines.append(f"Goal: {runtime} end to end, EfficientPose phi 0: {ratio:.2f}x the B0 line "
                         f"({'met' if ratio <= 0.8 else 'NOT met'}, goal <= 0.80x)")
    for variant in ("EfficientPose", "ePose (BN, scale subnet)"):
        openvino = _ratio(results, variant, "openvino-f32")
        onnx = [r for r in (_ratio(results, variant, n) for n in ("onnxruntime", "onnxruntime-spin")) if r]
        if openvino is not None and onnx:
            lines.append(f"Goal: {variant} openvino-f32 end to end {openvino:.2f}x vs ONNX Runtime's best "
                         f"{min(onnx):.2f}x the B0 line ({'met' if openvino <= min(onnx) else 'NOT met'}, "
                         "no slower)")
        for runtime in OPENVINO_RUNTIMES:
            ratio = _ratio(results, variant, runtime)
            if ratio is not None and variant == "EfficientPose":
                lines.append(f"Goal: EfficientPose {runtime} end to end {ratio:.2f}x the B0 line "
                             f"({'met' if ratio <= 0.45 else 'NOT met'}, goal <= 0.45x where its ADD(-S) is "
                             "within 1 point of f32: benchmark.py precision)")
    return lines


if __name__ == "__main__":
    main()
