"""epose.apps.export and its runtime: parity of SavedModel, ONNX and TFLite exports with Keras at input 128;
numpy NMS; atomic re-export."""

import importlib.util

import numpy as np
import pytest

from epose.apps import detection_filter, export, export_graph, export_writers
from epose.apps.runtime import ExportedModel, LowerThresholdError
from epose.core import geometry
from epose.core.outputs import PREDICTION_OUTPUTS
from tests._inference_fixture import NUM_CLASSES, SIZE, check_inference_on

ONNX_MISSING = [m for m in ("onnx", "onnxruntime", "tf2onnx") if importlib.util.find_spec(m) is None]
needs_onnx = pytest.mark.skipif(bool(ONNX_MISSING), reason=f"not installed: {ONNX_MISSING} (pip install -e .[export])")


def assert_parity(outputs, reference):
    """Same detections (labels exactly, values within 1e-3 relative to each output's range)."""
    assert sorted(outputs) == sorted(reference)
    assert (reference["scores"] > 0).sum() > 10  # the comparison has detections to compare
    np.testing.assert_array_equal(outputs["labels"], reference["labels"])
    for name in reference:
        scale = max(1e-6, float(np.abs(reference[name]).max()))
        np.testing.assert_allclose(outputs[name], reference[name], rtol=1e-3, atol=1e-3 * scale, err_msg=name)


def test_numpy_filter_matches_the_keras_layer():
    from efficientpose.layers import FilterDetections

    rng = np.random.default_rng(0)
    centres = rng.uniform(0, 100, (2, 300, 2))
    sizes = rng.uniform(5, 30, (2, 300, 2))
    boxes = np.concatenate([centres - sizes, centres + sizes], -1).astype(np.float32)
    boxes[:, 10] = boxes[:, 11]  # duplicate boxes
    scores = rng.uniform(0, 1, (2, 300, 3)).astype(np.float32)
    scores[:, 20:25] = 0.75  # ties
    others = [rng.standard_normal((2, 300, 3)).astype(np.float32) for _ in range(3)]
    for kwargs in (dict(), dict(class_specific_filter=False), dict(nms=False, max_detections=50),
                   dict(score_threshold=0.9, nms_threshold=0.3)):
        layer = FilterDetections(**{"score_threshold": 0.2, **kwargs})
        reference = [np.asarray(o) for o in layer([boxes, scores] + others)]
        raw = dict(boxes=boxes, classification=scores, rotation=others[0], translation=others[1], scaling=others[2])
        ours = detection_filter.filter_batch(raw, **export_graph.filter_config_of_layer(layer))
        for name, ref in zip(PREDICTION_OUTPUTS, reference):
            np.testing.assert_array_equal(ours[name], ref, err_msg=f"{name} {kwargs}")


def test_nms_iou_by_hand():
    box = np.array([0, 0, 2, 2], np.float32)
    boxes = np.array([[1, 1, 3, 3], [3, 3, 1, 1], [0, 0, 2, 2], [5, 5, 6, 6], [1, 1, 1, 4]], np.float32)
    # overlap 1 of union 4 + 4 - 1; corners in either order; identical; disjoint; no area
    np.testing.assert_allclose(detection_filter.nms_iou(box, boxes), [1 / 7, 1 / 7, 1, 0, 0], rtol=1e-6)


def test_public_names():
    import efficientpose.export as public

    assert public.ExportedModel is ExportedModel and public.export_model is export.export_model
    assert public.filter_detections is detection_filter.filter_detections


@pytest.mark.slow
def test_savedmodel_parity_through_the_cli(model, inputs, tmp_path, monkeypatch):
    from efficientpose.weights import save_weights

    weights = save_weights(model, tmp_path / "weights.h5")
    path = tmp_path / "saved"
    code = export.main(["--weights", weights, "--phi", "0", "--num-classes", str(NUM_CLASSES), "--scale-subnet",
                        "--input-size", str(SIZE), "--score-threshold", "0.3", "--format", "savedmodel",
                        "--output", str(path)])
    assert code == 0
    loaded = ExportedModel(path)
    assert (loaded.format, loaded.nms, loaded.image_size) == ("savedmodel", "graph", SIZE)
    assert loaded.config == model.config
    reference = model.predict_detections(*inputs)
    assert_parity(loaded.predict(*inputs), reference)
    # With NMS in the graph a load-time threshold can only raise the exported one.
    higher = ExportedModel(path, score_threshold=0.6).predict(*inputs)
    kept = higher["scores"] > 0
    assert kept.sum() == (reference["scores"] > 0.6).sum() > 0
    assert np.all(higher["scores"][kept] > 0.6) and np.all(higher["boxes"][~kept] == -1)
    # A lower one cannot bring back what the graph dropped: refused, with the ways out.
    with pytest.raises(LowerThresholdError, match=r"filters its detections in the graph at score 0.3.*--nms numpy"):
        ExportedModel(path, score_threshold=0.1)
    _re_export_fails_then_succeeds(model, inputs, path, reference, monkeypatch)


def _re_export_fails_then_succeeds(model, inputs, path, reference, monkeypatch):
    """A writer failing half-way leaves the old SavedModel loadable; a complete one replaces it."""
    write_folder = export_writers._write_savedmodel_folder

    def fail_after_part(graph, serve, signature, folder):
        (folder / "saved_model.pb").write_bytes(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(export_writers, "_write_savedmodel_folder", fail_after_part)
    with pytest.raises(OSError, match="disk full"):
        export.export_model(model, "savedmodel", path)
    assert sorted(p.name for p in path.parent.iterdir() if p.name.startswith((".saved", "saved"))) == ["saved"]
    assert_parity(ExportedModel(path).predict(*inputs), reference)
    monkeypatch.setattr(export_writers, "_write_savedmodel_folder", write_folder)
    export.export_model(model, "savedmodel", path, nms="numpy")
    assert ExportedModel(path).nms == "numpy"


@needs_onnx
@pytest.mark.slow
def test_onnx_parity_and_inference_cli(model, inputs, tmp_path):
    import onnx

    cube = geometry.CUBE_SIGNS * [10.0, 20.0, 30.0]
    path = export.export_model(model, "onnx", tmp_path / "model.onnx", class_names={0: "ape", 1: "can"},
                               cubes={1: cube}, priors={1: np.array([50.0, 40.0, 30.0])})
    loaded = ExportedModel(path)
    assert (loaded.format, loaded.nms) == ("onnx", "graph")
    # The class names, the cubes and the priors travel inside the file.
    assert loaded.class_names == {0: "ape", 1: "can"} and list(loaded.cubes) == [1]
    np.testing.assert_allclose(loaded.cubes[1], cube)
    assert list(loaded.priors) == [1] and loaded.priors[1].tolist() == [50.0, 40.0, 30.0]
    # Every GroupNormalization of the heads runs as InstanceNormalization (onnx_rewrite).
    norms = [n for n in onnx.load(path).graph.node if n.op_type == "InstanceNormalization"]
    assert len(norms) == len(export_graph.group_norm_specs(model.prediction)) > 0
    reference = model.predict_detections(*inputs)
    assert_parity(loaded.predict(*inputs), reference)
    # batch 1 too (the batch axis is dynamic)
    single = loaded.predict(inputs[0][:1], inputs[1][:1])
    assert_parity(single, {k: v[:1] for k, v in reference.items()})
    # inference.py runs the export like the Keras model.
    check_inference_on(path, tmp_path)


@needs_onnx
@pytest.mark.parametrize("form", ["anchor", "box"])
def test_onnx_parity_of_the_relative_depth_forms(form, inputs, tmp_path):
    from tests._inference_fixture import tiny_model

    model = tiny_model(depth_form=form, depth_reference=120.0)
    loaded = ExportedModel(export.export_model(model, "onnx", tmp_path / f"{form}.onnx"))
    reference = model.predict_detections(*inputs)
    assert_parity(loaded.predict(*inputs), reference)


@pytest.mark.slow
def test_tflite_parity_numpy_nms(model, inputs, tmp_path):
    legacy = tmp_path / "model.tflite.json"  # the metadata file of an older export: replaced by the entry inside
    legacy.write_text("{}")
    path = export.export_model(model, "tflite", tmp_path / "model.tflite", class_names={0: "ape", 1: "can"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.tflite"]  # one file, metadata inside
    loaded = ExportedModel(path)
    assert (loaded.format, loaded.nms) == ("tflite", "numpy")
    assert loaded.class_names == {0: "ape", 1: "can"}
    assert_parity(loaded.predict(*inputs), model.predict_detections(*inputs))
    raw = loaded.predict_raw(*inputs)
    assert raw["classification"].shape[-1] == NUM_CLASSES and raw["scaling"].shape[-1] == 3
    # numpy NMS: the threshold can be changed at load time
    lower = ExportedModel(path, score_threshold=0.1).predict(*inputs)
    assert (lower["scores"] > 0).sum() >= (model.predict_detections(*inputs)["scores"] > 0).sum()
    with pytest.raises(ValueError, match="TFLite cannot run the in-graph NMS"):
        export.export_model(model, "tflite", tmp_path / "x.tflite", nms="graph")


def test_bad_export_input(tmp_path, capsys):
    assert export.main(["--weights", str(tmp_path / "none.h5"), "--phi", "0", "--num-classes", "1",
                        "--format", "onnx", "--output", str(tmp_path / "m.onnx")]) == 2
    assert "do not exist" in capsys.readouterr().err
    assert export.main(["--weights", str(tmp_path / "none.h5"), "--format", "pb", "--output", "x"]) == 2
    capsys.readouterr()
    # Outputs are checked before the model loads: the weights need not exist for these.
    taken = tmp_path / "a_file"
    taken.write_text("keep")
    cases = [(["--format", "onnx", "--output", str(taken / "m.onnx")], "is a file, not a folder"),
             (["--format", "savedmodel", "--output", str(taken)], "is a file; give a folder"),
             (["--format", "onnx", "--output", str(tmp_path / "m.txt")], "is a .onnx file; name it"),
             (["--format", "tflite", "--nms", "graph", "--output", str(tmp_path / "m.tflite")],
              "TFLite cannot run the in-graph NMS")]
    for flags, message in cases:
        assert export.main(["--weights", str(tmp_path / "none.h5"), "--phi", "0", *flags]) == 2, flags
        err = capsys.readouterr().err
        assert err.startswith("python -m efficientpose.export: error: ") and message in err, err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit):
        export.parse_args(["--weights", "w.h5", "--format", "onnx", "--output", "m.onnx", "--batch-size", "0"])
    assert "expected an integer >= 1, got 0" in capsys.readouterr().err
    assert taken.read_text() == "keep"
    with pytest.raises(ValueError, match="Cannot tell the export format"):
        ExportedModel(tmp_path)
    with pytest.raises(ValueError, match="Unknown export format"):
        export.export_model(None, "coreml", tmp_path / "x")
