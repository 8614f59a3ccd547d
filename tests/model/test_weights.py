"""Weight loading: parity with the original implementations, errors, round trips."""

import json

import h5py
import keras
import numpy as np
import pytest

import efficientpose as ep
from efficientpose.backbone import efficientnet_features
from epose.core.naming import keras_name, original_name
from efficientpose.weights import WeightsMismatchError, load_weights, read_legacy_hdf5, save_weights

FIXTURES = {
    "efficientpose_phi0_c1": dict(),
    "epose_phi0_c1": dict(scale_subnet=True, norm="batch"),
}


@pytest.mark.parametrize("name", sorted(FIXTURES))
def test_parity_with_the_original_implementation(name, reference_fixture):
    folder = reference_fixture(name)
    meta = json.loads((folder / "meta.json").read_text())
    reference = np.load(folder / "reference.npz")
    model = ep.build_efficientpose(meta["phi"], meta["num_classes"], score_threshold=meta["score_threshold"],
                                   **FIXTURES[name])
    report = load_weights(model, folder / "weights.h5", verbose=False)
    assert not report.skipped and not report.missing and not report.unused
    assert len(model.training.weights) == meta["num_weights"]
    assert model.training.count_params() == meta["params"]

    image, scale = ep.preprocess_image(reference["image_rgb"], meta["phi"])
    np.testing.assert_allclose(image, reference["input_image"], atol=1e-5)
    camera = ep.camera_parameters(reference["camera_matrix"], scale)
    np.testing.assert_allclose(camera, reference["input_camera"], rtol=1e-6)

    outputs = model.training([image[None], camera[None]], training=False)
    for key, output in zip(("classification", "regression", "transformation"), outputs):
        expected = reference[key]
        assert output.shape == expected.shape
        assert np.abs(np.asarray(output) - expected).max() <= 1e-2 * expected.std(), key

    predicted = model.predict_detections(image[None], camera[None])
    assert int((predicted["scores"][0] >= 0).sum()) == meta["detections_above_threshold"]
    for key, values in predicted.items():
        expected = reference[f"pred_{key}"][0, 0]
        tolerance = 1e-2 * max(float(np.std(reference[f"pred_{key}"][0])), 1e-6)
        assert np.abs(values[0, 0] - expected).max() <= tolerance, key


def test_naming_rule_is_reversible():
    names = ["fpn_cells/cell_0/fnode0/op_after_combine5/conv", "resample_p6/conv2d", "block1a_dwconv", "box_net"]
    for name in names:
        assert "/" not in keras_name(name)
        assert original_name(keras_name(name)) == name
    with pytest.raises(ValueError, match="reversible"):
        keras_name("a.b")


@pytest.fixture(scope="module")
def tiny_models():
    kwargs = dict(input_size=128, score_threshold=0.0)
    return {
        "c2": ep.build_efficientpose(0, 2, scale_subnet=True, **kwargs),
        "c2_other": ep.build_efficientpose(0, 2, scale_subnet=True, **kwargs),
        "c3": ep.build_efficientpose(0, 3, scale_subnet=True, **kwargs),
    }


def _inputs():
    rng = np.random.default_rng(3)
    return [rng.standard_normal((1, 128, 128, 3)).astype(np.float32),
            np.array([[572.0, 573.0, 325.0, 242.0, 1000.0, 0.2]], np.float32)]


def test_save_weights_round_trip_in_the_original_layout(tiny_models, tmp_path):
    source, target = tiny_models["c2"], tiny_models["c2_other"]
    path = save_weights(source, tmp_path / "weights.h5")
    layers = read_legacy_hdf5(path)
    assert "fpn_cells/cell_0/fnode0/add" in layers
    assert layers["fpn_cells/cell_0/fnode0/add"][0][0] == "fpn_cells/cell_0/fnode0/add/fpn_cells/cell_0/fnode0/add:0"
    assert layers["block1a_dwconv"][0][0] == "block1a_dwconv/depthwise_kernel:0"
    head = [n for n, _ in layers["rotation_net"]]
    assert head[0] == "rotation_net/rotation_net/rotation-0/depthwise_kernel:0"
    box = [n for n, _ in layers["box_net"]]
    first_statistic = min(i for i, n in enumerate(box) if "/moving_" in n)
    assert all("/moving_" in n for n in box[first_statistic:])  # non-trainable arrays last, as the original
    report = load_weights(target, path, verbose=False)
    assert not report.skipped and not report.missing
    for a, b in zip(source.training(_inputs()), target.training(_inputs())):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_other_class_count_raises_naming_layers_and_shapes(tiny_models, tmp_path):
    path = save_weights(tiny_models["c2"], tmp_path / "c2.h5")
    with pytest.raises(WeightsMismatchError, match=r"class_net/class-predict: file .*18.* vs model .*27"):
        load_weights(tiny_models["c3"], path, verbose=False)
    report = load_weights(tiny_models["c3"], path, skip_mismatch=True, verbose=False)
    assert [name for name, _, _ in report.skipped] == ["class_net/class-predict"]
    assert "class_net/class-0" in report.loaded and "rotation_net/rotation-init-predict" in report.loaded
    np.testing.assert_array_equal(
        tiny_models["c3"].training.get_layer("box_net").sublayers_by_name()["box-0"].weights[0].numpy(),
        tiny_models["c2"].training.get_layer("box_net").sublayers_by_name()["box-0"].weights[0].numpy(),
    )


def test_other_phi_raises(tmp_path):
    phi1 = ep.build_efficientpose(1, 1, input_size=128)
    path = save_weights(phi1, tmp_path / "phi1.h5")
    phi0 = ep.build_efficientpose(0, 1, input_size=128)
    with pytest.raises(WeightsMismatchError, match="another class count or phi"):
        load_weights(phi0, path, verbose=False)
    keras.backend.clear_session()


def test_missing_and_non_hdf5_files(tiny_models, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_weights(tiny_models["c2"], tmp_path / "nope.h5")
    text = tmp_path / "weights.h5"
    text.write_text("not weights")
    with pytest.raises(ValueError, match="not an HDF5 file"):
        load_weights(tiny_models["c2"], text)
    unrelated = tmp_path / "unrelated.h5"
    with h5py.File(unrelated, "w") as f:
        f.attrs["layer_names"] = [b"dense_7"]
        group = f.create_group("dense_7")
        group.attrs["weight_names"] = [b"dense_7/kernel:0"]
        group.create_dataset("dense_7/kernel:0", data=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="No layer of weights file"):
        load_weights(tiny_models["c2"], unrelated)


def test_backbone_only_file_loads_partially(tmp_path):
    # An ImageNet EfficientNet file holds the backbone only (and a classifier top).
    image = keras.Input((128, 128, 3))
    features = efficientnet_features(image, "B0")
    top = keras.layers.Conv2D(8, 1, name="top_conv")(features[-1])
    backbone = keras.Model(image, top)
    for variable in backbone.weights:
        variable.assign(np.random.default_rng(0).standard_normal(variable.shape).astype("float32"))
    path = save_weights(backbone, tmp_path / "imagenet.h5")
    model = ep.build_efficientpose(0, 1, input_size=128)
    report = load_weights(model, path, verbose=False)
    assert "stem_conv" in report.loaded and "top_conv" in report.unused
    assert "box_net/box-0" in report.missing
    np.testing.assert_array_equal(model.training.get_layer("block3a_dwconv").weights[0].numpy(),
                                  backbone.get_layer("block3a_dwconv").weights[0].numpy())


def test_keras_native_weights_files_are_delegated(tiny_models, tmp_path):
    path = tmp_path / "native.weights.h5"
    tiny_models["c2"].training.save_weights(path)
    for variable in tiny_models["c2_other"].training.weights:
        variable.assign(variable.numpy() + 0.5)
    report = load_weights(tiny_models["c2_other"], path, verbose=False)
    assert report.loaded
    for a, b in zip(tiny_models["c2"].training(_inputs()), tiny_models["c2_other"].training(_inputs())):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
