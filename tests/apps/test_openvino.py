"""OpenVINO exports (epose.apps.export_openvino): f32 parity with Keras at input 128, the bf16 check, int8 on a
few calibration images, ExportedModel and inference.py on the IR, atomic replacement, calibration inputs and bad flags."""

import cv2
import numpy as np
import pytest
import yaml

from epose.apps import calibration, export, export_openvino
from epose.apps.runtime import ExportedModel
from epose.core.preprocessing import camera_parameters, preprocess_image
from tests._inference_fixture import NUM_CLASSES, SIZE, check_inference_on, write_images

ov = pytest.importorskip("openvino")

NAMES = {0: "ape", 1: "can"}


def assert_parity(outputs, reference):
    """Same detections: labels exactly, values within 1e-3 of each output's range."""
    assert sorted(outputs) == sorted(reference)
    assert (reference["scores"] > 0).sum() > 10
    np.testing.assert_array_equal(outputs["labels"], reference["labels"])
    for name in reference:
        scale = max(1e-6, float(np.abs(reference[name]).max()))
        np.testing.assert_allclose(outputs[name], reference[name], rtol=1e-3, atol=1e-3 * scale, err_msg=name)


@pytest.fixture(scope="module")
def f32_export(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("openvino") / "model.xml"
    return export.export_model(model, "openvino", path, class_names=NAMES)


def _linemod_root(root, ids=(0, 1, 2, 3), train=(0, 2)):
    """data/01 with rgb/000N.png, info.yml (one K per image) and train.txt."""
    folder = root / "data" / "01"
    (folder / "rgb").mkdir(parents=True)
    rng = np.random.default_rng(0)
    info = {}
    for i in ids:
        cv2.imwrite(str(folder / "rgb" / f"{i:04d}.png"), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
        info[i] = {"cam_K": [100.0 + i, 0.0, 32.0, 0.0, 110.0 + i, 24.0, 0.0, 0.0, 1.0], "depth_scale": 1.0}
    (folder / "info.yml").write_text(yaml.safe_dump(info))
    (folder / "train.txt").write_text("".join(f"{i:04d}\n" for i in train))
    return root


# === bf16 and the flags (no export) ===


def test_bf16_needs_the_cpu_capability():
    with pytest.raises(ValueError, match=r"bf16 needs a CPU with bfloat16 units .*\['FP32', 'INT8'\]"):
        export_openvino.check_precision("bf16", ["FP32", "INT8"])
    export_openvino.check_precision("bf16", ["FP32", "INT8", "BF16"])
    for precision in ("f32", "int8"):
        export_openvino.check_precision(precision, ["FP32"])
    assert export_openvino.compile_config("bf16")["INFERENCE_PRECISION_HINT"] == "bf16"
    # f32 is asked for explicitly: on CPUs with bf16 units OpenVINO would pick bf16 by itself.
    assert export_openvino.compile_config("f32", 2) == {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_PRECISION_HINT": "f32",
                                                        "INFERENCE_NUM_THREADS": 2}
    assert export_openvino.compile_config("int8")["INFERENCE_PRECISION_HINT"] == "f32"


def test_int8_leaves_the_camera_arithmetic_in_float_and_names_patterns_that_do_not_compile(monkeypatch):
    nncf = pytest.importorskip("nncf")
    from epose.core.cli import InputError

    scopes = []

    def quantize(model, dataset, subset_size, ignored_scope, advanced_parameters):
        scopes.append((ignored_scope.patterns, advanced_parameters.disable_bias_correction))
        return model

    def not_compiling(model, precision):
        raise RuntimeError("Check 'in_out_elements_equal' failed\nwhile validating Reshape")

    monkeypatch.setattr(nncf, "quantize", quantize)
    monkeypatch.setattr(export_openvino, "compile_model", lambda model, precision: None)
    batch = (np.zeros((1, 8, 8, 3), np.float32), np.ones((1, 6), np.float32))
    assert export_openvino.quantize("model", [batch]) == "model"
    assert scopes[-1] == (list(export_openvino.FLOAT_LAYERS), True)
    monkeypatch.setattr(export_openvino, "compile_model", not_compiling)
    with pytest.raises(InputError, match=r"--int8-ignore .\*head/.\*: the int8 model .* does not compile .*"
                                         r"in_out_elements_equal' failed while validating Reshape"):
        export_openvino.quantize("model", [batch], [".*head/.*"])
    assert scopes[-1][0] == [*export_openvino.FLOAT_LAYERS, ".*head/.*"]


def _cli(tmp_path, *flags):
    return export.main(["--weights", str(tmp_path / "w.h5"), "--phi", "0", "--num-classes", "1",
                        "--output", str(tmp_path / "m.xml"), *flags])


def test_bad_flags_exit_2_before_loading_the_model(tmp_path, capsys, monkeypatch):
    assert _cli(tmp_path, "--format", "openvino", "--precision", "int8") == 2
    assert "--precision int8 needs --calibration-data PATH" in capsys.readouterr().err
    assert _cli(tmp_path, "--format", "onnx", "--precision", "int8", "--calibration-data", str(tmp_path)) == 2
    assert "Precision int8 is for the formats ('openvino',), not 'onnx'" in capsys.readouterr().err
    assert _cli(tmp_path, "--format", "openvino", "--calibration-data", str(tmp_path)) == 2
    assert "--calibration-data is for --precision int8 only" in capsys.readouterr().err
    assert _cli(tmp_path, "--format", "openvino", "--openvino-graph", "onnx") == 2
    assert "export the onnx graph form with nms='numpy'" in capsys.readouterr().err
    monkeypatch.setattr(export_openvino, "cpu_capabilities", lambda: ["FP32", "INT8"])
    assert _cli(tmp_path, "--format", "openvino", "--precision", "bf16") == 2
    assert "bf16 needs a CPU with bfloat16 units" in capsys.readouterr().err
    # With the capability the flags pass, and the missing weights are the next error.
    monkeypatch.setattr(export_openvino, "cpu_capabilities", lambda: ["FP32", "BF16"])
    assert _cli(tmp_path, "--format", "openvino", "--precision", "bf16") == 2
    assert "do not exist" in capsys.readouterr().err


# === Calibration inputs (no export) ===


def test_calibration_takes_the_train_images_with_their_own_cameras(tmp_path):
    root = _linemod_root(tmp_path / "lm")
    files = calibration.calibration_files(root)
    assert [f.name for f, _ in files] == ["0000.png", "0002.png"]
    batches = calibration.calibration_batches(root, SIZE, count=300)
    assert len(batches) == 2 and batches[0][0].shape == (1, SIZE, SIZE, 3)
    rgb = cv2.cvtColor(cv2.imread(str(root / "data/01/rgb/0002.png")), cv2.COLOR_BGR2RGB)
    image, scale = preprocess_image(rgb, image_size=SIZE)
    assert scale == SIZE / 64
    np.testing.assert_array_equal(batches[1][0][0], image)
    K = np.array([[102.0, 0, 32], [0, 112, 24], [0, 0, 1]])
    np.testing.assert_allclose(batches[1][1][0], camera_parameters(K, scale), rtol=1e-6)


def test_calibration_folder_generic_camera_spread_and_fixed_batch(tmp_path):
    write_images(tmp_path / "images" / "sub", sizes=((120, 160), (200, 100), (96, 96), (60, 80), (80, 60)))
    files = calibration.calibration_files(tmp_path / "images")
    assert len(files) == 5 and all(camera is None for _, camera in files)
    assert [f.name for f, _ in calibration.spread(files, 3)] == ["0000.png", "0002.png", "0004.png"]
    np.testing.assert_allclose(calibration.generic_camera(120, 160), [[160, 0, 80], [0, 160, 60], [0, 0, 1]])
    # Batch 2 from 3 images: the last batch is completed with the first image.
    batches = calibration.calibration_batches(tmp_path / "images", SIZE, count=3, batch_size=2)
    assert [b[0].shape[0] for b in batches] == [2, 2]
    np.testing.assert_array_equal(batches[1][0][1], batches[0][0][0])
    (tmp_path / "empty").mkdir()
    with pytest.raises(calibration.BadInput, match="holds no images"):
        calibration.calibration_files(tmp_path / "empty")
    with pytest.raises(calibration.BadInput, match="is not a folder"):
        calibration.calibration_files(tmp_path / "missing")


# === Exports ===


@pytest.mark.slow
def test_f32_parity_metadata_and_dynamic_batch(model, inputs, f32_export):
    assert f32_export.is_file() and f32_export.with_suffix(".bin").is_file()
    loaded = ExportedModel(f32_export)
    assert (loaded.format, loaded.nms, loaded.precision, loaded.image_size) == ("openvino", "graph", "f32", SIZE)
    assert loaded.config == model.config and loaded.class_names == NAMES
    assert loaded.filter_config["score_threshold"] == pytest.approx(0.3)
    reference = model.predict_detections(*inputs)
    assert_parity(loaded.predict(*inputs), reference)
    assert_parity(loaded.predict(inputs[0][:1], inputs[1][:1]), {k: v[:1] for k, v in reference.items()})
    # The weights are stored in f32, not OpenVINO's default f16 compression.
    types = {op.get_output_element_type(0).get_type_name() for op in ov.Core().read_model(f32_export).get_ops()
             if op.get_type_name() == "Constant"}
    assert "f16" not in types


def test_profile_counts_the_network_by_node_type(inputs, f32_export):
    from benchmarks.bench_runtime import openvino_profile

    assert export_openvino.compile_config("f32", profile=True)["PERF_COUNT"] is True
    assert "PERF_COUNT" not in export_openvino.compile_config("f32")
    summary = openvino_profile(f32_export, "f32", inputs[0][:1], inputs[1][:1], runs=3, warmup=1)
    kinds = {op["node_type"] for op in summary["ops"]}
    assert {"Convolution", "GroupConvolution"} <= kinds  # the separable convolutions of backbone, BiFPN, heads
    assert summary["total_ms"] > 0 and all(op["ms"] >= 0 for op in summary["ops"])
    assert summary["ops"] == sorted(summary["ops"], key=lambda op: -op["ms"])
    # Asked for f32: no convolution kernel runs in bf16, even on a CPU that has it.
    assert not any(op["precision"] == "bf16" for op in summary["ops"] if "Convolution" in op["node_type"])
    assert sum(op["share"] for op in summary["ops"]) == pytest.approx(1.0, abs=0.2)


@pytest.mark.slow
def test_inference_cli_on_the_ir(f32_export, tmp_path):
    check_inference_on(f32_export, tmp_path)


@pytest.mark.slow
def test_a_failed_export_leaves_the_old_one(model, inputs, f32_export, monkeypatch):
    before = {p: p.read_bytes() for p in (f32_export, f32_export.with_suffix(".bin"))}

    def half_written(model, path, compress_to_fp16=True):
        with open(path, "w") as stream:
            stream.write("<net")
        raise OSError("disk full")

    monkeypatch.setattr(ov, "save_model", half_written)
    with pytest.raises(OSError, match="disk full"):
        export.export_model(model, "openvino", f32_export)
    assert {p: p.read_bytes() for p in before} == before
    assert sorted(p.name for p in f32_export.parent.iterdir()) == ["model.bin", "model.xml"]
    assert_parity(ExportedModel(f32_export).predict(*inputs), model.predict_detections(*inputs))


@pytest.mark.slow
def test_int8_on_a_few_calibration_images(model, inputs, tmp_path):
    write_images(tmp_path / "images", sizes=((120, 160), (200, 100), (96, 96), (128, 128)))
    path = tmp_path / "int8.xml"
    weights = tmp_path / "weights.h5"
    from efficientpose.weights import save_weights

    save_weights(model, weights)
    assert export.main(["--weights", str(weights), "--phi", "0", "--num-classes", str(NUM_CLASSES), "--scale-subnet",
                        "--input-size", str(SIZE), "--score-threshold", "0.3", "--format", "openvino",
                        "--precision", "int8", "--calibration-data", str(tmp_path / "images"),
                        "--batch-size", "2", "--output", str(path)]) == 0
    loaded = ExportedModel(path)
    assert loaded.precision == "int8"
    ir = ov.Core().read_model(path)
    quantizers = [op for op in ir.get_ops() if op.get_type_name() == "FakeQuantize"]
    assert quantizers
    # The camera input and the arithmetic in pixels and millimetres stay in float: at 8 bits the
    # camera's values (0.4 to 1000) and the translation's products would lose hundreds of mm.
    fed = {(op.input(0).get_source_output().get_node().get_type_name(), target.get_node().get_friendly_name())
           for op in quantizers for target in op.output(0).get_target_inputs()}
    assert not [name for kind, name in fed if "/translation/" in name or "/boxes/" in name], fed
    assert not [op for op in quantizers if op.input(0).get_source_output().get_node().get_friendly_name() == "camera"]
    outputs = loaded.predict(*inputs)
    reference = model.predict_detections(*inputs)
    assert {k: v.shape for k, v in outputs.items()} == {k: v.shape for k, v in reference.items()}
    assert outputs["labels"].dtype == np.int32
    assert (outputs["scores"] > 0.3).sum() > 0 and set(np.unique(outputs["labels"])) <= {-1, 0, 1}
