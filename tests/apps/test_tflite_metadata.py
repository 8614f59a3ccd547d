"""Metadata inside a TFLite flatbuffer: written, replaced, read back; the model runs as before."""

import numpy as np
import pytest

tf = pytest.importorskip("tensorflow")

from epose.apps import tflite_metadata  # noqa: E402


@pytest.fixture(scope="module")
def flatbuffer():
    model = tf.keras.Sequential([tf.keras.Input((4,)), tf.keras.layers.Dense(3)])
    return tf.lite.TFLiteConverter.from_keras_model(model).convert()


def _run(model_bytes, x):
    interpreter = tf.lite.Interpreter(model_content=model_bytes)
    interpreter.allocate_tensors()
    interpreter.set_tensor(interpreter.get_input_details()[0]["index"], x)
    interpreter.invoke()
    return interpreter.get_tensor(interpreter.get_output_details()[0]["index"])


def test_an_entry_is_written_replaced_and_read_and_the_model_runs_the_same(flatbuffer):
    assert tflite_metadata.read_metadata(flatbuffer, "epose") is None
    first = tflite_metadata.with_metadata(flatbuffer, "epose", b'{"a": 1}')
    second = tflite_metadata.with_metadata(first, "epose", b'{"a": 22}')
    assert tflite_metadata.read_metadata(first, "epose") == b'{"a": 1}'
    assert tflite_metadata.read_metadata(second, "epose") == b'{"a": 22}'
    # Replacing reuses the entry's buffer: one entry of the name, and the file grows by the new bytes only.
    assert len(second) - len(first) < 16
    other = tflite_metadata.with_metadata(second, "other", b"x")
    assert tflite_metadata.read_metadata(other, "epose") == b'{"a": 22}'
    assert tflite_metadata.read_metadata(other, "other") == b"x"
    x = np.arange(8, dtype=np.float32).reshape(2, 4)[:1]
    np.testing.assert_array_equal(_run(other, x), _run(flatbuffer, x))
