"""What a synthetic dataset holds: its objects, camera, scene sampling settings and checks."""

import dataclasses
import json

import numpy as np

from epose.core import datasets

# The Linemod camera (pixels, 640x480 images).
LINEMOD_K = ((572.4114, 0.0, 325.2611), (0.0, 573.57043, 242.04899), (0.0, 0.0, 1.0))
LINEMOD_SIZE = (640, 480)
# Occlusion: object id -> (Linemod name, grey value in merged_masks).
OCCLUSION_OBJECTS = {
    obj_id: (datasets.object_name(obj_id), datasets.OCCLUSION_MASK_VALUES[obj_id])
    for obj_id in datasets.OCCLUSION_OBJECT_IDS
}
SCENES = ("linemod", "occlusion")
# How the dataset is written: the Linemod_preprocessed layout, or the BOP layout (scene_gt.json, ...).
LAYOUTS = ("linemod", "bop")
VIEWPOINTS = ("upright", "uniform")
UP_AXES = ("x", "y", "z")
INFO_FILE = "synthetic_info.yml"
FORMAT_VERSION = 1


class SyntheticDataError(ValueError):
    """Bad settings for a synthetic dataset (the message names the value)."""


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One object of a synthetic dataset.

    name: str. The name used on the command line (e.g. "duck").
    obj_id: int. The Linemod-style object id (folder ``data/NN``, ``obj_NN.ply``).
    mesh_file: str. A path relative to ``pybullet_data`` or an absolute path (a user mesh).
    diameter_mm: float or None. The diameter the mesh is scaled to; None keeps its size.
    symmetric: bool. Whether the shape is symmetric (ADD-S in evaluation).
    rgba: (4,) floats in [0, 1]. Colour of the mesh (multiplies its texture, if any).
    units: str. Unit of the mesh file when diameter_mm is None ("mm", "cm" or "m").
    symmetry_order: int. For a symmetric shape: 0 for a continuous symmetry about its axis
        (a torus, a ball), n >= 2 for n-fold (a quarter turn maps a 2x2 lego brick onto itself:
        4). The BOP layout writes it as ``symmetries_continuous`` or ``symmetries_discrete``.
    """

    name: str
    obj_id: int
    mesh_file: str
    diameter_mm: float = None
    symmetric: bool = False
    rgba: tuple = (1.0, 1.0, 1.0, 1.0)
    units: str = "mm"
    symmetry_order: int = 0


# The built-in objects: pybullet_data meshes in the slots of the 8 Occlusion objects, scaled to
# about the diameters of the Linemod objects they stand for. Ids 10 and 11 are symmetric, as
# eggbox and glue are in Linemod, and so is the lego brick (8): a 2x2 brick of one colour that a
# quarter turn about its studs maps onto itself.
OBJECTS = (
    ObjectSpec("teddy", 1, "teddy2_VHACD_CHs.obj", 102.0, False, (0.62, 0.42, 0.25, 1.0)),
    ObjectSpec("mug", 5, "objects/mug.obj", 200.0, False, (0.85, 0.2, 0.2, 1.0)),
    ObjectSpec("bunny", 6, "bunny.obj", 155.0, False, (0.9, 0.85, 0.8, 1.0)),
    ObjectSpec("lego", 8, "lego/lego.obj", 250.0, True, (1.0, 0.85, 0.2, 1.0), symmetry_order=4),
    ObjectSpec("duck", 9, "duck.obj", 109.0, False),
    ObjectSpec("torus", 10, "torus/torus_textured.obj", 165.0, True),
    ObjectSpec("soccerball", 11, "soccerball.obj", 176.0, True),
    ObjectSpec("domino", 12, "domino/domino.obj", 146.0, False),
)


@dataclasses.dataclass(frozen=True)
class SceneParams:
    """How scenes are sampled. Distances in mm, fractions in [0, 1]."""

    depth_range_mm: tuple = (400.0, 1200.0)
    truncation_probability: float = 0.08  # target may leave the image partly
    max_distractors: int = 3
    occluder_probability: float = 0.5  # a distractor goes in front of the target
    min_visible_fraction: float = 0.5  # linemod scene: the target stays this visible
    valid_visible_fraction: float = 0.1  # occlusion scene: valid pose threshold
    valid_min_pixels: int = 50
    shadow_probability: float = 0.3
    noise_sigma: tuple = (0.0, 4.0)  # grey levels
    blur_probability: float = 0.3
    near_m: float = 0.05
    far_m: float = 6.0
    placement_tries: int = 5
    # Rotation of the linemod scene's target: "upright" puts the camera on the upper
    # hemisphere of the object's up axis, as Linemod's turntable sequences do (elevation
    # above the object's ground plane, any azimuth, the camera rolled a little);
    # "uniform" samples SO(3) uniformly. Distractors and the occlusion scene stay uniform.
    viewpoints: str = "upright"
    up_axis: str = "y"  # the up axis of the meshes' frames: "+y" is the OBJ convention
    elevation_deg: tuple = (10.0, 80.0)
    roll_deg: float = 30.0  # the camera's roll about its optical axis, uniform in +-roll_deg


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """What to render.

    scene: "linemod" (one folder per object, the object in every image) or "occlusion"
        (folder 02, every object in every image).
    num_images: int >= 1. Images per folder.
    seed: int. Same seed, same dataset.
    objects: tuple of ObjectSpec.
    width, height: image size in pixels.
    camera_K: 3x3 intrinsics (pixels), row-major tuples.
    train_fraction: share of the ids in train.txt (the rest in test.txt).
    layout: "linemod" (the Linemod_preprocessed layout) or "bop" (the BOP layout: the same
        images in ``train/`` and ``test/`` scene folders with scene_gt.json, ...).
    """

    scene: str = "linemod"
    num_images: int = 50
    seed: int = 0
    objects: tuple = OBJECTS
    width: int = 640
    height: int = 480
    camera_K: tuple = LINEMOD_K
    train_fraction: float = 0.8
    params: SceneParams = SceneParams()
    layout: str = "linemod"

    @property
    def total_images(self) -> int:
        """Images the dataset holds: num_images per object (linemod) or in data/02 (occlusion)."""
        return self.num_images * (len(self.objects) if self.scene == "linemod" else 1)

    def describe(self) -> dict:
        """The settings as plain data (written to synthetic_info.yml).

        ``layout`` appears only for the BOP layout: the Linemod layout is the default, and a
        dataset's description names only what sets it apart.
        """
        described = {
            "format_version": FORMAT_VERSION,
            "scene": self.scene,
            "num_images": int(self.num_images),
            "seed": int(self.seed),
            "width": int(self.width),
            "height": int(self.height),
            "camera_K": [float(v) for row in self.camera_K for v in row],
            "train_fraction": float(self.train_fraction),
            # symmetry_order only where it is set: the description names what sets an object apart.
            "objects": [{key: value for key, value in dataclasses.asdict(obj).items()
                         if not (key == "symmetry_order" and value == 0)} | {"rgba": list(obj.rgba)}
                        for obj in self.objects],
            # Plain lists, as the YAML file reads back.
            "params": json.loads(json.dumps(dataclasses.asdict(self.params))),
        }
        if self.layout != "linemod":
            described["layout"] = self.layout
        return described


def camera_for(width: int, height: int, K=LINEMOD_K, size=LINEMOD_SIZE) -> tuple:
    """K (3x3 tuples, pixels) of a camera of ``size`` (width, height) rescaled to width x height."""
    sx, sy = width / size[0], height / size[1]
    K = np.asarray(K, dtype=np.float64)
    scaled = np.array([[K[0, 0] * sx, 0.0, (K[0, 2] + 0.5) * sx - 0.5],
                       [0.0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5], [0.0, 0.0, 1.0]])
    return tuple(tuple(float(v) for v in row) for row in scaled)


def validate(spec: DatasetSpec) -> None:
    """Raises SyntheticDataError naming the first bad setting."""
    if spec.scene not in SCENES:
        raise SyntheticDataError(f"Unknown scene {spec.scene!r}; use one of {SCENES}.")
    if spec.layout not in LAYOUTS:
        raise SyntheticDataError(f"Unknown layout {spec.layout!r}; use one of {LAYOUTS}.")
    if int(spec.num_images) < 1:
        raise SyntheticDataError(f"num_images must be at least 1, got {spec.num_images}.")
    if spec.width < 16 or spec.height < 16:
        raise SyntheticDataError(f"Image size {spec.width}x{spec.height} is too small (at least 16x16).")
    if not 0.0 < spec.train_fraction <= 1.0:
        raise SyntheticDataError(f"train_fraction must be in (0, 1], got {spec.train_fraction}.")
    if not spec.objects:
        raise SyntheticDataError("No objects to render.")
    params = spec.params
    if params.viewpoints not in VIEWPOINTS:
        raise SyntheticDataError(f"Unknown viewpoints {params.viewpoints!r}; use one of {VIEWPOINTS}.")
    if params.up_axis not in UP_AXES:
        raise SyntheticDataError(f"Unknown up_axis {params.up_axis!r}; use one of {UP_AXES}.")
    low, high = params.elevation_deg
    if not -90.0 <= low <= high <= 90.0:
        raise SyntheticDataError(
            f"elevation_deg must be (low, high) with -90 <= low <= high <= 90 degrees, got {params.elevation_deg}.")
    if not 0.0 <= params.roll_deg <= 180.0:
        raise SyntheticDataError(f"roll_deg must be in [0, 180] degrees, got {params.roll_deg}.")
    ids = [obj.obj_id for obj in spec.objects]
    if len(set(ids)) != len(ids) or min(ids) < 1 or max(ids) > 99:
        raise SyntheticDataError(f"Object ids must be distinct and in 1..99, got {ids}.")
    if spec.scene == "occlusion":
        foreign = sorted(set(ids) - set(OCCLUSION_OBJECTS))
        if foreign:
            raise SyntheticDataError(
                f"The occlusion scene holds only the Occlusion ids {sorted(OCCLUSION_OBJECTS)}; got {foreign}.")


def train_count(count: int, train_fraction: float) -> int:
    """How many of ``count`` images the split (``writer.split_ids``) puts in the training part: each part
    non-empty when there are 2 images or more."""
    num_train = int(round(train_fraction * count))
    return min(max(num_train, 1), count - 1) if count > 1 else count
