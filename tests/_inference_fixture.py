"""A tiny ePose model (phi 0 layers, 128 px input, 2 classes, scale subnet) with spread scores."""

import numpy as np

SIZE = 128
NUM_CLASSES = 2
FX, FY, CX, CY = 572.4114, 573.57043, 325.2611, 242.04899


def tiny_model(score_threshold=0.3, seed=0, **overrides):
    """EfficientPose at input 128 whose class-net biases are randomised, so scores spread over (0, 1);
    ``overrides``: further ``ModelConfig`` fields."""
    import efficientpose as ep

    model = ep.build_efficientpose(0, NUM_CLASSES, scale_subnet=True, input_size=SIZE,
                                   score_threshold=score_threshold, **overrides)
    rng = np.random.default_rng(seed)
    head = model.training.get_layer("class_net")
    for layer in head.predict:
        bias = layer.bias
        bias.assign(rng.normal(-1.0, 2.0, size=tuple(bias.shape)).astype(np.float32))
    return model


def tiny_inputs(seed):
    """A batch of 2: (2, SIZE, SIZE, 3) standard-normal images and their (2, 6) camera vectors."""
    rng = np.random.default_rng(seed)
    image = rng.standard_normal((2, SIZE, SIZE, 3)).astype(np.float32)
    camera = np.array([[FX, FY, CX, CY, 1000.0, 0.2], [FX, FY, CX, CY, 1000.0, 0.25]], np.float32)
    return image, camera


def camera_matrix():
    """(3, 3) Linemod intrinsics, pixels."""
    return np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])


def write_images(folder, sizes=((120, 160), (200, 100), (96, 96)), seed=1):
    """PNG files of random shapes on noise; returns their paths."""
    import cv2

    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, (h, w) in enumerate(sizes):
        image = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        cv2.rectangle(image, (w // 4, h // 4), (3 * w // 4, 3 * h // 4), (0, 200, 255), -1)
        path = folder / f"{k:04d}.png"
        cv2.imwrite(str(path), image)
        paths.append(path)
    return paths


def check_inference_on(weights, tmp_path):
    """Runs ``inference.py`` on one written image with ``weights`` (a model or an export) and
    checks that predictions.json holds that image with detections that carry a scale."""
    import json

    import inference

    write_images(tmp_path / "images", sizes=((120, 160),))
    out = tmp_path / "out"
    assert inference.main(["--weights", str(weights), "--input", str(tmp_path / "images"), "--camera-matrix",
                           f"{FX},{FY},{CX},{CY}", "--output", str(out), "--no-progress"]) == 0
    report = json.loads((out / "predictions.json").read_text())
    assert report["summary"]["images"] == 1 and report["images"][0]["detections"]
    assert "scale" in report["images"][0]["detections"][0]
