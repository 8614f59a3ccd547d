"""The run folder written by ``train.py``, and models rebuilt from weights.

One place for the run-folder format (``config.json``, the checkpoints) and
for turning what a user passes as ``--weights`` (an original ``.h5``, this
project's weights file, a run folder) into a model: training resumes from
it, and ``evaluate.py`` and ``inference.py`` rebuild from it.

``config.json`` holds ``{"format": RUN_FORMAT, "version": RUN_VERSION,
"model": ModelConfig fields, "dataset": {...}, "arguments": {...},
"files": {"best": "<best weights file>", ...}}``.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from epose.core.config import ModelConfig

RUN_FORMAT = "epose-keras-run"
RUN_VERSION = 1
CONFIG_FILE = "config.json"
CHECKPOINT_DIR = "checkpoints"
STATE_FILE = "state.json"
# Losses and metrics of every finished epoch, one row each.
HISTORY_FILE = "history.csv"
# Weights looked for in a folder without a run config, in this order (newest file of the first match).
WEIGHTS_PATTERNS = ("*best*.h5", "*best*.keras", "*.weights.h5", "*.h5", "*.keras")


class BadInput(ValueError):
    """A command-line or data error the user can fix; the scripts print it and exit with code 2."""


def read_run_config(run_dir) -> dict:
    """The parsed ``config.json`` of a run folder; raises ``BadInput`` if absent or not one."""
    path = pathlib.Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise BadInput(f"{run_dir!s} is not a run folder: {path} does not exist")
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise BadInput(f"cannot read {path}: {error}") from error
    if not isinstance(config, dict) or config.get("format") != RUN_FORMAT or "model" not in config:
        raise BadInput(f"{path} is not a training configuration of this project (format {RUN_FORMAT!r})")
    return config


def read_state(run_dir):
    """The resume state (``checkpoints/state.json``) of a run folder, or None."""
    path = pathlib.Path(run_dir) / CHECKPOINT_DIR / STATE_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text(encoding="utf-8"))


def load_run_model(run_dir, weights="best"):
    """Rebuilds the model of a run folder and loads its weights.

    Args:
        run_dir: a folder written by ``train``.
        weights: ``"best"`` (the best checkpoint), ``"last"`` (the resume
            checkpoint of the last finished epoch) or None (no weights).
    Returns:
        EfficientPose (``.training``, ``.prediction``, ``.config``).
    """
    # The model layers import TensorFlow; imported on use so that the scripts' -h answers without it.
    from efficientpose.model import build_from_config
    from efficientpose.weights import load_weights

    config = read_run_config(run_dir)
    model = build_from_config(ModelConfig.from_dict(config["model"]))
    run_dir = pathlib.Path(run_dir)
    if weights == "best":
        path = run_dir / config["files"]["best"]
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist (no best checkpoint was written); try weights='last'.")
        load_weights(model, path, verbose=False)
    elif weights == "last":
        state = read_state(run_dir)
        if state is None:
            raise FileNotFoundError(f"{run_dir / CHECKPOINT_DIR / STATE_FILE} does not exist (no epoch finished).")
        model.training.load_weights(run_dir / CHECKPOINT_DIR / state["weights"], skip_mismatch=True)
    elif weights is not None:
        raise ValueError(f"weights must be 'best', 'last' or None, got {weights!r}.")
    return model


def _entry(config, key, dataset_key=None):
    """``config[key]``, else ``config["dataset"][dataset_key or key]`` (a run's ``config.json`` keeps the
    dataset's entries under ``"dataset"``, an export's metadata at its top); {} if neither."""
    config = config or {}
    return config.get(key) or (config.get("dataset") or {}).get(dataset_key or key) or {}


def _record(table) -> dict:
    """{"class id": values rounded to 1e-6 as lists} of {class id: array}: JSON-able."""
    return {str(int(k)): np.round(np.asarray(v, dtype=np.float64), 6).tolist() for k, v in (table or {}).items()}


def class_names(config) -> dict:
    """{class id: name} of a run's ``config.json`` dict (or a file with ``class_names``); {} if none."""
    names = _entry(config, "class_names", "class_to_name")
    if isinstance(names, list):
        return dict(enumerate(names))
    return {int(k): str(v) for k, v in names.items()}


def object_cubes(config) -> dict:
    """{class id: (8, 3) float64 cube corners} of a run's ``config.json`` dict or an export's metadata; {} if none.

    The corners are the object's bounding cube in its own frame, dataset units (mm for
    Linemod), in ``epose.core.geometry.CUBE_SIGNS`` order.
    """
    cubes = _entry(config, "cubes")
    out = {}
    for key, corners in cubes.items():
        corners = np.asarray(corners, dtype=np.float64)
        if corners.shape != (8, 3) or not np.all(np.isfinite(corners)):
            raise BadInput(f"the cube of class {key} in the configuration is not 8 finite corners (8, 3): {corners!r}")
        out[int(key)] = corners
    return out


def class_priors(config) -> dict:
    """{class id: (3,) float64 prior size} of a run's ``config.json`` dict or an export's metadata; {} if none.

    A class's prior is the size (dataset units, mm for Linemod; x, y, z extent) that a predicted
    scale of (1, 1, 1) stands for. It is the class's own cube unless the run trained it with
    another object's (``--loss-model-from``), so a predicted size is ``prior * scale``, not
    ``cube extent * scale``. Runs and exports written before these were stored have none.
    """
    priors = _entry(config, "class_priors")
    out = {}
    for key, size in priors.items():
        size = np.asarray(size, dtype=np.float64)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
            raise BadInput(f"the prior size of class {key} in the configuration is not 3 positive finite "
                           f"extents (x, y, z): {size!r}")
        out[int(key)] = size
    return out


def priors_record(priors) -> dict:
    """{"class id": [x, y, z]} of {class id: (3,) size} or a (C, 3) array: ``class_priors``'s input, JSON-able."""
    return _record(priors if priors is None or isinstance(priors, dict) else dict(enumerate(np.asarray(priors))))


def cubes_record(cubes) -> dict:
    """{"class id": [[x, y, z] * 8]} of {class id: (8, 3) corners}: ``object_cubes``'s input, JSON-able."""
    return _record(cubes)


def _read_json_object(path):
    path = pathlib.Path(path)
    if not path.is_file():
        raise BadInput(f"Config file {str(path)!r} does not exist.")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise BadInput(f"Config file {str(path)!r} is not valid JSON: {error}; restore it from a copy, or give "
                       "the weights file itself and a complete config with --config") from error
    if not isinstance(data, dict):
        raise BadInput(f"Config file {str(path)!r} must hold a JSON object.")
    return data


def _run_config_of(folder):
    """The ``config.json`` of ``folder`` or of the run folder above it (``RUN/checkpoints``), or None."""
    for candidate in (folder, folder.parent):
        if (candidate / CONFIG_FILE).is_file():
            return candidate / CONFIG_FILE
    return None


def resolve_weights(weights):
    """(weights file, config.json path or None) of a weights file or a run folder.

    A run folder gives the best weights its ``config.json`` names; another
    folder the newest file matching ``WEIGHTS_PATTERNS``; a file gives
    itself, with the run's ``config.json`` beside it or one folder up (any
    checkpoint in ``RUN/checkpoints`` belongs to the run).
    """
    path = pathlib.Path(weights)
    if not path.exists():
        raise BadInput(f"Weights {str(path)!r} do not exist; give an .h5 weights file or a train.py run folder.")
    config = _run_config_of(path if path.is_dir() else path.parent)
    if not path.is_dir():
        return path, config
    if config is not None:
        best = (_read_json_object(config).get("files") or {}).get("best")
        if best and (path / best).is_file():
            return path / best, config
    for pattern in WEIGHTS_PATTERNS:
        found = sorted(path.glob(pattern), key=lambda p: p.stat().st_mtime)
        if found:
            return found[-1], config
    raise BadInput(f"Run folder {str(path)!r} holds no weights file ({', '.join(WEIGHTS_PATTERNS)}).")


def check_weights_file(path) -> None:
    """Raises ``OSError`` naming the file when an HDF5 weights file cannot be opened.

    A truncated or damaged ``.h5`` is then found before a model is built or
    data is read; other files (``.keras``) are left to their loader.
    """
    path = pathlib.Path(path)
    if not path.is_file() or not path.name.lower().endswith((".h5", ".hdf5")):
        return
    import h5py  # a dependency of Keras; no TensorFlow

    try:
        with h5py.File(path, "r"):
            pass
    except OSError as error:
        raise OSError(f"{path} cannot be read as HDF5 weights ({error})") from error


def model_config(config_path=None, **overrides):
    """(ModelConfig, the config file's whole dict) from a config file and overrides.

    Args:
        config_path: a run's ``config.json`` (its ``"model"`` entry), or a
            JSON object of ModelConfig fields; None for overrides only.
        **overrides: ModelConfig fields; None values are ignored, others
            win over the file's.
    Raises:
        BadInput: no phi / num_classes anywhere, or an invalid configuration.
    """
    values, whole = {}, {}
    if config_path is not None:
        whole = _read_json_object(config_path)
        nested = next((whole[k] for k in ("model", "model_config") if isinstance(whole.get(k), dict)), None)
        values = dict(nested) if nested is not None else {k: v for k, v in whole.items() if k != "class_names"}
    values.update({k: v for k, v in overrides.items() if v is not None})
    if "phi" not in values or "num_classes" not in values:
        raise BadInput("No configuration found for these weights: give --phi and --num-classes "
                       f"(and --scale-subnet for ePose weights), or a run folder with {CONFIG_FILE}.")
    try:
        return ModelConfig.from_dict(values), whole
    except (KeyError, ValueError) as error:
        raise BadInput(f"Invalid model configuration: {error}") from error


def load_model(weights, config_path=None, **overrides):
    """Builds the model that ``weights`` were trained as, and loads them.

    Args:
        weights: an original or our ``.h5``, a ``.keras``/``.weights.h5``
            file, or a run folder.
        config_path: a config file to use instead of the run's ``config.json``.
        **overrides: ModelConfig fields (``phi``, ``num_classes``,
            ``scale_subnet``, ``norm``, ``score_threshold``, ...); None is ignored.
    Returns:
        (EfficientPose, weights file, the config file's dict).
    Raises:
        BadInput: missing weights, no configuration, weights of another configuration.
    """
    # As in load_run_model: TensorFlow only when a model is built.
    from efficientpose.model import build_from_config
    from efficientpose.weights import WeightsMismatchError, load_weights

    path, found_config = resolve_weights(weights)
    cfg, whole = model_config(config_path or found_config, **overrides)
    check_weights_file(path)
    model = build_from_config(cfg)
    try:
        load_weights(model, path, verbose=False)
    except WeightsMismatchError as error:
        label, in_file, in_model = error.mismatches[0]
        raise BadInput(
            f"--weights {path} does not fit the model built (phi {cfg.phi}, {cfg.num_classes} classes, "
            f"scale_subnet={cfg.scale_subnet}, norm={cfg.norm}): {len(error.mismatches)} layers differ in shape, "
            f"e.g. {label}: file {in_file} vs model {in_model}; give the options the file was trained with "
            "(--phi, --num-classes, --scale-subnet, --norm), or its run folder, whose config.json has them"
        ) from error
    except (FileNotFoundError, ValueError) as error:
        raise BadInput(f"--weights {path}: {error}") from error
    return model, path, whole
