"""Synthetic datasets: layout, yml contents, models_info, pose convention, determinism, failures."""

import ast
import dataclasses
import os
import pathlib
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import plyfile
import pytest
import yaml

pytest.importorskip("pybullet")

from epose.core import geometry, meshes

from generators import default_data, synthetic  # noqa: E402
from generators.synthetic import renderer, scene  # noqa: E402

PROJECT_ROOT = pathlib.Path(__file__).resolve().parents[2]
SMALL = (320, 240)
NO_DISTRACTORS = dataclasses.replace(synthetic.SceneParams(), max_distractors=0, truncation_probability=0.0)


def small_spec(**overrides) -> synthetic.DatasetSpec:
    """A tiny dataset: 2 objects (one symmetric), 4 images each, 320x240."""
    fields = dict(num_images=4, seed=3, objects=synthetic.select_objects(["duck", "soccerball"]),
                  width=SMALL[0], height=SMALL[1], camera_K=synthetic.camera_for(*SMALL))
    fields.update(overrides)
    return synthetic.DatasetSpec(**fields)


def mask_box(mask) -> list:
    """[x, y, w, h] (pixels, inclusive extent) of the True pixels, [0, 0, 0, 0] when none."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return [0, 0, 0, 0]
    return [int(cols.min()), int(rows.min()), int(cols.max() - cols.min()) + 1, int(rows.max() - rows.min()) + 1]


def read_yaml(path):
    return yaml.safe_load(pathlib.Path(path).read_text())


def ply_vertices(path) -> np.ndarray:
    vertex = plyfile.PlyData.read(str(path))["vertex"]
    return np.stack([np.asarray(vertex[a], dtype=np.float64) for a in "xyz"], axis=1)


def write_box_ply(path, size=(40.0, 60.0, 100.0), offset=(5.0, -3.0, 20.0), text=True):
    """A hand-made box (8 vertices, 12 triangles), corner at offset, sizes in the file's units."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=np.float64)
    vertices = corners * np.asarray(size) + np.asarray(offset)
    faces = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
             [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    vertex = np.array([tuple(v) for v in vertices], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    face = np.array([(f,) for f in faces], dtype=[("vertex_indices", "i4", (3,))])
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex"), plyfile.PlyElement.describe(face, "face")],
                    text=text).write(str(path))
    return path


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    """Never touch the real cache."""
    monkeypatch.setenv(default_data.ENV_VAR, str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def linemod_dataset(tmp_path_factory):
    return synthetic.generate_dataset(tmp_path_factory.mktemp("lm") / "ds", small_spec())


@pytest.fixture(scope="module")
def occlusion_dataset(tmp_path_factory):
    spec = small_spec(scene="occlusion", objects=synthetic.OBJECTS, num_images=3)
    return synthetic.generate_dataset(tmp_path_factory.mktemp("occ") / "ds", spec)


# === Meshes ===


def test_models_info_of_a_hand_made_box(tmp_path):
    mesh = meshes.centred(meshes.load_mesh(write_box_ply(tmp_path / "box.ply")))
    info = meshes.model_info(mesh.vertices)
    assert info["diameter"] == pytest.approx(np.sqrt(40**2 + 60**2 + 100**2), abs=1e-4)
    assert [info[f"min_{a}"] for a in "xyz"] == pytest.approx([-20.0, -30.0, -50.0], abs=1e-5)
    assert [info[f"size_{a}"] for a in "xyz"] == pytest.approx([40.0, 60.0, 100.0], abs=1e-5)


def test_diameter_is_the_largest_vertex_distance():
    points = np.random.default_rng(0).normal(size=(300, 3)) * [10.0, 20.0, 30.0]
    brute = max(np.linalg.norm(points - p, axis=1).max() for p in points)
    assert geometry.object_diameter(points) == pytest.approx(brute, rel=1e-12)
    flat = points * [1.0, 1.0, 0.0]  # degenerate hull: falls back to all vertices
    assert geometry.object_diameter(flat) == pytest.approx(max(np.linalg.norm(flat - p, axis=1).max() for p in flat))


def test_obj_reader_fans_quads_and_converts_units(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 0.1 0 0\nv 0.1 0.2 0\nv 0 0.2 0\nv 9 9 9\nvt 0 0\nf 1/1 2/1 3/1 4/1\n")
    mesh = meshes.load_mesh(path, units="m")
    assert mesh.faces.shape == (2, 3)
    assert len(mesh.vertices) == 4  # the unused vertex is dropped
    assert mesh.vertices.max(axis=0) == pytest.approx([100.0, 200.0, 0.0])


def test_ply_round_trip(tmp_path):
    mesh = meshes.load_mesh(write_box_ply(tmp_path / "box.ply", text=False))
    meshes.write_ply(tmp_path / "out.ply", mesh, color=(10, 20, 30))
    again = meshes.load_mesh(tmp_path / "out.ply")
    np.testing.assert_allclose(again.vertices, mesh.vertices, atol=1e-4)
    np.testing.assert_array_equal(again.faces, mesh.faces)


def test_bad_meshes_name_the_file(tmp_path):
    with pytest.raises(meshes.MeshError, match="missing.ply"):
        meshes.load_mesh(tmp_path / "missing.ply")
    corrupt = tmp_path / "corrupt.ply"
    corrupt.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n\x00")
    with pytest.raises(meshes.MeshError, match="corrupt.ply"):
        meshes.load_mesh(corrupt)
    (tmp_path / "mesh.stl").write_text("solid")
    with pytest.raises(meshes.MeshError, match="mesh.stl"):
        meshes.load_mesh(tmp_path / "mesh.stl")


# === Settings and camera geometry ===


def test_occlusion_objects_are_the_dataset_facts():
    assert synthetic.OCCLUSION_OBJECTS == {
        1: ("ape", 21), 5: ("can", 106), 6: ("cat", 128), 8: ("driller", 170),
        9: ("duck", 191), 10: ("eggbox", 213), 11: ("glue", 234), 12: ("holepuncher", 255),
    }


def test_total_images():
    assert small_spec().total_images == 8  # 2 objects x 4 images
    assert small_spec(scene="occlusion", num_images=3).total_images == 3  # one folder, data/02


def test_camera_for_halves_the_linemod_camera():
    K = np.asarray(synthetic.camera_for(320, 240))
    # Pixel centres are integers: c' = (c + 0.5) / 2 - 0.5.
    np.testing.assert_allclose(K, [[286.2057, 0.0, 162.38055], [0.0, 286.785215, 120.774495], [0.0, 0.0, 1.0]])


def test_projection_matrix_reproduces_the_pinhole_camera():
    """A point (100, -50, 800) mm lands where K puts it.

    u = 572.4114 * 100 / 800 + 325.2611, v = -573.57043 * 50 / 800 + 242.04899.
    """
    near, far, width, height = 0.05, 6.0, 640, 480
    eye = renderer.VIEW_MATRIX @ [0.1, -0.05, 0.8, 1.0]  # metres, OpenCV camera -> OpenGL camera
    clip = renderer.projection_matrix(synthetic.LINEMOD_K, width, height, near, far) @ eye
    ndc = clip[:3] / clip[3]
    u = (ndc[0] + 1) / 2 * width - 0.5  # OpenGL window pixel i spans [i, i + 1]
    v = height - (ndc[1] + 1) / 2 * height - 0.5  # OpenGL rows count from the bottom
    assert u == pytest.approx(396.812525, abs=1e-6) and v == pytest.approx(206.200838125, abs=1e-6)
    assert renderer.linear_depth(np.array([(ndc[2] + 1) / 2]), near, far)[0] == pytest.approx(0.8)


def test_back_project_and_occluders():
    K = np.asarray(synthetic.LINEMOD_K)
    np.testing.assert_allclose(scene.back_project(K, 325.2611, 242.04899, 500.0), [0.0, 0.0, 500.0])
    np.testing.assert_allclose(scene.back_project(K, 325.2611 + 572.4114, 242.04899, 500.0), [500.0, 0.0, 500.0])
    target = scene.Placement(0, np.eye(3), np.array([0.0, 0.0, 1000.0]), 50.0)
    params = synthetic.SceneParams()
    for seed in range(20):
        t = scene.occluder_translation(np.random.default_rng(seed), K, target, 30.0, params)
        assert t is None or (t[2] <= 1000.0 - 50.0 - 30.0 and t[2] >= params.depth_range_mm[0] * 0.6)


def test_only_the_default_data_imports_the_renderer():
    """The renderer is a tool: no dataset reader imports it (generators.default_data renders the default)."""
    users = []
    for path in (PROJECT_ROOT / "generators").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [f"{node.module}.{a.name}" for a in node.names]
            if any(name.startswith("generators.synthetic") for name in names):
                users.append(path.name)
    assert users == ["default_data.py"]
    code = "import sys, generators.synthetic; print('pybullet' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], cwd=PROJECT_ROOT, capture_output=True, text=True)
    assert result.stdout.strip() == "False", result.stderr  # pybullet is loaded only to render


# === Layout and contents ===


def test_linemod_layout(linemod_dataset):
    root, spec = linemod_dataset, small_spec()
    ids = [obj.obj_id for obj in spec.objects]
    assert sorted(p.name for p in (root / "data").iterdir()) == [f"{i:02d}" for i in ids]
    for obj_id in ids:
        folder = root / "data" / f"{obj_id:02d}"
        for kind in ("rgb", "mask", "depth"):
            assert sorted(p.name for p in (folder / kind).iterdir()) == [f"{i:04d}.png" for i in range(4)]
        rgb = cv2.imread(str(folder / "rgb" / "0000.png"), cv2.IMREAD_UNCHANGED)
        mask = cv2.imread(str(folder / "mask" / "0000.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(folder / "depth" / "0000.png"), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (SMALL[1], SMALL[0], 3) and rgb.dtype == np.uint8
        assert mask.shape == SMALL[::-1] and set(np.unique(mask)) <= {0, 255} and mask.max() == 255
        assert depth.dtype == np.uint16 and np.all((depth > 0) >= (mask > 0))
        train = (folder / "train.txt").read_text().split()
        test = (folder / "test.txt").read_text().split()
        assert not set(train) & set(test) and sorted(train + test) == [f"{i:04d}" for i in range(4)]
        assert len(train) == 3
    assert (root / synthetic.INFO_FILE).is_file()


def test_gt_and_info_yml(linemod_dataset):
    K = np.asarray(small_spec().camera_K)
    for obj_id in (9, 11):
        folder = linemod_dataset / "data" / f"{obj_id:02d}"
        gt, info = read_yaml(folder / "gt.yml"), read_yaml(folder / "info.yml")
        assert sorted(gt) == sorted(info) == [0, 1, 2, 3]
        for image_id, entries in gt.items():
            (entry,) = entries
            assert sorted(entry) == ["cam_R_m2c", "cam_t_m2c", "obj_bb", "obj_id"]
            assert entry["obj_id"] == obj_id
            R = np.reshape(entry["cam_R_m2c"], (3, 3))
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
            assert 400 <= entry["cam_t_m2c"][2] <= 1200
            mask = cv2.imread(str(folder / "mask" / f"{image_id:04d}.png"), cv2.IMREAD_GRAYSCALE)
            assert entry["obj_bb"] == mask_box(mask > 0)
            np.testing.assert_allclose(np.reshape(info[image_id]["cam_K"], (3, 3)), K)
            assert info[image_id]["depth_scale"] == 1.0


def test_models_match_models_info(linemod_dataset):
    infos = read_yaml(linemod_dataset / "models" / "models_info.yml")
    assert sorted(infos) == [9, 11]
    for obj_id, target in ((9, 109.0), (11, 176.0)):
        vertices = ply_vertices(linemod_dataset / "models" / f"obj_{obj_id:02d}.ply")
        expected = meshes.model_info(vertices)
        for key, value in expected.items():
            assert infos[obj_id][key] == pytest.approx(value, abs=1e-3), key
        assert infos[obj_id]["diameter"] == pytest.approx(target, rel=1e-4)
        np.testing.assert_allclose(vertices.min(0) + vertices.max(0), 0.0, atol=1e-3)  # centred


# === Pose convention ===


def test_projected_model_lands_on_the_mask(tmp_path):
    """x = K (R X + t): the projected vertices' box is the mask's box, and depth matches Z."""
    spec = small_spec(width=640, height=480, camera_K=synthetic.LINEMOD_K, num_images=3, params=NO_DISTRACTORS,
                      objects=synthetic.select_objects(["lego", "mug", "torus"]))
    root = synthetic.generate_dataset(tmp_path / "ds", spec)
    K = np.asarray(synthetic.LINEMOD_K)
    for obj in spec.objects:
        folder = root / "data" / f"{obj.obj_id:02d}"
        vertices = ply_vertices(root / "models" / f"obj_{obj.obj_id:02d}.ply")
        for image_id, (entry,) in read_yaml(folder / "gt.yml").items():
            R, t = np.reshape(entry["cam_R_m2c"], (3, 3)), np.asarray(entry["cam_t_m2c"])
            pixels = geometry.project_posed_points(vertices, R, t, K)
            x, y, w, h = entry["obj_bb"]
            assert w > 0 and h > 0
            np.testing.assert_allclose(pixels.min(0), [x, y], atol=2.0)
            np.testing.assert_allclose(pixels.max(0), [x + w - 1, y + h - 1], atol=2.0)
            mask = cv2.imread(str(folder / "mask" / f"{image_id:04d}.png"), cv2.IMREAD_GRAYSCALE) > 0
            near_mask = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # within 2 px
            inside = np.round(pixels).astype(int)
            assert near_mask[inside[:, 1], inside[:, 0]].mean() > 0.99  # vertices land on the object
            depth = cv2.imread(str(folder / "depth" / f"{image_id:04d}.png"), cv2.IMREAD_UNCHANGED)
            nearest = (vertices @ R.T + t)[:, 2].min()
            assert abs(depth[mask].min() - nearest) <= 3.0  # mm


def test_occlusion_scene(occlusion_dataset):
    folder = occlusion_dataset / "data" / "02"
    assert sorted(p.name for p in (occlusion_dataset / "data").iterdir()) == ["02"]
    gt = read_yaml(folder / "gt.yml")
    grey = {obj_id: value for obj_id, (_, value) in synthetic.OCCLUSION_OBJECTS.items()}
    for image_id, entries in gt.items():
        assert [e["obj_id"] for e in entries] == sorted(grey)
        merged = cv2.imread(str(folder / "merged_masks" / f"{image_id:04d}.png"), cv2.IMREAD_GRAYSCALE)
        assert set(np.unique(merged)) <= {0} | set(grey.values())
        for entry in entries:
            assert entry["obj_bb"] == mask_box(merged == grey[entry["obj_id"]])
    name_to_id = {name: obj_id for obj_id, (name, _) in synthetic.OCCLUSION_OBJECTS.items()}
    assert sorted(p.name for p in (folder / "valid_poses").iterdir()) == sorted(name_to_id)
    valid = 0
    for name, obj_id in name_to_id.items():
        for txt in (folder / "valid_poses" / name).glob("*.txt"):
            lines = [line.strip() for line in txt.open() if line != ""]
            image_id = int(lines[-1])  # what the Occlusion reader takes
            merged = cv2.imread(str(folder / "merged_masks" / f"{image_id:04d}.png"), cv2.IMREAD_GRAYSCALE)
            assert np.count_nonzero(merged == grey[obj_id]) >= synthetic.SceneParams().valid_min_pixels
            valid += 1
    assert valid >= 8


# === Determinism and safety ===


def dataset_bytes(root: pathlib.Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_dataset(tmp_path):
    spec = small_spec(objects=synthetic.select_objects(["teddy"]), num_images=3, width=160, height=120,
                      camera_K=synthetic.camera_for(160, 120))
    first = dataset_bytes(synthetic.generate_dataset(tmp_path / "a", spec))
    second = dataset_bytes(synthetic.generate_dataset(tmp_path / "b", spec))
    assert first == second
    other = dataset_bytes(synthetic.generate_dataset(tmp_path / "c", dataclasses.replace(spec, seed=4)))
    assert other["data/01/gt.yml"] != first["data/01/gt.yml"]


def test_failed_run_leaves_nothing(tmp_path, monkeypatch):
    calls = []
    real = scene.render_linemod_image

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) > 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(scene, "render_linemod_image", failing)
    with pytest.raises(KeyboardInterrupt):
        synthetic.generate_dataset(tmp_path / "ds", small_spec(width=160, height=120))
    assert list(tmp_path.iterdir()) == []


def test_killed_run_never_looks_complete(tmp_path):
    out = tmp_path / "ds"
    command = [sys.executable, "-m", "generators.synthetic", "--out", str(out), "--num-images", "500",
               "--width", "160", "--height", "120", "--quiet"]
    # Its own temporary folder: a kill must leave nothing in it either (the mesh scratch lives in the run's folder).
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    process = subprocess.Popen(command, cwd=PROJECT_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               env={**os.environ, "TMPDIR": str(scratch)})
    try:
        deadline = time.time() + 30
        while not list(tmp_path.glob("ds.tmp-*/data/01/rgb/0001.png")) and time.time() < deadline:
            time.sleep(0.05)
        assert process.poll() is None, "the run ended before it could be killed"
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert not out.exists() and not synthetic.is_complete(out)
    (leftover,) = tmp_path.glob("ds.tmp-*")
    assert not synthetic.is_complete(leftover)
    assert synthetic.main(["--out", str(out), "--num-images", "1", "--objects", "duck",
                           "--width", "160", "--height", "120", "--quiet"]) == 0
    assert synthetic.is_complete(out)
    # The rerun removed the dead writer's folder; the killed run left nothing in its temporary folder.
    assert sorted(path.name for path in tmp_path.iterdir()) == ["ds", "scratch"]
    assert list(scratch.iterdir()) == []


def test_the_writers_record_spans_the_folders_life_and_a_dead_writers_record_is_removed(tmp_path, monkeypatch):
    import json
    import socket

    from epose.core import locks
    from tests._processes import dead_pid

    seen = []
    render = scene.render_linemod_image

    def watching(*args, **kwargs):
        (record,) = tmp_path.glob(".ds.tmp-*.owner")
        seen.append((json.loads(record.read_text())["pid"], (tmp_path / record.name[1:-len(".owner")]).is_dir()))
        return render(*args, **kwargs)

    monkeypatch.setattr(scene, "render_linemod_image", watching)
    # What a writer killed just after renaming its folder leaves: its record, naming a dead process.
    gone = {"pid": dead_pid(), "host": socket.gethostname()}
    (tmp_path / ".ds.tmp-gone.owner").write_text(json.dumps(gone))
    synthetic.generate_dataset(tmp_path / "ds", small_spec(num_images=1, objects=synthetic.select_objects(["duck"])))
    assert seen == [(os.getpid(), True)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    assert not list((tmp_path / "ds").rglob("*" + locks.OWNER_FILE))


def test_refuses_to_overwrite_unless_asked(tmp_path, capsys):
    args = ["--out", str(tmp_path / "ds"), "--num-images", "1", "--objects", "9", "--width", "160", "--height", "120",
            "--quiet"]
    assert synthetic.main(args) == 0
    assert synthetic.main(args) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert synthetic.main(args + ["--overwrite", "--seed", "5"]) == 0
    assert synthetic.read_info(tmp_path / "ds")["seed"] == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


# === User meshes and bad input ===


def test_user_mesh_cli(tmp_path, capsys):
    mesh = write_box_ply(tmp_path / "box.ply", size=(0.04, 0.06, 0.1), offset=(0.0, 0.0, 0.0))
    out = tmp_path / "ds"
    assert synthetic.main(["--out", str(out), "--num-images", "2", "--mesh", str(mesh), "--mesh-units", "m",
                           "--width", "160", "--height", "120"]) == 0
    assert "images/s" in capsys.readouterr().out
    info = read_yaml(out / "models" / "models_info.yml")
    assert sorted(info) == [1]
    assert info[1]["diameter"] == pytest.approx(np.sqrt(40**2 + 60**2 + 100**2), abs=1e-3)
    assert info[1]["size_z"] == pytest.approx(100.0, abs=1e-3)
    assert sorted(p.name for p in (out / "data").iterdir()) == ["01"]
    assert not list(out.rglob("*.obj"))


@pytest.mark.parametrize("extra, message", [
    (["--mesh", "nowhere/missing.ply"], "missing.ply"),
    (["--objects", "giraffe"], "giraffe"),
    (["--num-images", "0"], "num_images"),
    (["--scene", "occlusion", "--objects", "duck", "--mesh", "x.ply"], "not both"),
])
def test_bad_input_exits_2(tmp_path, capsys, extra, message):
    args = ["--out", str(tmp_path / "ds"), "--num-images", "1"] + extra
    assert synthetic.main(args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()


def test_refuses_a_file_as_out(tmp_path, capsys):
    target = tmp_path / "ds"
    target.write_text("keep me")
    assert synthetic.main(["--out", str(target), "--num-images", "1", "--objects", "duck", "--width", "160",
                           "--height", "120", "--overwrite", "--quiet"]) == 2
    assert "is a file" in capsys.readouterr().err
    assert target.read_text() == "keep me" and sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_corrupt_ply_exits_2(tmp_path, capsys):
    corrupt = tmp_path / "broken.ply"
    corrupt.write_text("ply\nthis is not a header\n")
    assert synthetic.main(["--out", str(tmp_path / "ds"), "--num-images", "1", "--mesh", str(corrupt)]) == 2
    assert "broken.ply" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.ply"]


def test_cli_as_module(tmp_path):
    result = subprocess.run([sys.executable, "-m", "generators.synthetic", "--out", str(tmp_path / "ds"),
                             "--num-images", "0"], cwd=PROJECT_ROOT, capture_output=True, text=True)
    assert result.returncode == 2 and "num_images" in result.stderr


# === The built-in default ===


def test_default_dataset_is_made_once(tmp_path, monkeypatch, capsys):
    spec = small_spec(objects=synthetic.select_objects(["duck"]), num_images=2, width=160, height=120,
                      camera_K=synthetic.camera_for(160, 120))
    monkeypatch.setenv(default_data.ENV_VAR, str(tmp_path / "cache"))
    path = default_data.default_linemod_path(spec)
    assert path == tmp_path / "cache" / default_data.FOLDER_NAME
    assert synthetic.is_complete(path) and str(path) in capsys.readouterr().out

    def no_render(*args, **kwargs):
        raise AssertionError("rendered again")

    monkeypatch.setattr(synthetic, "generate_dataset", no_render)
    assert default_data.default_linemod_path(spec) == path
    assert str(path) in capsys.readouterr().out


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.delenv(default_data.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HOME", str(tmp_path))
    if sys.platform.startswith("linux"):
        assert default_data.cache_dir() == tmp_path / "xdg" / "efficientpose"
    assert default_data.cache_dir().name == "efficientpose"
    assert default_data.DEFAULT_SPEC.num_images * len(default_data.DEFAULT_SPEC.objects) >= 1000


# === The readers accept what the writer makes ===


def test_readers_load_synthetic_datasets(linemod_dataset, occlusion_dataset):
    linemod = pytest.importorskip("generators.linemod")
    occlusion = pytest.importorskip("generators.occlusion")
    reader = linemod.LinemodGenerator(linemod_dataset, 11, train=True, phi=0, batch_size=1)
    assert reader.size() == 3
    annotations = reader.load_annotations(0)
    assert annotations["rotations"][0, 3] == 1.0  # object 11 is symmetric
    reader = occlusion.OcclusionGenerator(occlusion_dataset, train=False, phi=0, batch_size=1)
    assert reader.size() == 1
    assert len(reader.load_annotations(0)["labels"]) >= 1


def test_upright_viewpoints_see_the_object_from_above_its_ground_plane_with_its_up_axis_up():
    from generators.synthetic.scene import sample_upright_rotation
    from generators.synthetic.spec import SceneParams

    params = SceneParams(elevation_deg=(20.0, 60.0), roll_deg=0.0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = sample_upright_rotation(rng, params)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        up = R @ np.array([0.0, 1.0, 0.0])  # the mesh's +y in the camera frame
        # Elevation: the up axis leans towards the camera (-z) by the elevation angle.
        elevation = np.degrees(np.arcsin(-up[2]))
        assert 20.0 - 1e-9 <= elevation <= 60.0 + 1e-9
        assert up[1] < 0 and abs(up[0]) < 1e-12  # no roll: straight up in the image (-y)
    rolled = SceneParams(roll_deg=30.0, up_axis="z")
    for _ in range(50):
        up = sample_upright_rotation(rng, rolled) @ np.array([0.0, 0.0, 1.0])
        image_angle = np.degrees(np.arctan2(up[0], -up[1]))
        assert abs(image_angle) <= 30.0 + 1e-9
    with pytest.raises(synthetic.SyntheticDataError, match="viewpoints"):
        synthetic.generate_dataset("/nonexistent", synthetic.DatasetSpec(
            params=dataclasses.replace(SceneParams(), viewpoints="sideways")))


def test_the_split_holds_as_many_training_images_as_train_count_says():
    from generators.synthetic.spec import train_count
    from generators.synthetic.writer import split_ids

    for count, fraction in [(1000, 0.8), (400, 0.8), (7, 0.5), (2, 0.99), (2, 0.01), (1, 0.8)]:
        train, test = split_ids(range(count), seed=0, folder_id=6, train_fraction=fraction)
        assert len(train) == train_count(count, fraction) and len(train) + len(test) == count
    assert (train_count(1000, 0.8), train_count(2, 0.99), train_count(2, 0.01), train_count(1, 0.8)) == (800, 1, 1, 1)
