"""Inference on images, folders, videos and a webcam: one code path for all.

The pieces the ``inference.py`` script is made of:

* ``add_model_arguments`` / ``load_predictor``: a model from an original ``.h5``,
  this project's checkpoint or run folder (whose ``config.json`` supplies phi and
  classes), explicit ``--phi/--num-classes/--scale-subnet`` flags, or an export
  (SavedModel folder, ``.onnx``, ``.tflite``; see ``epose.apps.export``).
* ``parse_camera_matrix`` / ``read_camera_file`` -> ``CameraSource``: intrinsics
  from ``fx,fy,cx,cy`` (or 9 row-major values), a Linemod ``info.yml``
  (``{img_id: {cam_K: 9 values}}``, looked up by the image's integer file stem,
  else ``--image-id``, else its first entry) or JSON ``{"camera_matrix": 3x3 or
  [fx, fy, cx, cy]}`` / ``{"fx":..., "fy":..., "cx":..., "cy":...}``.
* ``iter_frames``: (name, RGB image or None) for an image, a folder, a video or
  a webcam index (``"0"``); None marks an unreadable file, skipped and counted.
* ``predict_frame`` -> per-image record: detections with ``class_id``,
  ``class_name``, ``score``, ``box`` [x1, y1, x2, y2] (original-image pixels:
  the network's box divided by the image scale, clipped to the image),
  ``rotation_matrix`` (3x3), ``axis_angle`` (radians), ``translation`` (mm,
  camera frame) and ``scale`` (factors of the class cube) when predicted.
* ``run``: the loop with a tqdm bar, drawing (3D cubes scaled by the predicted
  scale, class names and scores) and ``predictions.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import sys
import time
import warnings

import numpy as np

from epose.core.files import write_atomically
from epose.apps.runs import CONFIG_FILE, BadInput

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
DEFAULT_CUBE_SIZE_MM = 100.0
PREDICTIONS_FILE = "predictions.json"


# === Camera ===


def _matrix_from_values(values, what):
    try:
        numbers = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as error:
        raise BadInput(f"{what}: expected numbers, got {values!r}.") from error
    if numbers.size == 4:
        fx, fy, cx, cy = numbers
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    elif numbers.size == 9:
        K = numbers.reshape(3, 3)
    else:
        raise BadInput(f"{what}: expected fx,fy,cx,cy (4 values) or a 3x3 matrix (9 values), "
                         f"got {numbers.size} values {numbers.tolist()}.")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise BadInput(f"{what}: fx and fy must be > 0 and all values finite, got {K.tolist()}.")
    return K


def parse_camera_matrix(text):
    """``"fx,fy,cx,cy"`` (or 9 comma-separated row-major values) -> (3, 3) K in pixels."""
    try:
        values = [float(v) for v in str(text).replace(" ", "").split(",") if v != ""]
    except ValueError as error:
        raise BadInput(f"--camera-matrix must be fx,fy,cx,cy (numbers), got {text!r}.") from error
    return _matrix_from_values(values, f"--camera-matrix {text!r}")


@dataclasses.dataclass
class CameraSource:
    """Intrinsics per frame: one matrix, or a table by integer image id.

    Attributes:
        default: (3, 3) K used when a frame has no entry of its own.
        table: {image id: (3, 3) K} (Linemod info.yml), possibly empty.
    """

    default: np.ndarray
    table: dict = dataclasses.field(default_factory=dict)

    def matrix_for(self, name):
        """(3, 3) K for a frame named ``name`` (its stem looked up as an integer id)."""
        stem = pathlib.Path(str(name)).stem
        if self.table and stem.isdigit() and int(stem) in self.table:
            return self.table[int(stem)]
        return self.default


def read_camera_file(path, image_id=None):
    """Reads intrinsics from a Linemod ``info.yml`` or a JSON file.

    Args:
        path: ``.yml``/``.yaml`` ({img_id: {cam_K: 9 values}}) or ``.json``.
        image_id: int or None. The info.yml entry to use for every frame
            (default: each frame's own id when its file stem is one, else the first).
    Returns:
        CameraSource.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise BadInput(f"Camera file {str(path)!r} does not exist.")
    text = path.read_text()
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise BadInput(f"Camera file {str(path)!r} is not valid JSON: {error}.") from error
        if isinstance(data, dict) and "camera_matrix" in data:
            return CameraSource(_matrix_from_values(data["camera_matrix"], f"{path}: camera_matrix"))
        if isinstance(data, dict) and all(k in data for k in ("fx", "fy", "cx", "cy")):
            return CameraSource(_matrix_from_values([data[k] for k in ("fx", "fy", "cx", "cy")], str(path)))
        raise BadInput(f"Camera file {str(path)!r} must hold {{\"camera_matrix\": 3x3 or [fx, fy, cx, cy]}} "
                         "or {\"fx\", \"fy\", \"cx\", \"cy\"}.")
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise BadInput(f"Camera file {str(path)!r} is not valid YAML: {error}.") from error
    if isinstance(data, dict) and "cam_K" in data:
        return CameraSource(_matrix_from_values(data["cam_K"], f"{path}: cam_K"))
    entries = {}
    if isinstance(data, dict):
        for key, value in data.items():
            if isinstance(value, dict) and "cam_K" in value:
                entries[int(key)] = _matrix_from_values(value["cam_K"], f"{path}: entry {key} cam_K")
    if not entries:
        raise BadInput(f"Camera file {str(path)!r} has no cam_K entry; expected a Linemod info.yml "
                         "{img_id: {cam_K: [9 values], depth_scale: ...}}.")
    if image_id is not None:
        if int(image_id) not in entries:
            raise BadInput(f"--image-id {image_id} is not in {str(path)!r} (ids {min(entries)}..{max(entries)}).")
        return CameraSource(entries[int(image_id)])
    return CameraSource(next(iter(entries.values())), entries)


def camera_source(camera_matrix=None, camera_file=None, image_id=None):
    """The CameraSource of the CLI flags (exactly one of the two must be given)."""
    if (camera_matrix is None) == (camera_file is None):
        raise BadInput("Give the intrinsics with exactly one of --camera-matrix fx,fy,cx,cy or --camera-file FILE.")
    if camera_matrix is not None:
        return CameraSource(parse_camera_matrix(camera_matrix))
    return read_camera_file(camera_file, image_id)


# === Class names and cubes ===


def parse_class_names(value, num_classes):
    """``"a,b,c"`` or a file (one name a line, or a JSON list / {id: name}) -> {class id: name}."""
    names = {}
    if value:
        path = pathlib.Path(value)
        if path.is_file():
            text = path.read_text()
            try:
                data = json.loads(text)
            except json.JSONDecodeError:
                data = [line.strip() for line in text.splitlines() if line.strip()]
        else:
            data = [v.strip() for v in str(value).split(",")]
        names = {int(k): str(v) for k, v in (data.items() if isinstance(data, dict) else enumerate(data))}
    return {c: names.get(c, f"class_{c}") for c in range(num_classes)}


def _cube_from_entry(entry, what):
    from epose.core.models3d import cube_corners

    if isinstance(entry, dict) and all(k in entry for k in ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z")):
        return cube_corners([entry["min_x"], entry["min_y"], entry["min_z"]],
                            [entry["size_x"], entry["size_y"], entry["size_z"]])
    values = np.asarray(entry.get("size") if isinstance(entry, dict) else entry, dtype=np.float64).reshape(-1)
    if values.size == 3 and np.all(values > 0):
        return cube_corners(-values / 2.0, values)
    raise BadInput(f"{what}: expected {{min_x.., size_x..}} (mm), {{\"size\": [sx, sy, sz]}} or [sx, sy, sz], "
                     f"got {entry!r}.")


def read_cubes(path, num_classes, object_ids=None, default_size=DEFAULT_CUBE_SIZE_MM):
    """The (8, 3) cube (mm, model frame) drawn for each class.

    Args:
        path: None, a Linemod ``models_info.yml`` ({obj_id: {min_x.., size_x..}}),
            or JSON {class id: {min_x.., size_x..} | [sx, sy, sz]}.
        num_classes: int.
        object_ids: list of Linemod object ids, one per class (models_info.yml
            only; default: its ids in sorted order when it has ``num_classes`` of them).
        default_size: float. Side (mm) of the centred cube of classes without one.
    Returns:
        {class id: (8, 3) float64}.
    """
    from epose.core.models3d import cube_corners

    half = default_size / 2.0
    cubes = {c: cube_corners([-half] * 3, [default_size] * 3) for c in range(num_classes)}
    if path is None:
        return cubes
    path = pathlib.Path(path)
    if not path.is_file():
        raise BadInput(f"Cube file {str(path)!r} does not exist.")
    if path.suffix.lower() == ".json":
        data = json.loads(path.read_text())
        for key, entry in data.items():
            cubes[int(key)] = _cube_from_entry(entry, f"{path}: class {key}")
        return cubes
    import yaml

    info = {int(k): v for k, v in (yaml.safe_load(path.read_text()) or {}).items()}
    if object_ids is None:
        if len(info) != num_classes:
            raise BadInput(f"{path} lists {len(info)} objects for {num_classes} classes; give --object-ids "
                             "with the object id of each class.")
        object_ids = sorted(info)
    if len(object_ids) != num_classes:
        raise BadInput(f"--object-ids has {len(object_ids)} ids for {num_classes} classes.")
    for c, object_id in enumerate(object_ids):
        if object_id not in info:
            raise BadInput(f"Object id {object_id} is not in {path} (it has {sorted(info)}).")
        cubes[c] = _cube_from_entry(info[object_id], f"{path}: object {object_id}")
    return cubes


# === Model ===


def add_model_arguments(parser):
    """The model flags shared by inference.py and ``python -m epose.apps.export``."""
    group = parser.add_argument_group("model")
    group.add_argument("--weights", required=True,
                       help="original .h5, this project's checkpoint or run folder, or an export "
                            "(SavedModel folder, .onnx, .tflite)")
    group.add_argument("--config", default=None,
                       help=f"JSON ModelConfig (or a run's {CONFIG_FILE}); default: {CONFIG_FILE} in the run folder "
                            "or beside the weights")
    group.add_argument("--phi", type=int, default=None, help="scaling coefficient 0..6 (without a config)")
    group.add_argument("--num-classes", type=int, default=None, help="object classes (without a config)")
    group.add_argument("--scale-subnet", action="store_true", default=None, help="the model has ePose's scale subnet")
    group.add_argument("--norm", choices=("group", "batch"), default=None,
                       help="normalization of the pose heads (default group; ePose weights: batch)")
    group.add_argument("--input-size", type=int, default=None, help="network input side, a multiple of 128 "
                                                                   "(default: the phi's)")
    group.add_argument("--score-threshold", type=float, default=None, help="minimum score (default 0.5)")
    group.add_argument("--max-detections", type=int, default=None, help="detections per image (default 100)")


def is_export(path):
    """True for a SavedModel folder, a ``.onnx`` or a ``.tflite`` path."""
    path = pathlib.Path(path)
    return (path.is_dir() and (path / "saved_model.pb").is_file()) or path.suffix.lower() in (".onnx", ".tflite")


def _keras_model_and_extra(args):
    from epose.apps.runs import load_model

    return load_model(args.weights, args.config, phi=args.phi, num_classes=args.num_classes,
                      scale_subnet=args.scale_subnet, norm=args.norm, input_size=args.input_size,
                      score_threshold=args.score_threshold, max_detections=args.max_detections)


def load_keras_model(args):
    """EfficientPose built from the resolved configuration, with the weights loaded."""
    return _keras_model_and_extra(args)[0]


@dataclasses.dataclass
class Predictor:
    """A model that maps (image, camera) batches to detections.

    Attributes:
        predict: callable (B, S, S, 3), (B, 6) -> dict as ``EfficientPose.predict``.
        image_size: int. Network input side S, pixels.
        num_classes: int.
        translation_scale_norm: float. Divisor of the translation units (1000 for mm).
        class_names: {class id: name} from the configuration file, or {}.
        description: str.
    """

    predict: object
    image_size: int
    num_classes: int
    translation_scale_norm: float = 1000.0
    class_names: dict = dataclasses.field(default_factory=dict)
    description: str = ""


def load_predictor(args):
    """A Predictor for ``--weights``: an export through ExportedModel, else the Keras model."""
    if not pathlib.Path(args.weights).exists():
        raise BadInput(f"Weights {args.weights!r} do not exist.")
    if is_export(args.weights):
        from epose.apps.export import ExportedModel

        model = ExportedModel(args.weights, score_threshold=args.score_threshold, spin=not args.no_spin)
        cfg = model.config
        num_classes = cfg.num_classes if cfg is not None else int(args.num_classes or 1)
        return Predictor(model.predict, model.image_size, num_classes,
                         cfg.translation_scale_norm if cfg is not None else 1000.0,
                         description=f"{model.format} export {args.weights}")
    model, weights, extra = _keras_model_and_extra(args)
    cfg = model.config
    from epose.apps.runs import class_names

    names = class_names(extra)
    return Predictor(model.predict, cfg.image_size, cfg.num_classes, cfg.translation_scale_norm, names,
                     description=f"Keras phi {cfg.phi}, {cfg.num_classes} classes, weights {weights}")


# === Frames ===


def _read_image(path):
    import cv2

    image = cv2.imread(os.fspath(path), cv2.IMREAD_COLOR)
    return None if image is None else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _capture_frames(capture, prefix, max_frames):
    import cv2

    index = 0
    try:
        while max_frames is None or index < max_frames:
            ok, frame = capture.read()
            if not ok:
                break
            yield f"{prefix}_{index:06d}.jpg", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            index += 1
    finally:
        capture.release()


def iter_frames(source, max_frames=None):
    """Frames of an image, a folder of images, a video file or a webcam.

    Args:
        source: str. A file, a folder (its images in name order), a video file
            or a webcam index (``"0"``).
        max_frames: int or None. Stop after this many frames.
    Returns:
        (total or None, iterator of (name, (H, W, 3) uint8 RGB or None)); None
        marks a file that could not be read.
    """
    import cv2

    source = str(source)
    if source.isdigit() and not pathlib.Path(source).exists():
        capture = cv2.VideoCapture(int(source))
        if not capture.isOpened():
            raise BadInput(f"Cannot open webcam {source}.")
        return max_frames, _capture_frames(capture, f"webcam{source}", max_frames)
    path = pathlib.Path(source)
    if not path.exists():
        raise BadInput(f"Input {source!r} does not exist.")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file())
        if not files:
            raise BadInput(f"Input folder {source!r} holds no images ({', '.join(IMAGE_EXTENSIONS)}).")
        files = files[:max_frames] if max_frames else files
        return len(files), ((p.name, _read_image(p)) for p in files)
    if path.suffix.lower() in VIDEO_EXTENSIONS:
        capture = cv2.VideoCapture(os.fspath(path))
        if not capture.isOpened():
            raise BadInput(f"Cannot open video {source!r}.")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None
        total = min(count, max_frames) if (count and max_frames) else (count or max_frames)
        return total, _capture_frames(capture, path.stem, max_frames)
    return 1, iter([(path.name, _read_image(path))])


# === Prediction ===


def predict_frame(predictor, image_rgb, camera_matrix, score_threshold=None):
    """Detections of one RGB image.

    Args:
        predictor: Predictor. image_rgb: (H, W, 3) uint8.
        camera_matrix: (3, 3) K of the original image, pixels.
        score_threshold: float or None (keep what the model returns).
    Returns:
        (eval.evaluate.Detections in original-image pixels and radians, image scale).
    """
    from epose.core.preprocessing import camera_parameters, preprocess_image
    from eval.evaluate import interpret_outputs, select_detections

    image, scale = preprocess_image(image_rgb, image_size=predictor.image_size)
    camera = camera_parameters(camera_matrix, scale, predictor.translation_scale_norm)
    outputs = predictor.predict(image[None], camera[None])
    # Padding entries have score -1; without a threshold keep every real detection.
    threshold = -0.5 if score_threshold is None else score_threshold
    detections = select_detections(interpret_outputs(outputs), scale, score_threshold=threshold,
                                   max_detections=len(outputs["scores"][0]))
    # The network clips boxes to its padded square input; clip them to the image itself.
    height, width = image_rgb.shape[:2]
    detections.boxes = np.clip(detections.boxes, 0.0, [width, height, width, height])
    return detections, scale


def detection_records(detections, class_names):
    """JSON-able detections (see the module docstring for the keys and units)."""
    from eval.metrics import axis_angle_to_matrix

    records = []
    for k in range(len(detections.scores)):
        label = int(detections.labels[k])
        record = {
            "class_id": label,
            "class_name": class_names.get(label, f"class_{label}"),
            "score": float(detections.scores[k]),
            "box": [float(v) for v in detections.boxes[k]],
            "rotation_matrix": axis_angle_to_matrix(detections.axis_angle[k]).tolist(),
            "axis_angle": [float(v) for v in detections.axis_angle[k]],
            "translation": [float(v) for v in detections.translations[k]],
        }
        if detections.scalings is not None:
            record["scale"] = [float(v) for v in detections.scalings[k]]
        records.append(record)
    return records


def draw_detections(image_rgb, camera_matrix, detections, cubes, class_names):
    """(H, W, 3) uint8 BGR with each detection's cube (scaled by its predicted scale), name and score."""
    from eval.evaluate import Annotations, draw_poses

    empty = Annotations(labels=np.zeros(0, np.int64), boxes=np.zeros((0, 4)), axis_angle=np.zeros((0, 3)),
                        translations=np.zeros((0, 3)), scales=None)
    return draw_poses(image_rgb, camera_matrix, empty, detections, cubes, class_names)


def _jsonable_matrix(K):
    return [[float(v) for v in row] for row in np.asarray(K)]


def run(predictor, frames, total, camera, output_dir, class_names, cubes, score_threshold=None,
        write_images=True, progress=True):
    """Predicts every frame, writes drawn images and ``predictions.json``.

    Args:
        predictor: Predictor. frames: iterator of (name, RGB or None); total: int or None.
        camera: CameraSource. output_dir: folder to write.
        class_names: {id: name}. cubes: {id: (8, 3) mm}.
        score_threshold: float or None. write_images: bool. progress: bool (tqdm bar).
    Returns:
        dict summary: images, skipped, skipped_files, detections, seconds, predictions (path).
    """
    import cv2
    from tqdm import tqdm

    output_dir = pathlib.Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    images, skipped = [], []
    start = time.perf_counter()
    bar = tqdm(frames, total=total, unit="img", disable=not progress, file=sys.stderr)
    try:
        for name, image in bar:
            if image is None:
                warnings.warn(f"Skipping {name}: not a readable image.")
                skipped.append(name)
                continue
            K = camera.matrix_for(name)
            detections, scale = predict_frame(predictor, image, K, score_threshold)
            images.append({
                "image": name,
                "height": int(image.shape[0]),
                "width": int(image.shape[1]),
                "image_scale": float(scale),
                "camera_matrix": _jsonable_matrix(K),
                "detections": detection_records(detections, class_names),
            })
            if write_images:
                cv2.imwrite(os.fspath(output_dir / name), draw_detections(image, K, detections, cubes, class_names))
            bar.set_postfix(detections=len(detections.scores))
    except KeyboardInterrupt:
        print("Interrupted; writing what was predicted so far.", file=sys.stderr)
    finally:
        bar.close()
    summary = {
        "images": len(images),
        "skipped": len(skipped),
        "skipped_files": skipped,
        "detections": sum(len(i["detections"]) for i in images),
        "seconds": round(time.perf_counter() - start, 3),
    }
    report = {"model": predictor.description, "score_threshold": score_threshold, "summary": summary,
              "images": images}
    path = output_dir / PREDICTIONS_FILE
    write_atomically(path, json.dumps(report, indent=1, allow_nan=False))
    summary["predictions"] = str(path)
    return summary


# === CLI ===


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog="inference.py",
        description="6D poses of the objects in images, a folder, a video or a webcam (--input 0).",
    )
    add_model_arguments(parser)
    parser.add_argument("--input", required=True, help="image, folder of images, video file or webcam index")
    camera = parser.add_argument_group("camera (one of)")
    camera.add_argument("--camera-matrix", default=None, help="fx,fy,cx,cy in pixels of the input images")
    camera.add_argument("--camera-file", default=None, help="Linemod info.yml or JSON {\"camera_matrix\": ...}")
    camera.add_argument("--image-id", type=int, default=None, help="info.yml entry to use for every image")
    parser.add_argument("--class-names", default=None, help="comma-separated names or a file (one a line / JSON)")
    parser.add_argument("--cubes", default=None,
                        help="models_info.yml or JSON {class: {min_x.., size_x..} | [sx, sy, sz]} (mm) to draw")
    parser.add_argument("--object-ids", default=None, help="comma-separated models_info.yml id of each class")
    parser.add_argument("--cube-size", type=float, default=DEFAULT_CUBE_SIZE_MM,
                        help="side (mm) of the cube drawn for classes without one")
    parser.add_argument("--output", required=True, help="folder for the drawn images and predictions.json")
    parser.add_argument("--no-images", action="store_true", help="write only predictions.json")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-spin", action="store_true",
                        help="ONNX exports: ONNX Runtime's threads sleep between operators instead of spinning "
                             "(slower on cores of its own, much faster beside other busy processes)")
    return parser.parse_args(argv)


def main(argv=None):
    """CLI entry; returns the exit code: 0, or 2 on bad input."""
    try:
        args = parse_args(argv)
    except SystemExit as error:
        return int(error.code or 0)
    try:
        camera = camera_source(args.camera_matrix, args.camera_file, args.image_id)
        total, frames = iter_frames(args.input, args.max_frames)
        predictor = load_predictor(args)
        names = parse_class_names(args.class_names, predictor.num_classes) if args.class_names else {
            c: predictor.class_names.get(c, f"class_{c}") for c in range(predictor.num_classes)}
        object_ids = None if args.object_ids is None else [int(v) for v in args.object_ids.split(",")]
        cubes = read_cubes(args.cubes, predictor.num_classes, object_ids, args.cube_size)
    except (BadInput, FileNotFoundError, ValueError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    summary = run(predictor, frames, total, camera, args.output, names, cubes, args.score_threshold,
                  write_images=not args.no_images, progress=not args.no_progress)
    print(f"{summary['images']} images, {summary['detections']} detections, {summary['skipped']} unreadable "
          f"skipped{': ' + ', '.join(summary['skipped_files']) if summary['skipped'] else ''}; "
          f"wrote {summary['predictions']} ({summary['seconds']:.1f} s)")
    return 0


__all__ = [
    "CameraSource", "BadInput", "Predictor", "camera_source", "detection_records", "draw_detections",
    "iter_frames", "load_predictor", "main", "parse_camera_matrix", "predict_frame", "read_camera_file",
    "read_cubes", "run",
]
