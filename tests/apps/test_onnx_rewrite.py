"""epose.apps.onnx_rewrite: GroupNormalization as InstanceNormalization in the ONNX graph, same outputs."""

import importlib.util

import numpy as np
import pytest

MISSING = [m for m in ("onnx", "onnxruntime", "tf2onnx") if importlib.util.find_spec(m) is None]
pytestmark = pytest.mark.skipif(bool(MISSING), reason=f"not installed: {MISSING} (pip install -e .[export])")


def _model():
    """Conv -> GN -> swish -> Conv -> GN, the second GN layer called twice (op scopes x and x_1)."""
    import keras

    rng = np.random.default_rng(0)
    image = keras.Input((12, 16, 3), name="image")
    first = keras.layers.GroupNormalization(groups=2, epsilon=1e-3, name="norm-a")
    second = keras.layers.GroupNormalization(groups=4, epsilon=1e-5, name="norm-b")
    x = keras.layers.Conv2D(8, 3, padding="same", name="conv-1")(image)
    x = keras.layers.Activation("swish")(first(x))
    x = keras.layers.Conv2D(8, 1, name="conv-2")(x)
    x = second(x)
    x = second(keras.layers.Activation("swish")(x))
    model = keras.Model(image, x)
    for norm in (first, second):
        norm.gamma.assign(rng.uniform(0.5, 2.0, norm.gamma.shape))
        norm.beta.assign(rng.normal(0.0, 0.5, norm.beta.shape))
    return model


def _export(model, path, specs):
    import tensorflow as tf

    from epose.apps.export_writers import write_onnx

    signature = [tf.TensorSpec((None, 12, 16, 3), tf.float32, name="image")]
    write_onnx(lambda image: {"out": tf.identity(model(image, training=False), name="out")},
                      signature, path, group_norms=specs)


def _run(path, x):
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(None, {session.get_inputs()[0].name: x})[0]


def test_group_norms_become_instance_norms_with_the_same_outputs(tmp_path):
    import onnx

    from epose.apps.export_graph import group_norm_specs

    model = _model()
    specs = group_norm_specs(model)
    assert [s.name for s in specs] == ["norm-a", "norm-b"]
    x = np.random.default_rng(1).standard_normal((2, 12, 16, 3)).astype(np.float32) * 3.0 + 1.0
    reference = np.asarray(model(x))

    _export(model, tmp_path / "plain.onnx", ())
    _export(model, tmp_path / "rewritten.onnx", specs)
    plain = onnx.load(tmp_path / "plain.onnx")
    rewritten = onnx.load(tmp_path / "rewritten.onnx")
    count = lambda proto, op: sum(n.op_type == op for n in proto.graph.node)  # noqa: E731
    assert count(plain, "InstanceNormalization") == 0 and count(plain, "ReduceMean") == 9
    # Three calls (norm-b twice), each one InstanceNormalization; no ReduceMean left.
    assert count(rewritten, "InstanceNormalization") == 3 and count(rewritten, "ReduceMean") == 0

    for path in ("plain.onnx", "rewritten.onnx"):
        np.testing.assert_allclose(_run(tmp_path / path, x), reference, rtol=1e-4, atol=1e-4, err_msg=path)
    # batch 1 too: the grouped shape keeps the batch axis dynamic
    np.testing.assert_allclose(_run(tmp_path / "rewritten.onnx", x[:1]), reference[:1], rtol=1e-4, atol=1e-4)


def test_a_scope_that_is_not_found_leaves_the_graph_as_it_was(tmp_path):
    import onnx

    from epose.apps.export_graph import group_norm_specs
    from epose.apps.onnx_rewrite import GroupNormSpec, group_norms_to_instance_norms

    model = _model()
    _export(model, tmp_path / "plain.onnx", ())
    proto = onnx.load(tmp_path / "plain.onnx")
    absent = GroupNormSpec("no-such-norm", 2, 1e-3, np.ones(8, np.float32), np.zeros(8, np.float32))
    rewritten, replaced = group_norms_to_instance_norms(proto, [absent])
    assert replaced == 0
    assert [n.op_type for n in rewritten.graph.node] == [n.op_type for n in proto.graph.node]
    assert group_norm_specs(model)[0].gamma.shape == (8,)
