"""Writing a synthetic dataset in the Linemod_preprocessed layout, atomically.

``generate_dataset(out, spec)`` writes ``data/NN/{rgb,mask,depth}/0000.png``, ``gt.yml``,
``info.yml``, ``train.txt``, ``test.txt``, ``models/obj_NN.ply`` (mm) and
``models/models_info.yml``; the occlusion scene writes ``data/02`` with all objects in every
image, ``merged_masks/`` and ``valid_poses/<name>/<k>.txt``. Every image draws its randomness
from ``numpy.random.default_rng([seed, folder_id, image_id])``: same seed, same dataset.

A run writes into ``DIR.tmp-XXXX`` and renames it to DIR at the end; the marker
``DIR/synthetic_info.yml`` (the generation settings) is written last.
"""

import pathlib
import shutil
import tempfile

import cv2
import numpy as np
import yaml

from epose.core import datasets, files, meshes
from generators.synthetic import scene
from generators.synthetic.objects import prepare_object
from generators.synthetic.renderer import Renderer
from generators.synthetic.spec import INFO_FILE, OCCLUSION_OBJECTS, DatasetSpec, SyntheticDataError, validate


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


def write_split(folder: pathlib.Path, ids, seed: int, folder_id: int, train_fraction: float) -> None:
    """train.txt and test.txt: disjoint, seeded, 4-digit ids one per line."""
    ids = np.asarray(sorted(ids))
    order = np.random.default_rng([int(seed), int(folder_id), 2**31 - 1]).permutation(len(ids))
    num_train = int(round(train_fraction * len(ids)))
    num_train = min(max(num_train, 1), len(ids) - 1) if len(ids) > 1 else len(ids)
    for name, chosen in (("train.txt", ids[order[:num_train]]), ("test.txt", ids[order[num_train:]])):
        (folder / name).write_text("".join(f"{i:04d}\n" for i in sorted(chosen)), encoding="utf-8")


def write_models(root: pathlib.Path, objects) -> None:
    """models/obj_NN.ply (mm) and models/models_info.yml."""
    models = root / "models"
    models.mkdir(parents=True, exist_ok=True)
    for obj in objects:
        colour = np.round(np.asarray(obj.spec.rgba[:3]) * 255).astype(np.uint8)
        meshes.write_ply(models / f"obj_{obj.spec.obj_id:02d}.ply", obj.mesh, colour)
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


# === Publishing ===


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
    check_target(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=f"{out.name}.tmp-", dir=out.parent))
    renderer = None
    try:
        with tempfile.TemporaryDirectory(prefix="epose-meshes-") as work:
            objects = [prepare_object(obj, pathlib.Path(work)) for obj in spec.objects]
            renderer = Renderer(objects, spec.width, spec.height, spec.camera_K, spec.params)
            writer = write_linemod_scene if spec.scene == "linemod" else write_occlusion_scene
            writer(tmp, renderer, objects, spec, _Counter(spec.total_images, progress))
            write_models(tmp, objects)  # models and marker last: a partial folder never looks complete
        write_yaml(tmp / INFO_FILE, spec.describe())
        publish(tmp, out, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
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
