"""debug.py smoke test on a generated dataset."""

import os

import cv2

import debug
from tests import _linemod_fixture as fixture


def test_debug_writes_loaded_and_augmented_pngs(tmp_path):
    fixture.make_linemod(str(tmp_path / "data"), object_ids=(1,), num_images=4, occlusion=True)
    out = tmp_path / "out"
    written = debug.main(["--out", str(out), "--num-images", "2", "--anchors", "--draw-2d-bboxes",
                          "--draw-class-names", "linemod", str(tmp_path / "data"), "--object-id", "1"])
    assert sorted(os.path.basename(p) for p in written) == [
        "0000_augmented.png", "0000_loaded.png", "0001_augmented.png", "0001_loaded.png"]
    image = cv2.imread(written[0])
    assert image.shape == (480, 640, 3)
    written = debug.main(["--out", str(out / "occ"), "--num-images", "1", "occlusion", str(tmp_path / "data"),
                          "--one-class"])
    assert len(written) == 2 and all(os.path.isfile(p) for p in written)
