"""Loading and saving weights by layer name, compatible with the originals.

Reads the legacy Keras HDF5 weights format written by the original
EfficientPose, ePose, xuannianz/EfficientDet and qubvel/efficientnet (and by
``save_weights`` below) with h5py: a file attribute ``layer_names`` and one
group per top-level layer whose attribute ``weight_names`` orders its arrays.
Top-level names are mapped with ``epose.core.naming`` (``/`` <-> ``.``).
A nested head (``rotation_net``, ...) is one group; its arrays are matched
to the head's sublayers by sublayer name (the path component before the
variable name, e.g. ``rotation-0-bn-3`` in
``rotation_net/rotation_net/rotation-0-bn-3/gamma:0``).

Keras 3's own formats (``.weights.h5``, ``.keras``) are delegated to Keras.
"""

from __future__ import annotations

import dataclasses
import io
import os
from collections import OrderedDict

import h5py
import keras
import numpy as np

from efficientpose.heads import Head
from epose.core.files import write_atomically
from epose.core.naming import original_name

# Variable names that differ between tf.keras 2 and Keras 3.
_ALIASES = {"depthwise_kernel": "kernel"}


class WeightsMismatchError(ValueError):
    """Raised when a weights file does not fit the model (another phi or class count).

    Attributes:
        mismatches: list of (layer, shapes in the file, shapes in the model).
    """

    def __init__(self, message, mismatches=()):
        super().__init__(message)
        self.mismatches = list(mismatches)


@dataclasses.dataclass
class LoadReport:
    """What ``load_weights`` did.

    Attributes:
        path: the file.
        loaded: layer (or ``head/sublayer``) names whose weights were set.
        skipped: (name, file shapes, model shapes) of mismatched layers left as they were.
        missing: model layers with weights that the file does not have.
        unused: file layers with weights that the model does not have.
    """

    path: str
    loaded: list = dataclasses.field(default_factory=list)
    skipped: list = dataclasses.field(default_factory=list)
    missing: list = dataclasses.field(default_factory=list)
    unused: list = dataclasses.field(default_factory=list)

    def summary(self) -> str:
        lines = [
            f"Loaded weights from {self.path}: {len(self.loaded)} layers loaded, "
            f"{len(self.skipped)} skipped (shape mismatch), {len(self.missing)} not in the file, "
            f"{len(self.unused)} in the file but not in the model."
        ]
        lines += [f"  skipped {name}: file {fs} vs model {ms}" for name, fs, ms in self.skipped]
        if self.missing:
            lines.append("  not in the file: " + ", ".join(self.missing[:20]) + (" ..." if len(self.missing) > 20 else ""))
        return "\n".join(lines)


def _decode(values):
    return [v.decode("utf8") if isinstance(v, bytes) else str(v) for v in values]


def _short(weight_name):
    """``a/b/sub/gamma:0`` -> (``sub``, ``gamma``)."""
    parts = weight_name.split(":")[0].split("/")
    return (parts[-2] if len(parts) > 1 else "", parts[-1])


def _is_hdf5(path):
    with open(path, "rb") as handle:
        return handle.read(8) == b"\x89HDF\r\n\x1a\n"


def read_legacy_hdf5(path):
    """Reads a legacy Keras HDF5 weights file.

    Returns:
        OrderedDict original layer name -> list of (weight name, np.ndarray), or
        None when the file is HDF5 but not in the legacy layout.
    """
    with h5py.File(path, "r") as f:
        root = f["model_weights"] if "model_weights" in f and "layer_names" not in f.attrs else f
        if "layer_names" not in root.attrs:
            return None
        layers = OrderedDict()
        for name in _decode(root.attrs["layer_names"]):
            group = root[name]
            names = _decode(group.attrs.get("weight_names", []))
            if names:
                layers[name] = [(w, np.asarray(group[w])) for w in names]
        return layers


def _targets(model):
    """dict original name -> (label, list of variables) for every weighted layer.

    Heads contribute one entry per sublayer under the key ``(head, sublayer)``.
    """
    targets = {}
    for layer in model.layers:
        if isinstance(layer, Head):
            for sub_name, sub in layer.sublayers_by_name().items():
                targets[(layer.name, sub_name)] = sub.weights
        elif layer.weights:
            targets[original_name(layer.name)] = layer.weights
    return targets


def _order(arrays, variables):
    """Orders file arrays to match variables by name, else by position."""
    file_names = [_short(name)[1] for name, _ in arrays]
    file_names = [_ALIASES.get(n, n) for n in file_names]
    model_names = [v.name.split("/")[-1] for v in variables]
    if sorted(file_names) == sorted(model_names) and len(set(model_names)) == len(model_names):
        by_name = dict(zip(file_names, arrays))
        return [by_name[n][1] for n in model_names]
    return [a for _, a in arrays]


def load_weights(model, path, skip_mismatch=False, verbose=True) -> LoadReport:
    """Loads weights by layer name into an EfficientPose model.

    Args:
        model: keras.Model: the model of ``build_efficientpose``, one of its
            prediction views, or any model whose layers are named as the file's.
        path: legacy Keras HDF5 weights of the original EfficientPose, ePose,
            EfficientDet (xuannianz) or EfficientNet (ImageNet), this
            project's ``save_weights`` files, or Keras 3 ``.weights.h5`` / ``.keras``.
        skip_mismatch: bool. Leave layers whose shapes differ (another class
            count) as they are instead of raising.
        verbose: bool. Print the report's summary.
    Returns:
        LoadReport.
    Raises:
        FileNotFoundError: no such file.
        ValueError: not an HDF5 / Keras file, or no layer of the file fits.
        WeightsMismatchError: shapes differ and ``skip_mismatch`` is False.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"Weights file {path!r} does not exist.")
    if not path.endswith(".keras") and not _is_hdf5(path):
        raise ValueError(
            f"Weights file {path!r} is not an HDF5 file; expected an original EfficientPose/ePose "
            "'.h5' weights file, a '.weights.h5' file or a '.keras' model."
        )
    layers = None if path.endswith(".keras") else read_legacy_hdf5(path)
    if layers is None:
        model.load_weights(path, skip_mismatch=skip_mismatch)
        report = LoadReport(path, loaded=[layer.name for layer in model.layers if layer.weights])
        return _finish(report, verbose)
    return _finish(_assign(model, layers, path, skip_mismatch), verbose)


def _group_head_arrays(arrays):
    grouped = OrderedDict()
    for name, array in arrays:
        grouped.setdefault(_short(name)[0], []).append((name, array))
    return grouped


def _assign(keras_model, layers, path, skip_mismatch):
    report = LoadReport(path)
    targets = _targets(keras_model)
    pending = []  # (label, variables, arrays)
    used_targets = set()
    for name, arrays in layers.items():
        if name in targets:
            pending.append((name, targets[name], arrays))
            used_targets.add(name)
            continue
        head_keys = {key[1]: key for key in targets if isinstance(key, tuple) and key[0] == name}
        if not head_keys:
            report.unused.append(name)
            continue
        for sub, sub_arrays in _group_head_arrays(arrays).items():
            key = head_keys.get(sub)
            if key is None:
                report.unused.append(f"{name}/{sub}")
                continue
            pending.append((f"{name}/{sub}", targets[key], sub_arrays))
            used_targets.add(key)

    mismatches = []
    assignments = []
    for label, variables, arrays in pending:
        ordered = _order(arrays, variables)
        file_shapes = [tuple(a.shape) for a in ordered]
        model_shapes = [tuple(v.shape) for v in variables]
        if file_shapes != model_shapes:
            mismatches.append((label, file_shapes, model_shapes))
        else:
            assignments.append((label, variables, ordered))
    if mismatches and not skip_mismatch:
        details = "\n".join(f"  {label}: file {fs} vs model {ms}" for label, fs, ms in mismatches[:30])
        raise WeightsMismatchError(
            f"Weights file {path!r} does not fit this model: {len(mismatches)} layers differ in shape "
            f"(another class count or phi?):\n{details}\n"
            "Build the model with the file's configuration, or pass skip_mismatch=True to load "
            "the layers that fit and leave the others initialised.",
            mismatches,
        )
    if not assignments:
        raise ValueError(
            f"No layer of weights file {path!r} matches this model by name "
            f"(file layers start with {list(layers)[:5]}); is it a weights file of EfficientPose, "
            "EfficientDet or EfficientNet?"
        )
    for label, variables, arrays in assignments:
        for variable, array in zip(variables, arrays):
            variable.assign(array.astype(variable.dtype))
        report.loaded.append(label)
    report.skipped = mismatches
    report.missing = [
        key if isinstance(key, str) else "/".join(key) for key in targets if key not in used_targets
    ]
    return report


def _finish(report, verbose):
    if verbose:
        print(report.summary())
    return report


def _weight_name(group, layer, variable, head=None):
    var = variable.name.split("/")[-1]
    if isinstance(layer, keras.layers.DepthwiseConv2D) and var == "kernel":
        var = "depthwise_kernel"
    if type(layer).__name__ == "WeightedAdd":
        return f"{group}/{group}:0"
    if head is not None:
        if layer.name.startswith("iterative-"):
            nested = f"iterative_{head.prefix}_subnet"
            return f"{group}/{nested}/{nested}/{layer.name}/{var}:0"
        return f"{group}/{group}/{layer.name}/{var}:0"
    return f"{group}/{var}:0"


def save_weights(model, path):
    """Writes weights in the original's legacy HDF5 layout, atomically (``write_atomically``).

    The file loads here with ``load_weights`` and, layer by layer, in the
    original implementation (``load_weights(by_name=True)``).

    Args:
        model: keras.Model (the model of ``build_efficientpose``).
        path: the ``.h5`` file to write; its folder is created if missing.
    Returns:
        str: ``path``.
    """
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        names = []
        for layer in model.layers:
            group_name = original_name(layer.name)
            names.append(group_name.encode("utf8"))
            group = f.create_group(group_name)
            entries = _weight_entries(group_name, layer)
            group.attrs["weight_names"] = [n.encode("utf8") for n, _ in entries]
            for name, variable in entries:
                group.create_dataset(name, data=np.asarray(variable.numpy()))
        f.attrs["layer_names"] = names
        f.attrs["backend"] = b"tensorflow"
        f.attrs["keras_version"] = keras.__version__.encode("utf8")
    return str(write_atomically(path, buffer.getvalue()))


def _weight_entries(group_name, layer):
    """(file weight name, variable) of one layer, trainable first; a head's sublayers in the original's order."""
    if not isinstance(layer, Head):
        return [(_weight_name(group_name, layer, v), v) for v in layer.trainable_weights + layer.non_trainable_weights]
    subs = list(layer.sublayers_by_name().values())
    return [(_weight_name(group_name, sub, v, head=layer), v)
            for trainable in (True, False) for sub in subs
            for v in (sub.trainable_weights if trainable else sub.non_trainable_weights)]


__all__ = ["LoadReport", "WeightsMismatchError", "load_weights", "read_legacy_hdf5", "save_weights"]
