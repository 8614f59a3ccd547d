"""Tiny nuScenes and KITTI datasets written by the tests, in each schema.

nuScenes (``write_nuscenes``): release v1.0-mini with two scenes,
"scene-0061" (mini_train, sample S1) and "scene-0103" (mini_val, sample S2),
160 x 90 images and K = [[100, 0, 80], [0, 100, 45], [0, 0, 1]].

* Ego pose of both samples: translation (10, 20, 0) m, yaw 90 deg (ego x =
  global y): quaternion (cos 45, 0, 0, sin 45).
* CAM_FRONT in the ego frame: translation (1, 0, 1.5) m, looking along ego
  x: camera (x, y, z) = ego (-y, -z, x), quaternion (0.5, -0.5, 0.5, -0.5).
  So ego point (X, Y, Z) is camera (-Y, 1.5 - Z, X - 1), and global point
  (gx, gy, gz) is ego (gy - 20, 10 - gx, gz).
* Sample S1's boxes, each meant for one filter rule (BOXES_S1 gives ego
  positions): "car_ok" kept (camera (-2, 0.5, 20), w l h = 2 4 1.5, heading
  along ego x), "ped_low_vis" visibility 1, "car_no_points" 0 points,
  "car_behind" behind the camera, "car_side" in front but outside the image,
  "animal" no detection class, "broken" whose instance token is missing.
* Also: a CAM_FRONT sweep (not a key frame), a LIDAR_TOP key frame and a
  CAM_FRONT_LEFT key frame whose ego pose token is missing (skipped).

KITTI (``write_kitti``): ``training/`` with ids 000000..000002 (200 x 100
images), ``ImageSets/train.txt`` (000000, 000001) and ``val.txt`` (000002),
P2 = [[700, 0, 100, 42], [0, 700, 50, 0], [0, 0, 1, 0]] (camera offset
b = (0.06, 0, 0) m).
"""

from __future__ import annotations

import json
import math
import pathlib

import cv2
import numpy as np

# === nuScenes ===

NUSCENES_K = [[100.0, 0.0, 80.0], [0.0, 100.0, 45.0], [0.0, 0.0, 1.0]]
NUSCENES_IMAGE_SIZE = (160, 90)
EGO_TRANSLATION = [10.0, 20.0, 0.0]
YAW_90 = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
CAMERA_TRANSLATION = [1.0, 0.0, 1.5]
CAMERA_ROTATION = [0.5, -0.5, 0.5, -0.5]

# name -> (ego position m, size w l h m, category, visibility token, lidar pts, radar pts)
BOXES_S1 = {
    "car_ok": ((21.0, 2.0, 1.0), (2.0, 4.0, 1.5), "vehicle.car", "4", 10, 0),
    "ped_low_vis": ((15.0, -1.0, 1.0), (0.6, 0.7, 1.8), "human.pedestrian.adult", "1", 5, 0),
    "car_no_points": ((25.0, -2.0, 1.0), (2.0, 4.0, 1.5), "vehicle.car", "3", 0, 0),
    "car_behind": ((-10.0, 0.0, 1.0), (2.0, 4.0, 1.5), "vehicle.car", "4", 20, 1),
    "car_side": ((10.0, 30.0, 1.0), (2.0, 4.0, 1.5), "vehicle.car", "4", 20, 1),
    "animal": ((18.0, 1.0, 0.5), (0.5, 1.0, 0.6), "animal", "4", 5, 0),
}
BOXES_S2 = {
    "bus_ok": ((31.0, 0.0, 1.75), (3.0, 10.0, 3.5), "vehicle.bus.rigid", "4", 50, 2),
}


def ego_to_global(point):
    """Global position of an ego-frame point for the fixture's ego pose (yaw 90 deg)."""
    x, y, z = point
    return [EGO_TRANSLATION[0] - y, EGO_TRANSLATION[1] + x, EGO_TRANSLATION[2] + z]


def _write_json(folder, name, records):
    with open(folder / f"{name}.json", "w", encoding="utf-8") as handle:
        json.dump(records, handle)


def _write_image(path, size, value=100):
    path.parent.mkdir(parents=True, exist_ok=True)
    width, height = size
    image = np.full((height, width, 3), value, dtype=np.uint8)
    image[:, : width // 2, 0] = 30
    cv2.imwrite(str(path), image)


def write_nuscenes(root):
    """Writes the fixture release under ``root``; returns ``root`` (a Path)."""
    root = pathlib.Path(root)
    tables = root / "v1.0-mini"
    tables.mkdir(parents=True, exist_ok=True)
    categories = sorted({spec[2] for spec in (*BOXES_S1.values(), *BOXES_S2.values())})
    category_token = {name: f"cat-{i}" for i, name in enumerate(categories)}
    _write_json(tables, "category", [
        {"token": token, "name": name, "description": ""} for name, token in category_token.items()
    ])
    _write_json(tables, "visibility", [
        {"token": token, "level": level, "description": ""}
        for token, level in (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))
    ])
    _write_json(tables, "sensor", [
        {"token": "sensor-front", "channel": "CAM_FRONT", "modality": "camera"},
        {"token": "sensor-front-left", "channel": "CAM_FRONT_LEFT", "modality": "camera"},
        {"token": "sensor-lidar", "channel": "LIDAR_TOP", "modality": "lidar"},
    ])
    _write_json(tables, "calibrated_sensor", [
        {"token": "cs-front", "sensor_token": "sensor-front", "translation": CAMERA_TRANSLATION,
         "rotation": CAMERA_ROTATION, "camera_intrinsic": NUSCENES_K},
        {"token": "cs-front-left", "sensor_token": "sensor-front-left", "translation": CAMERA_TRANSLATION,
         "rotation": CAMERA_ROTATION, "camera_intrinsic": NUSCENES_K},
        {"token": "cs-lidar", "sensor_token": "sensor-lidar", "translation": [0.0, 0.0, 1.8],
         "rotation": [1.0, 0.0, 0.0, 0.0], "camera_intrinsic": []},
    ])
    _write_json(tables, "ego_pose", [
        {"token": f"ego-{s}", "timestamp": 1000 * i, "translation": EGO_TRANSLATION, "rotation": YAW_90}
        for i, s in enumerate(("s1", "s2", "s1-sweep", "s1-lidar"))
    ])
    _write_json(tables, "scene", [
        {"token": "scene-a", "name": "scene-0061", "description": "", "log_token": "log-a",
         "nbr_samples": 1, "first_sample_token": "s1", "last_sample_token": "s1"},
        {"token": "scene-b", "name": "scene-0103", "description": "", "log_token": "log-b",
         "nbr_samples": 1, "first_sample_token": "s2", "last_sample_token": "s2"},
    ])
    _write_json(tables, "sample", [
        {"token": "s1", "timestamp": 0, "prev": "", "next": "", "scene_token": "scene-a"},
        {"token": "s2", "timestamp": 1000, "prev": "", "next": "", "scene_token": "scene-b"},
    ])

    def sample_data(token, sample, ego, cs, filename, key_frame=True):
        return {"token": token, "sample_token": sample, "ego_pose_token": ego, "calibrated_sensor_token": cs,
                "timestamp": 0, "fileformat": filename.rsplit(".", 1)[-1], "is_key_frame": key_frame,
                "height": NUSCENES_IMAGE_SIZE[1], "width": NUSCENES_IMAGE_SIZE[0], "filename": filename,
                "prev": "", "next": ""}

    records = [
        sample_data("sd-s1-front", "s1", "ego-s1", "cs-front", "samples/CAM_FRONT/s1.jpg"),
        sample_data("sd-s2-front", "s2", "ego-s2", "cs-front", "samples/CAM_FRONT/s2.jpg"),
        sample_data("sd-s1-sweep", "s1", "ego-s1-sweep", "cs-front", "sweeps/CAM_FRONT/s1.jpg", key_frame=False),
        sample_data("sd-s1-lidar", "s1", "ego-s1-lidar", "cs-lidar", "samples/LIDAR_TOP/s1.pcd.bin"),
        sample_data("sd-s1-front-left", "s1", "ego-missing", "cs-front-left", "samples/CAM_FRONT_LEFT/s1.jpg"),
    ]
    _write_json(tables, "sample_data", records)
    for record in records[:2]:
        _write_image(root / record["filename"], NUSCENES_IMAGE_SIZE)

    instances, annotations = [], []
    for sample, boxes in (("s1", BOXES_S1), ("s2", BOXES_S2)):
        for name, (position, size, category, visibility, lidar, radar) in boxes.items():
            instances.append({"token": f"inst-{name}", "category_token": category_token[category],
                              "nbr_annotations": 1, "first_annotation_token": f"ann-{name}",
                              "last_annotation_token": f"ann-{name}"})
            annotations.append({
                "token": f"ann-{name}", "sample_token": sample, "instance_token": f"inst-{name}",
                "visibility_token": visibility, "attribute_tokens": [], "translation": ego_to_global(position),
                "size": list(size), "rotation": YAW_90, "prev": "", "next": "",
                "num_lidar_pts": lidar, "num_radar_pts": radar,
            })
    annotations.append({
        "token": "ann-broken", "sample_token": "s1", "instance_token": "inst-missing", "visibility_token": "4",
        "attribute_tokens": [], "translation": ego_to_global((20.0, 0.0, 1.0)), "size": [2.0, 4.0, 1.5],
        "rotation": YAW_90, "prev": "", "next": "", "num_lidar_pts": 3, "num_radar_pts": 0,
    })
    _write_json(tables, "instance", instances)
    _write_json(tables, "sample_annotation", annotations)
    return root


# === KITTI ===

KITTI_P2 = [[700.0, 0.0, 100.0, 42.0], [0.0, 700.0, 50.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
KITTI_IMAGE_SIZE = (200, 100)

KITTI_LABELS = {
    "000000": [
        "Car 0.00 0 -1.57 80.00 30.00 140.00 80.00 1.50 1.60 4.00 1.00 1.50 20.00 0.30",
        "Pedestrian 0.20 1 0.00 10.00 20.00 30.00 50.00 1.80 0.60 0.80 -3.00 1.60 15.00 1.20",
        "Cyclist 0.40 2 0.00 150.00 40.00 170.00 70.00 1.70 0.60 1.80 4.00 1.60 18.00 -0.50",
        "Van 0.00 0 0.00 40.00 30.00 70.00 75.00 2.00 1.80 4.50 -2.00 1.60 25.00 0.00",
        "DontCare -1 -1 -10 150.00 10.00 190.00 40.00 -1 -1 -1 -1000 -1000 -1000 -10",
        "Car 0.00 3 0.00 0.00 30.00 30.00 80.00 1.50 1.60 4.00 -6.00 1.50 30.00 0.00",
    ],
    "000001": [
        "Car 0.00 0 0.00 100.00 40.00 160.00 90.00 1.40 1.70 3.90 2.00 1.60 12.00 1.57",
    ],
    "000002": [
        "Pedestrian 0.00 0 0.00 60.00 20.00 80.00 70.00 1.75 0.65 0.90 0.50 1.70 10.00 0.00",
    ],
}


def _calib_text(P2):
    flat = " ".join(f"{v:.6e}" for v in np.asarray(P2, dtype=np.float64).ravel())
    identity = " ".join(f"{v:.6e}" for v in np.eye(3).ravel())
    zeros = " ".join(f"{v:.6e}" for v in np.zeros(12))
    return (
        f"P0: {zeros}\nP1: {zeros}\nP2: {flat}\nP3: {zeros}\n"
        f"R0_rect: {identity}\nTr_velo_to_cam: {zeros}\nTr_imu_to_velo: {zeros}\n"
    )


def write_kitti(root, labels=None):
    """Writes the fixture KITTI root; ``labels`` overrides ``KITTI_LABELS``. Returns the root Path."""
    root = pathlib.Path(root)
    labels = KITTI_LABELS if labels is None else labels
    training = root / "training"
    for folder in ("image_2", "label_2", "calib"):
        (training / folder).mkdir(parents=True, exist_ok=True)
    for image_id, lines in labels.items():
        _write_image(training / "image_2" / f"{image_id}.png", KITTI_IMAGE_SIZE)
        (training / "label_2" / f"{image_id}.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
        (training / "calib" / f"{image_id}.txt").write_text(_calib_text(KITTI_P2), encoding="utf-8")
    (root / "ImageSets").mkdir(exist_ok=True)
    (root / "ImageSets" / "train.txt").write_text("000000\n000001\n", encoding="utf-8")
    (root / "ImageSets" / "val.txt").write_text("000002\n", encoding="utf-8")
    return root
