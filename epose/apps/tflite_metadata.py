"""Named metadata inside a TFLite flatbuffer, so that an export is one file.

A TFLite model has a list of metadata entries, each a name and the index of
a buffer of bytes; interpreters ignore the names they do not know. Writing
the ePose description there (rather than in a file beside the model) means
the model and its description are replaced together or not at all.
"""

from __future__ import annotations

import numpy as np


def _schema():
    from tensorflow.lite.python import schema_py_generated  # TFLite exports need TensorFlow anyway

    return schema_py_generated


def with_metadata(model_bytes: bytes, name: str, value: bytes) -> bytes:
    """``model_bytes`` (a TFLite flatbuffer) with the entry ``name`` set to ``value`` (replacing one of that name)."""
    from tensorflow.lite.tools import flatbuffer_utils

    schema = _schema()
    model = flatbuffer_utils.read_model_from_bytearray(bytearray(model_bytes))
    data = np.frombuffer(value, dtype=np.uint8).copy()
    for entry in model.metadata or []:
        if _text(entry.name) == name:
            model.buffers[entry.buffer].data = data
            break
    else:
        buffer = schema.BufferT()
        buffer.data = data
        model.buffers.append(buffer)
        entry = schema.MetadataT()
        entry.name, entry.buffer = name, len(model.buffers) - 1
        model.metadata = list(model.metadata or []) + [entry]
    return bytes(flatbuffer_utils.convert_object_to_bytearray(model))


def read_metadata(model_bytes: bytes, name: str) -> bytes | None:
    """The bytes of the entry ``name`` of a TFLite flatbuffer, or None without one."""
    model = _schema().Model.GetRootAsModel(bytearray(model_bytes), 0)
    for index in range(model.MetadataLength()):
        entry = model.Metadata(index)
        if _text(entry.Name()) == name:
            return model.Buffers(entry.Buffer()).DataAsNumpy().tobytes()
    return None


def _text(value) -> str:
    return value.decode("utf-8") if isinstance(value, (bytes, bytearray)) else str(value)
