"""debug.py on a generated dataset: the PNG files, and bad input with exit code 2."""

import cv2
import pytest

import debug
from tests import _linemod_fixture as fixture


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    fixture.make_linemod(str(root), object_ids=(1,), num_images=4, occlusion=True)
    return root


def test_debug_writes_loaded_and_augmented_pngs(data, tmp_path):
    out = tmp_path / "out"
    assert debug.main(["--out", str(out), "--num-images", "2", "--anchors", "--draw-2d-bboxes",
                       "--draw-class-names", "linemod", str(data), "--object-id", "1"]) == 0
    written = sorted(p.name for p in out.iterdir())
    assert written == ["0000_augmented.png", "0000_loaded.png", "0001_augmented.png", "0001_loaded.png"]
    image = cv2.imread(str(out / "0000_loaded.png"))
    assert image.shape == (480, 640, 3)
    assert debug.main(["--out", str(out / "occ"), "--num-images", "1", "occlusion", str(data), "--one-class"]) == 0
    assert sorted(p.name for p in (out / "occ").iterdir()) == ["0000_augmented.png", "0000_loaded.png"]


def test_the_cube_is_drawn_where_the_object_is(data, tmp_path):
    """With --no-annotations the only green pixels are gone: the cube is what draws them."""
    common = ["--num-images", "1", "--no-color-augmentation", "--no-6dof-augmentation"]
    assert debug.main(["--out", str(tmp_path / "cube"), *common, "linemod", str(data), "--object-id", "1"]) == 0
    assert debug.main(["--out", str(tmp_path / "bare"), *common, "--no-annotations",
                       "linemod", str(data), "--object-id", "1"]) == 0
    cube = cv2.imread(str(tmp_path / "cube" / "0000_loaded.png"))
    bare = cv2.imread(str(tmp_path / "bare" / "0000_loaded.png"))
    changed = (cube != bare).any(axis=2)
    assert changed.sum() > 100
    assert (cube[changed][:, 1] >= cube[changed][:, [0, 2]].max(axis=1)).mean() > 0.9  # mostly green


def test_bad_input_exits_2_with_one_message(data, tmp_path, capsys):
    assert debug.main(["--out", str(tmp_path), "linemod", str(data), "--object-id", "3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("debug.py: error:") and "Object id 3" in err and len(err.strip().splitlines()) == 1
    assert debug.main(["--out", str(tmp_path), "kitti", str(tmp_path / "nowhere")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        debug.main(["--num-images", "0", "linemod", str(data)])
    assert exit_.value.code == 2 and "--num-images must be >= 1, got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        debug.main([])
    assert exit_.value.code == 2 and "choose a dataset: linemod [PATH]" in capsys.readouterr().err
