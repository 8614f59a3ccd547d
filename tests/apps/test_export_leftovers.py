"""What killed exports leave, and the next export clearing it: write_atomically's and the writers' temporaries,
conversion scratch beside the output (never in the system's temporary folder), an OpenVINO pair half replaced,
and a live export's scratch left alone.

A kill is simulated by the exact files it leaves (names as ``epose.core.files`` makes them); the exports are of
tiny graphs, through the real converters."""

import importlib.util
import os
import pathlib
import re
import socket
import subprocess
import sys
import tempfile

import numpy as np
import pytest

from epose.apps import export, export_writers
from epose.apps.runtime import ExportedModel
from epose.core.cli import InputError

from tests._processes import dead_pid, owned_lock

MISSING = [m for m in ("onnx", "onnxruntime", "tf2onnx") if importlib.util.find_spec(m) is None]
needs_onnx = pytest.mark.skipif(bool(MISSING), reason=f"not installed: {MISSING} (pip install -e .[export])")
needs_openvino = pytest.mark.skipif(importlib.util.find_spec("openvino") is None, reason="openvino not installed")


def _serve(scale):
    """A serving function of the exports' signature (image, camera) -> {"out"} with a (4, 4) weight."""
    import tensorflow as tf

    signature = [tf.TensorSpec((None, 4), tf.float32, name="image"),
                 tf.TensorSpec((None, 6), tf.float32, name="camera")]
    def serve(image, camera):
        weight = tf.constant(np.full((4, 4), scale, np.float32))  # inside: a constant of the graph
        return {"out": tf.identity(tf.matmul(image, weight) + tf.reduce_sum(camera, axis=1, keepdims=True),
                                   name="out")}

    return serve, signature


def _keras_serve():
    """(graph, serve, signature) of a Keras Dense layer (4 -> 4, weights 1) plus the camera's sum, batch 1."""
    import keras
    import tensorflow as tf

    graph = keras.Sequential([keras.Input((4,)), keras.layers.Dense(4, kernel_initializer="ones")])
    signature = [tf.TensorSpec((1, 4), tf.float32, name="image"), tf.TensorSpec((1, 6), tf.float32, name="camera")]
    return graph, lambda image, camera: {"out": graph(image) + tf.reduce_sum(camera)}, signature


def _killed_export(folder, name):
    """Leftovers of killed exports of ``folder/name``: write_atomically's partial file, a writer's temporary
    folder with its conversion scratch, and the dead writer's lock."""
    (folder / f".{name}.k1lled00.tmp").write_bytes(b"half a model")
    scratch = folder / f".{name}.k1lled01.tmp" / "epose_openvino_x"
    scratch.mkdir(parents=True)
    (scratch / "saved_model.pb").write_bytes(b"half")
    owned_lock(folder / f".{name}.lock", dead_pid())


@pytest.fixture
def system_tmp(tmp_path, monkeypatch):
    """The system's temporary folder, empty: an export must leave nothing there."""
    folder = tmp_path / "system_tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def _ours(system_tmp):
    """What an export left in the system's temporary folder, but the module files of TensorFlow's autograph
    (it writes them there for the functions it converts and removes them at exit)."""
    return [name for name in os.listdir(system_tmp) if not name.startswith("__autograph_generated_file")]


@needs_onnx
def test_an_onnx_export_clears_what_killed_exports_left(tmp_path, system_tmp):
    import onnxruntime as ort

    out = tmp_path / "out"
    out.mkdir()
    path = out / "model.onnx"
    path.write_bytes(b"old export")
    _killed_export(out, "model.onnx")
    serve, signature = _serve(2.0)
    export_writers.write_onnx(serve, signature, path)
    assert sorted(os.listdir(out)) == ["model.onnx"] and _ours(system_tmp) == []
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    image, camera = np.ones((1, 4), np.float32), np.zeros((1, 6), np.float32)
    feeds = {i.name: value for i, value in zip(session.get_inputs(), (image, camera))}
    np.testing.assert_allclose(session.run(None, feeds)[0], np.full((1, 4), 8.0))


def _converted_from(monkeypatch, owner, name):
    """The paths that ``owner.name`` (a converter, still called) is given, in a list filled as it is called."""
    real, seen = getattr(owner, name), []

    def record(source, *args, **kwargs):
        seen.append(pathlib.Path(source))
        return real(source, *args, **kwargs)

    monkeypatch.setattr(owner, name, record)
    return seen


def _in_temporary_beside(source, output):
    """Whether ``source`` lies in a writer's temporary folder ``.NAME.XXXX.tmp`` beside ``output``."""
    first = source.relative_to(output.parent).parts[0] if source.is_relative_to(output.parent) else ""
    return re.fullmatch(rf"\.{re.escape(output.name)}\.[^.]+\.tmp", first) is not None


def test_a_tflite_export_converts_beside_its_output_and_clears_what_killed_exports_left(tmp_path, system_tmp,
                                                                                        monkeypatch):
    import tensorflow as tf

    from epose.apps.runtime import tflite_interpreter

    path = tmp_path / "m.tflite"
    path.write_bytes(b"old export")
    _killed_export(tmp_path, "m.tflite")
    sources = _converted_from(monkeypatch, tf.lite.TFLiteConverter, "from_saved_model")
    export_writers.write_tflite(*_keras_serve(), path)
    assert len(sources) == 1 and _in_temporary_beside(sources[0], path)
    assert sorted(os.listdir(tmp_path)) == ["m.tflite", "system_tmp"] and _ours(system_tmp) == []
    runner = tflite_interpreter(path).get_signature_runner("serve")
    out = runner(image=np.ones((1, 4), np.float32), camera=np.ones((1, 6), np.float32))["out"]
    np.testing.assert_allclose(out, np.full((1, 4), 10.0))


@needs_onnx
@needs_openvino
def test_a_half_replaced_openvino_pair_is_refused_then_completed_by_the_next_export(tmp_path, system_tmp,
                                                                                    monkeypatch, capsys):
    import openvino as ov

    first, second = tmp_path / "first" / "m.xml", tmp_path / "m.xml"
    first.parent.mkdir()
    sources = _converted_from(monkeypatch, ov, "convert_model")
    graph, serve, signature = _keras_serve()
    export_writers.write_openvino(graph, serve, signature, first, form="savedmodel")
    export_writers.write_openvino(None, *_serve(3.0), second, form="onnx")
    assert len(sources) == 2 and all(map(_in_temporary_beside, sources, (first, second)))
    assert sorted(os.listdir(tmp_path)) == ["first", "m.bin", "m.xml", "system_tmp"] and _ours(system_tmp) == []
    # A kill between the two moves of a replacement by the first export: its weights are in place,
    # its graph still in the complete replacement, the old graph in place.
    pending = tmp_path / ".m.xml.k1lled00.new"
    pending.mkdir()
    os.replace(first, pending / "m.xml")
    os.replace(first.with_suffix(".bin"), tmp_path / "m.bin")
    with pytest.raises(InputError, match=r"m.xml: the export that replaced it was stopped between its .bin and its "
                                         r"\.xml \(\.m\.xml\.k1lled00\.new is left beside it\)"):
        ExportedModel(second)
    _killed_export(tmp_path, "m.xml")
    (tmp_path / ".m.bin.old").write_bytes(b"the earlier writer's backup")

    # The CLI finishes the replacement before its model loads (these weights do not even exist).
    assert export.main(["--weights", str(tmp_path / "none.h5"), "--phi", "0", "--num-classes", "1",
                        "--format", "openvino", "--output", str(second)]) == 2
    assert "none.h5" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["first", "m.bin", "m.xml", "system_tmp"]
    compiled = ov.Core().compile_model(str(second), "CPU")
    out = compiled({"image": np.ones((1, 4), np.float32), "camera": np.zeros((1, 6), np.float32)})
    np.testing.assert_allclose(out[compiled.outputs[0]], np.full((1, 4), 4.0))  # the first export's, whole


def test_the_cli_clears_leftovers_before_the_model_loads_but_keeps_a_live_exports(tmp_path, capsys):
    path = tmp_path / "m.onnx"
    path.write_bytes(b"old export")
    args = ["--weights", str(tmp_path / "none.h5"), "--phi", "0", "--num-classes", "1", "--format", "onnx",
            "--output", str(path)]
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        owned_lock(tmp_path / ".m.onnx.lock", other.pid)
        (tmp_path / ".m.onnx.w0rking0.tmp").mkdir()
        assert export.main(args) == 2
        err = capsys.readouterr().err
        assert f"m.onnx is being written by process {other.pid} on {socket.gethostname()}" in err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1
        assert sorted(os.listdir(tmp_path)) == [".m.onnx.lock", ".m.onnx.w0rking0.tmp", "m.onnx"]
    finally:
        other.kill()
        other.wait()
    # Its writer is gone: the next export removes what it left, then stops at the missing weights.
    assert export.main(args) == 2
    assert "none.h5" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["m.onnx"] and path.read_bytes() == b"old export"
