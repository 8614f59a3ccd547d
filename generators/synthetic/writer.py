"""Writing a synthetic dataset in the Linemod_preprocessed or the BOP layout, atomically.

``generate_dataset(out, spec)`` writes ``data/NN/{rgb,mask,depth}/0000.png``, ``gt.yml``,
``info.yml``, ``train.txt``, ``test.txt``, ``models/obj_NN.ply`` (mm) and
``models/models_info.yml``; the occlusion scene writes ``data/02`` with all objects in every
image, ``merged_masks/`` and ``valid_poses/<name>/<k>.txt``. Every image draws its randomness
from ``numpy.random.default_rng([seed, folder_id, image_id])``: same seed, same dataset.

With ``spec.layout == "bop"`` the same images (same seed, same pictures and poses) are written
in the BOP layout (docs/formats/bop.md): the ids of train.txt go to
``train/SCENE/``, the others to ``test/SCENE/`` (SCENE = the object id, or 2 for the occlusion
scene; image ids kept), each with ``rgb/IMID.png``, ``depth/IMID.png`` (mm, depth_scale 1),
``mask/IMID_GTID.png`` (the whole silhouette in the image), ``mask_visib/IMID_GTID.png`` (its
visible pixels), ``scene_gt.json``, ``scene_camera.json`` and ``scene_gt_info.json``; then
``models/obj_OBJID.ply`` and ``models/models_info.json``, ``camera.json`` and
``test_targets_bop19.json`` (the test instances at least 10 % visible, as BOP'19). The
silhouette is the whole mesh rasterised, also beyond the image (as bop_toolkit's
``calc_gt_info.py`` renders on a larger canvas), so ``px_count_all`` counts the pixels outside
the image too, ``bbox_obj`` may reach outside it, and ``visib_fract = px_count_visib /
px_count_all``. A
symmetric object (``ObjectSpec.symmetric``) is written with one continuous symmetry about the
model axis whose bounding-box size differs most from the other two (the torus's axis; for the
ball, whichever is longest), or with ``symmetry_order`` n >= 2 as the n - 1 turns of its
discrete n-fold symmetry about that axis (the lego brick's quarter turns about its studs).

A run writes into ``DIR.tmp-XXXX`` and renames it to DIR at the end; the marker
``DIR/synthetic_info.yml`` (the generation settings) is written last. A kill while the rename
replaces a dataset (``--overwrite``, ``epose.core.files.replace_directory``) leaves the old one
as ``.DIR.XXXX.old``, which the next run puts back before it looks at DIR. The temporary folder
holds the mesh copies pybullet loads, and the record ``.DIR.tmp-XXXX.owner`` beside it names its
writer's PID from before the folder exists until after its rename
(``epose.core.locks.claim_folder``), so the next run removes what a killed run left
(``remove_dead_writers``), and nothing of a run stays elsewhere.
"""

import json
import os
import pathlib
import secrets
import shutil

import cv2
import numpy as np
import yaml

from epose.core import datasets, files, geometry, locks, meshes
from generators.synthetic import scene
from generators.synthetic.objects import prepare_object
from generators.synthetic.renderer import Renderer
from generators.synthetic.spec import (INFO_FILE, OCCLUSION_OBJECTS, DatasetSpec, SyntheticDataError, train_count,
                                      validate)


# === Layout ===


def image_rng(seed: int, folder_id: int, image_id: int) -> np.random.Generator:
    """The random generator of one image: independent of the order images are rendered in."""
    return np.random.default_rng([int(seed), int(folder_id), int(image_id)])


def write_png(path: pathlib.Path, image: np.ndarray) -> None:
    """Writes an image; RGB (H, W, 3) arrays are converted to OpenCV's BGR order."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"Could not write {path}.")


def write_yaml(path: pathlib.Path, data) -> None:
    """Writes data as block YAML with flow-style lists (as the Linemod files)."""
    path.write_text(yaml.safe_dump(data, default_flow_style=None, sort_keys=True, width=1000), encoding="utf-8")


def split_ids(ids, seed: int, folder_id: int, train_fraction: float) -> tuple:
    """(train ids, test ids): disjoint, seeded, sorted; each part non-empty when there are 2 ids or more."""
    ids = np.asarray(sorted(ids))
    order = np.random.default_rng([int(seed), int(folder_id), 2**31 - 1]).permutation(len(ids))
    num_train = train_count(len(ids), train_fraction)
    return sorted(int(i) for i in ids[order[:num_train]]), sorted(int(i) for i in ids[order[num_train:]])


def write_split(folder: pathlib.Path, ids, seed: int, folder_id: int, train_fraction: float) -> None:
    """train.txt and test.txt: disjoint, seeded, 4-digit ids one per line."""
    train, test = split_ids(ids, seed, folder_id, train_fraction)
    for name, chosen in (("train.txt", train), ("test.txt", test)):
        (folder / name).write_text("".join(f"{i:04d}\n" for i in chosen), encoding="utf-8")


def write_meshes(root: pathlib.Path, objects, id_digits: int) -> pathlib.Path:
    """models/obj_<id>.ply (mm, the object's colour), the id with ``id_digits`` digits; returns models/."""
    models = root / "models"
    models.mkdir(parents=True, exist_ok=True)
    for obj in objects:
        colour = np.round(np.asarray(obj.spec.rgba[:3]) * 255).astype(np.uint8)
        meshes.write_ply(models / f"obj_{obj.spec.obj_id:0{id_digits}d}.ply", obj.mesh, colour)
    return models


def write_models(root: pathlib.Path, objects) -> None:
    """models/obj_NN.ply (mm) and models/models_info.yml."""
    models = write_meshes(root, objects, 2)
    meshes.write_models_info(models / "models_info.yml", {obj.spec.obj_id: obj.info for obj in objects})


def make_folders(folder: pathlib.Path, names) -> None:
    """Creates folder/<name> for each name."""
    for name in names:
        (folder / name).mkdir(parents=True, exist_ok=True)


def info_entry(spec: DatasetSpec) -> dict:
    """An info.yml entry: cam_K (9, row-major, pixels) and depth_scale."""
    return {"cam_K": [float(v) for row in spec.camera_K for v in row], "depth_scale": 1.0}


def write_annotations(folder: pathlib.Path, gts: dict, spec: DatasetSpec, folder_id: int) -> None:
    """gt.yml (gts: image id -> gt.yml entries), info.yml, train.txt and test.txt of one data folder."""
    write_yaml(folder / "gt.yml", gts)
    write_yaml(folder / "info.yml", {i: info_entry(spec) for i in range(spec.num_images)})
    write_split(folder, range(spec.num_images), spec.seed, folder_id, spec.train_fraction)


def write_linemod_scene(root, renderer, objects, spec: DatasetSpec, progress) -> None:
    """data/NN for every object: the object in each of num_images images."""
    for obj in objects:
        obj_id = obj.spec.obj_id
        folder = root / "data" / f"{obj_id:02d}"
        make_folders(folder, ("rgb", "mask", "depth"))
        gts = {}
        for image_id in range(spec.num_images):
            rng = image_rng(spec.seed, obj_id, image_id)
            result = scene.render_linemod_image(renderer, objects, obj_id, rng, spec)
            name = f"{image_id:04d}.png"
            write_png(folder / "rgb" / name, result["rgb"])
            write_png(folder / "mask" / name, result["mask"])
            write_png(folder / "depth" / name, result["depth_mm"])
            gts[image_id] = result["gt"]
            progress()
        write_annotations(folder, gts, spec, obj_id)


def write_occlusion_scene(root, renderer, objects, spec: DatasetSpec, progress) -> None:
    """data/02: every object in each image, merged_masks and valid_poses/<name>/<k>.txt."""
    folder = root / "data" / f"{datasets.OCCLUSION_SCENE_ID:02d}"
    pose_folders = [f"valid_poses/{name}" for name, _ in OCCLUSION_OBJECTS.values()]
    make_folders(folder, ["rgb", "merged_masks", "depth"] + pose_folders)
    gts, counts = {}, {obj_id: 0 for obj_id in OCCLUSION_OBJECTS}
    for image_id in range(spec.num_images):
        rng = image_rng(spec.seed, datasets.OCCLUSION_SCENE_ID, image_id)
        result = scene.render_occlusion_image(renderer, objects, rng, spec)
        name = f"{image_id:04d}.png"
        write_png(folder / "rgb" / name, result["rgb"])
        write_png(folder / "merged_masks" / name, result["merged_mask"])
        write_png(folder / "depth" / name, result["depth_mm"])
        gts[image_id] = result["gt"]
        for entry in result["gt"]:
            if entry["obj_id"] in result["valid"]:
                write_valid_pose(folder, entry, image_id, counts[entry["obj_id"]])
                counts[entry["obj_id"]] += 1
        progress()
    write_annotations(folder, gts, spec, datasets.OCCLUSION_SCENE_ID)


def write_valid_pose(folder, entry: dict, image_id: int, index: int) -> None:
    """valid_poses/<name>/<index>.txt: the pose (R row-major, t mm) and, last, the image id."""
    name = OCCLUSION_OBJECTS[entry["obj_id"]][0]
    lines = [" ".join(f"{v:.8f}" for v in entry["cam_R_m2c"]), " ".join(f"{v:.6f}" for v in entry["cam_t_m2c"]),
             str(image_id)]
    (folder / "valid_poses" / name / f"{index}.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")


# === BOP layout ===

BOP_SPLITS = ("train", "test")
# BOP's convention: a test target is an instance at least 10 % visible.
BOP_TARGET_MIN_VISIBILITY = 0.1


def write_json(path: pathlib.Path, data) -> None:
    """Writes data as JSON (BOP's files: keys are ids as strings)."""
    path.write_text(json.dumps(data, sort_keys=False), encoding="utf-8")


def bop_bbox(xs, ys) -> list:
    """bop_toolkit's ``calc_2d_bbox`` of pixel columns xs and rows ys: [x, y, w, h] with w = max - min;
    [-1, -1, -1, -1] for no pixel."""
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    x, y = int(np.min(xs)), int(np.min(ys))
    return [x, y, int(np.max(xs)) - x, int(np.max(ys)) - y]


# Sub-pixels per pixel side when rasterising a silhouette: a pixel belongs to it when more than
# half its area is covered, as a renderer sampling pixel centres about decides (plain polygon
# filling also takes every pixel an edge touches: a ring of half a pixel too many).
SILHOUETTE_SUPERSAMPLING = 4


def silhouette(mesh: meshes.Mesh, R, t_mm, K, width: int, height: int) -> tuple:
    """The unoccluded silhouette of a posed mesh, also where it leaves the image.

    Returns:
        (mask (height, width) bool inside the image, pixels of the whole silhouette (outside
        the image too), bbox_obj [x, y, w, h] in image pixels, possibly reaching outside it).
    """
    n = SILHOUETTE_SUPERSAMPLING
    pixels = geometry.project_posed_points(mesh.vertices, np.asarray(R), np.asarray(t_mm), K)
    low = np.floor(pixels.min(axis=0)).astype(int) - 1
    size = np.ceil(pixels.max(axis=0)).astype(int) + 2 - low
    canvas = np.zeros((size[1] * n, size[0] * n), np.uint8)
    sub = (pixels - low + 0.5) * n - 0.5  # pixel i spans [i - 0.5, i + 0.5]; sub-pixel j likewise
    cv2.fillPoly(canvas, list(np.round(sub[mesh.faces] * 16).astype(np.int32)), 1, lineType=cv2.LINE_8, shift=4)
    covered = canvas.reshape(size[1], n, size[0], n).mean(axis=(1, 3)) > 0.5
    ys, xs = np.nonzero(covered)
    xs, ys = xs + low[0], ys + low[1]
    inside = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
    mask = np.zeros((height, width), bool)
    mask[ys[inside], xs[inside]] = True
    return mask, int(len(xs)), bop_bbox(xs, ys)


def bop_instance(obj, entry: dict, visible: np.ndarray, depth_mm: np.ndarray, spec: DatasetSpec) -> dict:
    """One instance in the BOP layout: its scene_gt and scene_gt_info entries and its two masks.

    Args:
        obj: PreparedObject. entry: the scene's gt.yml entry (cam_R_m2c, cam_t_m2c, obj_id).
        visible: (H, W) bool, the instance's visible pixels. depth_mm: (H, W) uint16.
    """
    R = np.asarray(entry["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
    full, count_all, bbox_obj = silhouette(obj.mesh, R, entry["cam_t_m2c"], np.asarray(spec.camera_K),
                                           spec.width, spec.height)
    full |= visible  # rasterisation and renderer differ by a pixel at edges: the visible part stays inside
    count_visib = int(np.count_nonzero(visible))
    count_all = max(count_all, int(np.count_nonzero(full)))
    rows, cols = np.nonzero(visible)
    return {
        "gt": {"cam_R_m2c": list(entry["cam_R_m2c"]), "cam_t_m2c": list(entry["cam_t_m2c"]),
               "obj_id": int(entry["obj_id"])},
        "info": {"bbox_obj": bbox_obj, "bbox_visib": bop_bbox(cols, rows), "px_count_all": count_all,
                 "px_count_valid": int(np.count_nonzero(depth_mm[full] > 0)), "px_count_visib": count_visib,
                 "visib_fract": count_visib / count_all if count_all else 0.0},
        "mask": full.astype(np.uint8) * 255,
        "mask_visib": visible.astype(np.uint8) * 255,
    }


def visible_masks(result: dict) -> list:
    """(H, W) bool visible pixels of each gt entry of a rendered image (linemod: the target's mask;
    occlusion: its grey value in the merged mask)."""
    if "merged_mask" in result:
        return [result["merged_mask"] == OCCLUSION_OBJECTS[entry["obj_id"]][1] for entry in result["gt"]]
    return [result["mask"] > 0]


def write_bop_scene(root, objects, spec: DatasetSpec, folder_id: int, render, progress) -> list:
    """train/SCENE and test/SCENE of one scene (SCENE = folder_id); returns its test targets.

    Args:
        render: callable(rng) -> a scene.render_*_image result.
    """
    by_id = {obj.spec.obj_id: obj for obj in objects}
    train, test = split_ids(range(spec.num_images), spec.seed, folder_id, spec.train_fraction)
    parts = {split: ids for split, ids in zip(BOP_SPLITS, (train, test)) if ids}
    tables = {split: {"scene_gt": {}, "scene_camera": {}, "scene_gt_info": {}} for split in parts}
    folders = {split: root / split / f"{folder_id:06d}" for split in parts}
    for folder in folders.values():
        make_folders(folder, ("rgb", "depth", "mask", "mask_visib"))
    targets = []
    for split, ids in parts.items():
        folder, table = folders[split], tables[split]
        for image_id in ids:
            result = render(image_rng(spec.seed, folder_id, image_id))
            write_png(folder / "rgb" / f"{image_id:06d}.png", result["rgb"])
            write_png(folder / "depth" / f"{image_id:06d}.png", result["depth_mm"])
            instances = [bop_instance(by_id[entry["obj_id"]], entry, visible, result["depth_mm"], spec)
                         for entry, visible in zip(result["gt"], visible_masks(result))]
            for gt_id, instance in enumerate(instances):
                for kind in ("mask", "mask_visib"):
                    write_png(folder / kind / f"{image_id:06d}_{gt_id:06d}.png", instance[kind])
            key = str(image_id)
            table["scene_gt"][key] = [instance["gt"] for instance in instances]
            table["scene_gt_info"][key] = [instance["info"] for instance in instances]
            table["scene_camera"][key] = info_entry(spec)
            if split == "test":
                targets.extend(image_targets(folder_id, image_id, instances))
            progress()
        for name, content in table.items():
            write_json(folder / f"{name}.json", content)
    return targets


def image_targets(scene_id: int, im_id: int, instances) -> list:
    """test_targets_bop19.json entries of one image: per object, its instances at least 10 % visible."""
    counts = {}
    for instance in instances:
        if instance["info"]["visib_fract"] >= BOP_TARGET_MIN_VISIBILITY:
            obj_id = instance["gt"]["obj_id"]
            counts[obj_id] = counts.get(obj_id, 0) + 1
    return [{"im_id": int(im_id), "inst_count": count, "obj_id": int(obj_id), "scene_id": int(scene_id)}
            for obj_id, count in sorted(counts.items())]


def symmetry_axis(info: dict) -> list:
    """The model axis (unit (3,) list) whose bounding-box size differs most from the other two's mean."""
    sizes = np.array([info[f"size_{a}"] for a in "xyz"])
    gaps = [abs(sizes[i] - np.delete(sizes, i).mean()) for i in range(3)]
    return [float(v) for v in np.eye(3)[int(np.argmax(gaps))]]


def bop_model_info(obj) -> dict:
    """The models_info.json entry of an object: diameter, min_*, size_* (mm), and its symmetry."""
    entry = {key: round(float(value), 6) for key, value in obj.info.items()}
    if obj.spec.symmetric and obj.spec.symmetry_order >= 2:
        axis = np.asarray(symmetry_axis(obj.info))
        turns = [geometry.axis_angle_to_matrix(axis * 2.0 * np.pi * k / obj.spec.symmetry_order)
                 for k in range(1, obj.spec.symmetry_order)]
        # 4x4 row-major model-frame transforms; the meshes are centred, so no translation.
        entry["symmetries_discrete"] = [[round(float(v), 9) for v in np.block(
            [[turn, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]).ravel()] for turn in turns]
    elif obj.spec.symmetric:
        entry["symmetries_continuous"] = [{"axis": symmetry_axis(obj.info), "offset": [0.0, 0.0, 0.0]}]
    return entry


def write_bop_models(root: pathlib.Path, objects) -> None:
    """models/obj_OBJID.ply (mm) and models/models_info.json."""
    models = write_meshes(root, objects, 6)
    write_json(models / "models_info.json", {str(obj.spec.obj_id): bop_model_info(obj) for obj in objects})


def write_bop_dataset(root, renderer, objects, spec: DatasetSpec, progress) -> None:
    """Every scene of spec in the BOP layout, then camera.json and test_targets_bop19.json."""
    if spec.scene == "linemod":
        targets = []
        for obj in objects:
            def render(rng, target=obj.spec.obj_id):
                return scene.render_linemod_image(renderer, objects, target, rng, spec)
            targets += write_bop_scene(root, objects, spec, obj.spec.obj_id, render, progress)
    else:
        targets = write_bop_scene(root, objects, spec, datasets.OCCLUSION_SCENE_ID,
                                  lambda rng: scene.render_occlusion_image(renderer, objects, rng, spec), progress)
    K = np.asarray(spec.camera_K)
    write_json(root / "camera.json", {"cx": float(K[0, 2]), "cy": float(K[1, 2]), "depth_scale": 1.0,
                                      "fx": float(K[0, 0]), "fy": float(K[1, 1]),
                                      "height": int(spec.height), "width": int(spec.width)})
    write_json(root / "test_targets_bop19.json", targets)


# === Publishing ===

# Inside the temporary folder: the mesh files written for pybullet (removed before publishing).
MESH_SCRATCH = ".meshes"


def is_complete(path) -> bool:
    """Whether path holds a finished dataset (the marker is written last)."""
    path = pathlib.Path(path)
    has_models = (path / "data").is_dir() and (path / "models" / "models_info.yml").is_file()
    return (path / INFO_FILE).is_file() or has_models


def read_info(path) -> dict:
    """The settings a finished synthetic dataset was made with ({} if there are none)."""
    marker = pathlib.Path(path) / INFO_FILE
    return yaml.safe_load(marker.read_text(encoding="utf-8")) if marker.is_file() else {}


def check_target(out: pathlib.Path, overwrite: bool) -> None:
    """Refuses a file at out, and an existing dataset or a non-empty folder unless overwrite."""
    if not out.exists():
        return
    if not out.is_dir():
        raise SyntheticDataError(f"{out} is a file; --out must name a folder (new, empty, or a dataset to replace).")
    if overwrite:
        return
    if is_complete(out):
        raise SyntheticDataError(f"{out} already holds a complete dataset; pass --overwrite to replace it.")
    if any(out.iterdir()):
        raise SyntheticDataError(f"{out} exists and is not an empty folder; pass --overwrite to replace it.")


def publish(tmp: pathlib.Path, out: pathlib.Path, overwrite: bool) -> None:
    """Renames the finished tmp folder to out, checking out again: another run may have filled it meanwhile."""
    check_target(out, overwrite)
    files.replace_directory(tmp, out)


def generate_dataset(out, spec: DatasetSpec, overwrite: bool = False, progress=None) -> pathlib.Path:
    """Renders the dataset described by spec into the folder out.

    Args:
        out: str or Path. The dataset folder (created; must not hold a dataset unless overwrite).
        spec: DatasetSpec.
        overwrite: bool. Replace an existing folder.
        progress: optional callable(done, total) called after each image.

    Returns:
        The Path of the finished dataset.
    """
    validate(spec)
    out = pathlib.Path(out).expanduser().absolute()
    # An --overwrite killed between its two renames left the old dataset as a backup: put back first.
    files.clear_leftovers(out)
    check_target(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    locks.remove_dead_writers(out.parent, f"{out.name}.tmp-")
    tmp = out.parent / f"{out.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    # Claimed before it exists and released after the rename: whatever a kill leaves
    # (a partial folder, or none), a record naming a dead process is beside it.
    owner = locks.claim_folder(tmp)
    renderer = None
    try:
        tmp.mkdir()
        work = tmp / MESH_SCRATCH
        work.mkdir()
        objects = [prepare_object(obj, work) for obj in spec.objects]
        renderer = Renderer(objects, spec.width, spec.height, spec.camera_K, spec.params)
        counter = _Counter(spec.total_images, progress)
        if spec.layout == "bop":
            write_bop_dataset(tmp, renderer, objects, spec, counter)
            write_bop_models(tmp, objects)
        else:
            writer = write_linemod_scene if spec.scene == "linemod" else write_occlusion_scene
            writer(tmp, renderer, objects, spec, counter)
            write_models(tmp, objects)  # models and marker last: a partial folder never looks complete
        shutil.rmtree(work)
        write_yaml(tmp / INFO_FILE, spec.describe())
        publish(tmp, out, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        owner.unlink(missing_ok=True)
        if renderer is not None:
            renderer.close()
    return out


class _Counter:
    """Counts rendered images and reports them to an optional callback(done, total)."""

    def __init__(self, total: int, callback):
        self.done, self.total, self.callback = 0, total, callback

    def __call__(self) -> None:
        self.done += 1
        if self.callback is not None:
            self.callback(self.done, self.total)
