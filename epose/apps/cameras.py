"""Camera intrinsics for inference: from a flag, a Linemod ``info.yml`` or a JSON file.

* ``parse_camera_matrix``: ``fx,fy,cx,cy`` or 9 row-major values.
* ``read_camera_file``: a Linemod ``info.yml`` (``{img_id: {cam_K: 9 values}}``,
  looked up by the image's integer file stem, else ``--image-id``, else its
  first entry) or JSON ``{"camera_matrix": 3x3 or [fx, fy, cx, cy]}`` /
  ``{"fx":..., "fy":..., "cx":..., "cy":...}``.

Every matrix is (3, 3) in pixels of the original images.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np

from epose.apps.runs import BadInput
from epose.core.meshes import read_yaml

FOCAL_KEYS = ("fx", "fy", "cx", "cy")


def matrix_from_values(values, what):
    """(3, 3) K from 4 values fx, fy, cx, cy or 9 row-major values; BadInput naming ``what`` otherwise."""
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
    return matrix_from_values(values, f"--camera-matrix {text!r}")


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


def _json_camera(path):
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise BadInput(f"Camera file {str(path)!r} is not valid JSON: {error}.") from error
    if isinstance(data, dict) and "camera_matrix" in data:
        return CameraSource(matrix_from_values(data["camera_matrix"], f"{path}: camera_matrix"))
    if isinstance(data, dict) and all(k in data for k in FOCAL_KEYS):
        return CameraSource(matrix_from_values([data[k] for k in FOCAL_KEYS], str(path)))
    raise BadInput(f"Camera file {str(path)!r} must hold {{\"camera_matrix\": 3x3 or [fx, fy, cx, cy]}} "
                   "or {\"fx\", \"fy\", \"cx\", \"cy\"}.")


def _info_yml_camera(path, image_id):
    data = read_yaml(path, "camera file")
    if "cam_K" in data:
        return CameraSource(matrix_from_values(data["cam_K"], f"{path}: cam_K"))
    entries = {int(key): matrix_from_values(value["cam_K"], f"{path}: entry {key} cam_K")
               for key, value in data.items() if isinstance(value, dict) and "cam_K" in value}
    if not entries:
        raise BadInput(f"Camera file {str(path)!r} has no cam_K entry; expected a Linemod info.yml "
                       "{img_id: {cam_K: [9 values], depth_scale: ...}}.")
    if image_id is None:
        return CameraSource(next(iter(entries.values())), entries)
    if int(image_id) not in entries:
        raise BadInput(f"--image-id {image_id} is not in {str(path)!r} (ids {min(entries)}..{max(entries)}).")
    return CameraSource(entries[int(image_id)])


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
    if path.suffix.lower() == ".json":
        return _json_camera(path)
    return _info_yml_camera(path, image_id)


def camera_source(camera_matrix=None, camera_file=None, image_id=None):
    """The CameraSource of the CLI flags (exactly one of the two must be given)."""
    if (camera_matrix is None) == (camera_file is None):
        raise BadInput("Give the intrinsics with exactly one of --camera-matrix fx,fy,cx,cy or --camera-file FILE.")
    if camera_matrix is not None:
        return CameraSource(parse_camera_matrix(camera_matrix))
    return read_camera_file(camera_file, image_id)
