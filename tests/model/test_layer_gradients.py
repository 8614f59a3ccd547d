"""Layers with their own gradients: the same outputs and gradients as Keras' (DepthwiseConv2D, swish)."""

import keras
import numpy as np
import pytest
import tensorflow as tf

from efficientpose.layers import DepthwiseConv2D, depthwise_kernel_gradient, swish


@pytest.mark.parametrize("kernel,stride,padding,size", [
    (5, 1, "SAME", (2, 9, 11, 6)),
    (5, 2, "SAME", (2, 9, 11, 6)),    # odd sizes: TensorFlow's uneven SAME padding
    (5, 2, "SAME", (1, 16, 16, 4)),
    (3, 2, "SAME", (3, 8, 10, 5)),
    (5, 1, "VALID", (2, 9, 11, 6)),
    (5, 2, "VALID", (1, 12, 13, 3)),
])
def test_kernel_gradient_equals_tensorflows(kernel, stride, padding, size):
    rng = np.random.default_rng(kernel * 10 + stride)
    x = tf.constant(rng.standard_normal(size), tf.float32)
    k = tf.constant(rng.standard_normal((kernel, kernel, size[-1], 1)), tf.float32)
    strides = [1, stride, stride, 1]
    y = tf.nn.depthwise_conv2d(x, k, strides, padding)
    dy = tf.constant(rng.standard_normal(y.shape), tf.float32)
    reference = tf.raw_ops.DepthwiseConv2dNativeBackpropFilter(
        input=x, filter_sizes=k.shape, out_backprop=dy, strides=strides, padding=padding)
    ours = depthwise_kernel_gradient(x, dy, (kernel, kernel), (stride, stride), padding)
    np.testing.assert_allclose(ours.numpy(), reference.numpy(), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("kernel,stride", [(5, 1), (5, 2), (3, 2)])
def test_layer_matches_keras_forward_and_gradients(kernel, stride):
    rng = np.random.default_rng(kernel + stride)
    x = tf.constant(rng.standard_normal((2, 10, 12, 8)), tf.float32)
    ours = DepthwiseConv2D(kernel, strides=stride, padding="same", use_bias=False, name="dw")
    theirs = keras.layers.DepthwiseConv2D(kernel, strides=stride, padding="same", use_bias=False)
    ours.build(x.shape)
    theirs.build(x.shape)
    theirs.set_weights(ours.get_weights())
    results = []
    for layer in (ours, theirs):
        with tf.GradientTape() as tape:
            tape.watch(x)
            y = layer(x)
            loss = tf.reduce_sum(y * y)
        results.append((y, *tape.gradient(loss, [x, layer.kernel])))
    for a, b in zip(*results):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-4, atol=1e-4)
    # The same serialized config and weight names as Keras' layer.
    clone = keras.saving.deserialize_keras_object(keras.saving.serialize_keras_object(ours))
    assert type(clone) is DepthwiseConv2D and clone.get_config()["kernel_size"] == (kernel, kernel)
    assert [v.name for v in ours.weights] == [v.name for v in theirs.weights]


def test_swish_matches_tensorflows_values_and_gradient():
    x = tf.constant(np.linspace(-30.0, 30.0, 2001), tf.float32)
    with tf.GradientTape(persistent=True) as tape:
        tape.watch(x)
        ours, theirs = swish(x), tf.nn.silu(x)
        loss_ours, loss_theirs = tf.reduce_sum(ours * x), tf.reduce_sum(theirs * x)
    np.testing.assert_allclose(ours.numpy(), theirs.numpy(), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(tape.gradient(loss_ours, x).numpy(), tape.gradient(loss_theirs, x).numpy(),
                               rtol=1e-5, atol=1e-5)


def test_swish_serializes_in_an_activation_layer():
    layer = keras.layers.Activation(swish, name="act")
    clone = keras.layers.deserialize(keras.layers.serialize(layer))
    x = np.linspace(-3.0, 3.0, 7).astype(np.float32)
    np.testing.assert_allclose(np.asarray(clone(x)), np.asarray(keras.activations.swish(x)), rtol=1e-6)
