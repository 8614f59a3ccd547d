"""Inference on images, folders, videos and a webcam: one code path for all.

    python inference.py --weights phi0_linemod.h5 --phi 0 --num-classes 1 \\
        --input images/ --camera-file info.yml --output predictions/

The model comes from ``epose.apps.predictor``, the intrinsics from
``epose.apps.cameras`` and the frames from ``epose.apps.frames``. ``run``
predicts every frame and writes the drawn images (3D cubes scaled by the
predicted scale, class names and scores) and ``predictions.json``: per image,
detections with ``class_id``, ``class_name``, ``score``, ``box`` [x1, y1, x2,
y2] (original-image pixels, clipped to the image), ``rotation_matrix`` (3x3),
``axis_angle`` (radians), ``translation`` (mm, camera frame), and when predicted ``scale``
(factors of the class prior, the size the run's scale subnet learned relative to; a pair of
negative factors is folded into the rotation, so at most one is negative, a mirror) and ``size``
(the prior's units, mm for Linemod: prior times the scale's magnitude, where the run or export
records its priors), and per image the ``seconds`` of its prediction.

``--bop-csv METHOD_DATASET-SPLIT.csv`` also writes the detections as a BOP results file
(``eval.bop_results``; bop_toolkit reads that name, METHOD without ``_``): images named by
their BOP image id (``DATASET/SPLIT/SCENE/rgb/000003.png``), the scene id from ``--bop-scene-id``
or the name of the folder above ``rgb/``, the object id of each class from ``--object-ids`` or
the class names ``obj_OBJID`` a BOP run gives its classes; ``--camera-file`` may be the
scene's ``scene_camera.json`` (one K per image id).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import re
import sys
import time
import warnings

import cv2
import numpy as np
from tqdm import tqdm

from epose.apps.cameras import CameraSource, camera_source
from epose.apps.cli_contract import run_cli
from epose.apps.frames import iter_frames
from epose.apps.predictor import add_model_arguments, load_predictor, predict_frame
from epose.apps.runs import BadInput
from epose.core import cli, drawing, geometry
from epose.core.files import write_atomically
from epose.core.meshes import read_models_info
from eval.bop_results import BopEstimate, write_bop_csv
from generators.bop import read_scene_camera

DEFAULT_CUBE_SIZE_MM = 100.0
PREDICTIONS_FILE = "predictions.json"
DETECTION_COLOR = (255, 80, 0)  # BGR
BOX_KEYS = ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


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
    """(8, 3) canonical-order corners (mm) of a JSON cube entry; BadInput naming ``what`` if malformed."""
    if isinstance(entry, dict) and all(k in entry for k in BOX_KEYS):
        return geometry.box_corners([entry[k] for k in BOX_KEYS[:3]], [entry[k] for k in BOX_KEYS[3:]])
    values = np.asarray(entry.get("size") if isinstance(entry, dict) else entry, dtype=np.float64).reshape(-1)
    if values.size == 3 and np.all(values > 0):
        return geometry.cube_corners(values, "canonical")
    raise BadInput(f"{what}: expected {{min_x.., size_x..}} (mm), {{\"size\": [sx, sy, sz]}} or [sx, sy, sz], "
                   f"got {entry!r}.")


def _models_info_cubes(path, num_classes, object_ids):
    """{class id: cube} of a models_info.yml, class c being the object ``object_ids[c]``."""
    info = read_models_info(path)
    if object_ids is None:
        if len(info) != num_classes:
            raise BadInput(f"{path} lists {len(info)} objects for {num_classes} classes; give --object-ids "
                           "with the object id of each class.")
        object_ids = sorted(info)
    if len(object_ids) != num_classes:
        raise BadInput(f"--object-ids has {len(object_ids)} ids for {num_classes} classes.")
    missing = [object_id for object_id in object_ids if object_id not in info]
    if missing:
        raise BadInput(f"Object id {missing[0]} is not in {path} (it has {sorted(info)}).")
    return {c: info[object_id].cube for c, object_id in enumerate(object_ids)}


def read_cubes(path, num_classes, object_ids=None, default_size=DEFAULT_CUBE_SIZE_MM):
    """The (8, 3) cube (mm, model frame, canonical corner order) drawn for each class.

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
    cubes = {c: geometry.cube_corners([default_size] * 3, "canonical") for c in range(num_classes)}
    if path is None:
        return cubes
    path = pathlib.Path(path)
    if not path.is_file():
        raise BadInput(f"Cube file {str(path)!r} does not exist.")
    if path.suffix.lower() != ".json":
        return {**cubes, **_models_info_cubes(path, num_classes, object_ids)}
    for key, entry in json.loads(path.read_text()).items():
        cubes[int(key)] = _cube_from_entry(entry, f"{path}: class {key}")
    return cubes


# === Records and drawing ===


def detection_records(detections, class_names, priors=None):
    """JSON-able detections (see the module docstring for the keys and units).

    ``priors``: {class id: (3,) size, dataset units} that a predicted scale multiplies, or None / {}.
    """
    priors = priors or {}
    records = []
    for k in range(len(detections.scores)):
        label = int(detections.labels[k])
        record = {
            "class_id": label,
            "class_name": class_names.get(label, f"class_{label}"),
            "score": float(detections.scores[k]),
            "box": [float(v) for v in detections.boxes[k]],
            "rotation_matrix": geometry.axis_angle_to_matrix(detections.axis_angle[k]).tolist(),
            "axis_angle": [float(v) for v in detections.axis_angle[k]],
            "translation": [float(v) for v in detections.translations[k]],
        }
        if detections.scalings is not None:
            record["scale"] = [float(v) for v in detections.scalings[k]]
            if label in priors:
                record["size"] = [float(v) for v in priors[label] * np.abs(detections.scalings[k])]
        records.append(record)
    return records


def detection_cube(cube, scaling=None, prior=None):
    """(8, 3) corners (mm, object frame) drawn for one detection.

    Args:
        cube: (8, 3) the class's cube. scaling: (3,) predicted scale, factors of the class
            prior, or None (no scale subnet). prior: (3,) the size (mm) a scale of 1 stands
            for, or None: the cube's own extent.
    Returns:
        ``cube`` without a scaling; else ``cube`` stretched per axis to ``prior * scaling``,
        so that a run trained with another object's cube as its prior draws the size it predicts.
    """
    cube = np.asarray(cube, dtype=np.float64)
    if scaling is None:
        return cube
    factors = np.asarray(scaling, dtype=np.float64)
    if prior is not None:
        extent = np.ptp(cube, axis=0)
        factors = factors * np.divide(prior, extent, out=np.ones(3), where=extent > 0)
    return cube * factors


def draw_detections(image_rgb, camera_matrix, detections, cubes, class_names, priors=None):
    """(H, W, 3) uint8 BGR with each detection's cube (of its predicted size), name and score.

    Args:
        image_rgb: (H, W, 3) uint8. camera_matrix: (3, 3) K, pixels.
        detections: eval.detections.Detections in original-image pixels.
        cubes: {class id: (8, 3) canonical-order corners, mm}. class_names: {class id: name}.
        priors: {class id: (3,) size, mm} that a predicted scale multiplies, or None / {}
            (the cube's extent; see ``detection_cube``).
    """
    priors = priors or {}
    canvas = cv2.cvtColor(np.ascontiguousarray(image_rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
    for k, label in enumerate(int(v) for v in detections.labels):
        if label in cubes:
            scaling = None if detections.scalings is None else detections.scalings[k]
            cube = detection_cube(cubes[label], scaling, priors.get(label))
            drawing.draw_posed_cube(canvas, cube, geometry.axis_angle_to_matrix(detections.axis_angle[k]),
                                    detections.translations[k], camera_matrix, DETECTION_COLOR)
        x1, y1 = detections.boxes[k, :2]
        text = f"{class_names.get(label, label)} {detections.scores[k]:.2f}"
        drawing.draw_label(canvas, text, (x1, y1 - 4), DETECTION_COLOR)
    return canvas


# === BOP results ===

BOP_CLASS_NAME = re.compile(r"obj_(\d+)$")


@dataclasses.dataclass(frozen=True)
class BopOutput:
    """Where and how to write a BOP results CSV: path, scene id, {class id: BOP object id}."""

    path: str
    scene_id: int
    object_ids: dict


def bop_output(args, class_names, num_classes):
    """The BopOutput of ``--bop-csv`` (None without it); BadInput naming what is missing."""
    if args.bop_csv is None:
        return None
    scene_id = args.bop_scene_id
    if scene_id is None:
        folder = pathlib.Path(args.input)
        folder = folder.parent if folder.is_file() else folder
        scene = folder.parent.name if folder.name in ("rgb", "gray") else folder.name
        if not scene.isdigit():
            raise BadInput(f"--bop-csv needs the scene id: give --bop-scene-id, or an --input inside "
                           f"SPLIT/SCENE/rgb (got {args.input!r}).")
        scene_id = int(scene)
    if args.object_ids is not None:
        ids = [int(v) for v in args.object_ids.split(",")]
    else:
        matches = [BOP_CLASS_NAME.match(class_names.get(c, "")) for c in range(num_classes)]
        if not all(matches):
            raise BadInput("--bop-csv needs the BOP object id of each class: give --object-ids "
                           f"(classes are {class_names}).")
        ids = [int(m.group(1)) for m in matches]
    if len(ids) != num_classes:
        raise BadInput(f"--object-ids has {len(ids)} ids for {num_classes} classes.")
    return BopOutput(args.bop_csv, int(scene_id), dict(enumerate(ids)))


def bop_estimates(images, output: BopOutput):
    """The BopEstimates of the image records; images whose name is no integer image id are left out."""
    estimates, unnamed = [], []
    for image in images:
        stem = pathlib.Path(image["image"]).stem
        if not stem.isdigit():
            unnamed.append(image["image"])
            continue
        estimates.extend(
            BopEstimate(output.scene_id, int(stem), output.object_ids[d["class_id"]], d["score"],
                        np.asarray(d["rotation_matrix"]), np.asarray(d["translation"]), image["seconds"])
            for d in image["detections"])
    if unnamed:
        warnings.warn(f"--bop-csv: {len(unnamed)} images are not named by a BOP image id (e.g. {unnamed[0]}); "
                      "left out of the CSV.")
    return estimates


def bop_camera(path):
    """CameraSource of a BOP ``scene_camera.json``: each image id's K."""
    try:
        table = {im_id: entry["K"] for im_id, entry in read_scene_camera(path).items()}
    except (FileNotFoundError, ValueError) as error:
        raise BadInput(str(error)) from error
    if not table:
        raise BadInput(f"Camera file {path!r} has no image entry.")
    return CameraSource(next(iter(table.values())), table)


# === Run ===


def _image_record(name, image, K, scale, detections, class_names, priors=None):
    return {
        "image": name,
        "height": int(image.shape[0]),
        "width": int(image.shape[1]),
        "image_scale": float(scale),
        "camera_matrix": [[float(v) for v in row] for row in np.asarray(K)],
        "detections": detection_records(detections, class_names, priors),
    }


def _predict_all(predictor, bar, camera, output_dir, class_names, cubes, score_threshold, write_images):
    """(image records, names of unreadable frames, whether Ctrl-C stopped it) of the frames in ``bar``."""
    images, skipped, interrupted = [], [], False
    try:
        for name, image in bar:
            if image is None:
                warnings.warn(f"Skipping {name}: not a readable image.")
                skipped.append(name)
                continue
            K = camera.matrix_for(name)
            start = time.perf_counter()
            detections, scale = predict_frame(predictor, image, K, score_threshold)
            seconds = time.perf_counter() - start
            images.append(_image_record(name, image, K, scale, detections, class_names, predictor.priors)
                          | {"seconds": seconds})
            if write_images:
                cv2.imwrite(os.fspath(output_dir / name),
                            draw_detections(image, K, detections, cubes, class_names, predictor.priors))
            bar.set_postfix(detections=len(detections.scores))
    except KeyboardInterrupt:  # what was predicted so far is still written
        interrupted = True
    finally:
        bar.close()
    return images, skipped, interrupted


def run(predictor, frames, total, camera, output_dir, class_names, cubes, score_threshold=None,
        write_images=True, progress=True, bop=None):
    """Predicts every frame, writes drawn images and ``predictions.json`` (and ``bop``'s CSV).

    Args:
        predictor: Predictor. frames: iterator of (name, RGB or None); total: int or None.
        camera: CameraSource. output_dir: folder to write.
        class_names: {id: name}. cubes: {id: (8, 3) mm}.
        score_threshold: float or None (the model's own). write_images: bool. progress: bool (tqdm bar).
        bop: BopOutput or None.
    Returns:
        dict summary: images, skipped, skipped_files, detections, seconds, interrupted (Ctrl-C
        stopped it: the files hold the frames before), predictions (path), bop_csv (path, with ``bop``).
    """
    output_dir = pathlib.Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    bar = tqdm(frames, total=total, unit="img", disable=not progress, file=sys.stderr)
    images, skipped, interrupted = _predict_all(predictor, bar, camera, output_dir, class_names, cubes,
                                                score_threshold, write_images)
    summary = {
        "images": len(images),
        "skipped": len(skipped),
        "skipped_files": skipped,
        "detections": sum(len(i["detections"]) for i in images),
        "seconds": round(time.perf_counter() - start, 3),
        "interrupted": interrupted,
    }
    used = score_threshold if score_threshold is not None else predictor.score_threshold
    report = {"model": predictor.description, "score_threshold": used, "summary": summary,
              "images": images}
    path = write_atomically(output_dir / PREDICTIONS_FILE, json.dumps(report, indent=1, allow_nan=False))
    summary["predictions"] = str(path)
    if bop is not None:
        summary["bop_csv"] = str(write_bop_csv(bop.path, bop_estimates(images, bop)))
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
                        help="models_info.yml or JSON {class: {min_x.., size_x..} | [sx, sy, sz]} (mm) to draw "
                             "(default: the cubes of the run or export)")
    parser.add_argument("--object-ids", default=None, help="comma-separated models_info.yml id of each class")
    parser.add_argument("--cube-size", type=cli.positive_float, default=DEFAULT_CUBE_SIZE_MM,
                        help="side (mm) of the cube drawn for classes without one (in --cubes or the run)")
    parser.add_argument("--output", required=True, help="folder for the drawn images and predictions.json")
    parser.add_argument("--bop-csv", default=None,
                        help="also write a BOP results CSV; bop_toolkit reads the name METHOD_DATASET-SPLIT.csv "
                             "(e.g. epose_lmo-test.csv, no _ in METHOD)")
    parser.add_argument("--bop-scene-id", type=int, default=None,
                        help="--bop-csv: the scene id (default: the folder above rgb/ of --input)")
    parser.add_argument("--no-images", action="store_true", help="write only predictions.json")
    parser.add_argument("--max-frames", type=cli.positive_int, default=None, help="stop after this many frames")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-spin", action="store_true",
                        help="ONNX exports: ONNX Runtime's threads sleep between operators instead of spinning "
                             "(slower on cores of its own, much faster beside other busy processes)")
    return parser.parse_args(argv)


def _inputs(args):
    """(camera, (total, frames), predictor, class names, cubes, BopOutput or None) of the CLI flags.

    Raises BadInput on bad ones.
    """
    if args.camera_file is not None and pathlib.Path(args.camera_file).name.startswith("scene_camera"):
        camera = bop_camera(args.camera_file)
    else:
        camera = camera_source(args.camera_matrix, args.camera_file, args.image_id)
    frames = iter_frames(args.input, args.max_frames)
    with cli.reading(f"--weights {args.weights}", "give a complete weights file, run folder or export"):
        predictor = load_predictor(args)
    names = parse_class_names(args.class_names, predictor.num_classes) if args.class_names else {
        c: predictor.class_names.get(c, f"class_{c}") for c in range(predictor.num_classes)}
    object_ids = None if args.object_ids is None else [int(v) for v in args.object_ids.split(",")]
    if args.cubes is None:  # the run's or the export's own cubes, the --cube-size cube for classes without one
        cubes = {**read_cubes(None, predictor.num_classes, default_size=args.cube_size), **predictor.cubes}
    else:
        cubes = read_cubes(args.cubes, predictor.num_classes, object_ids, args.cube_size)
    return camera, frames, predictor, names, cubes, bop_output(args, names, predictor.num_classes)


def main(argv=None):
    """CLI entry; returns the exit code: 0, 2 on bad input, 130 on Ctrl-C (``epose.core.cli``)."""
    return run_cli(_main, argv, prog="inference.py")


def _main(argv):
    try:
        args = parse_args(argv)
    except SystemExit as error:
        return int(error.code or 0)
    cli.check_output_folder(args.output, "--output")
    if args.bop_csv is not None:
        cli.check_output_file(args.bop_csv, "--bop-csv", "epose_lmo-test.csv")
    try:
        camera, (total, frames), predictor, names, cubes, bop = _inputs(args)
    except (ValueError, KeyError) as error:  # a malformed value in a flag or in a file it names
        raise BadInput(str(error)) from error
    summary = run(predictor, frames, total, camera, args.output, names, cubes, args.score_threshold,
                  write_images=not args.no_images, progress=not args.no_progress, bop=bop)
    skipped = f": {', '.join(summary['skipped_files'])}" if summary["skipped"] else ""
    print(f"{summary['images']} images, {summary['detections']} detections, {summary['skipped']} unreadable "
          f"skipped{skipped}; wrote {summary['predictions']} ({summary['seconds']:.1f} s)")
    if bop is not None:
        print(f"BOP results written to {summary['bop_csv']}")
    if summary["interrupted"]:
        raise cli.Interrupted(f"stopped; the predictions of the {summary['images']} images before are in "
                              f"{summary['predictions']}")
    return 0
