"""The names and layouts that the model, the data, the evaluation and the exports share.

One place for what would otherwise be spelled in each of them: the names of
the prediction outputs, the columns of the ``transformation`` output and
target, and the default detection filter of each purpose.
"""

from __future__ import annotations

# Outputs of the prediction model (after the detection filter), in order;
# ``scalings`` only with the scale subnet.
PREDICTION_OUTPUTS = ("boxes", "scores", "labels", "rotations", "translations", "scalings")

# Outputs of the training model (the original's names: its loss targets fit).
TRAINING_OUTPUTS = ("classification", "regression", "transformation")

NUM_ROTATION_PARAMETERS = 3  # axis-angle / pi, as the original
NUM_TRANSLATION_PARAMETERS = 3  # tx, ty, tz in dataset units (mm for Linemod)
NUM_SCALE_PARAMETERS = 3  # size relative to the class prior, per axis

# Inference and export keep what a user would draw; evaluation keeps every
# detection that average precision needs (the pose metrics take the best
# detection per class, so a lower threshold never hides one).
INFERENCE_SCORE_THRESHOLD = 0.5
EVALUATION_SCORE_THRESHOLD = 0.05
MAX_DETECTIONS = 100
NMS_THRESHOLD = 0.5


def prediction_outputs(scale_subnet: bool) -> tuple:
    """Names of the prediction outputs of a model with or without the scale subnet."""
    return PREDICTION_OUTPUTS if scale_subnet else PREDICTION_OUTPUTS[:5]


def transformation_width(scale_subnet: bool = False, num_rotation_parameters: int = NUM_ROTATION_PARAMETERS) -> int:
    """Channels of the network's ``transformation`` output: rotation, [scale,] translation."""
    return num_rotation_parameters + (NUM_SCALE_PARAMETERS if scale_subnet else 0) + NUM_TRANSLATION_PARAMETERS


def transformation_target_layout(scale_targets: bool = False,
                                 num_rotation_parameters: int = NUM_ROTATION_PARAMETERS) -> dict:
    """Column slices of the ``transformation`` target by name.

    The target holds the output's columns (``rotation``, [``scale``,]
    ``translation``) and then ``is_symmetric``, ``class_id`` and
    ``anchor_state``, one column each: width ``transformation_width + 3``.
    """
    widths = [("rotation", num_rotation_parameters)]
    if scale_targets:
        widths.append(("scale", NUM_SCALE_PARAMETERS))
    widths += [("translation", NUM_TRANSLATION_PARAMETERS), ("is_symmetric", 1), ("class_id", 1),
               ("anchor_state", 1)]
    layout, start = {}, 0
    for name, width in widths:
        layout[name] = slice(start, start + width)
        start += width
    return layout


def transformation_target_width(scale_targets: bool = False,
                                num_rotation_parameters: int = NUM_ROTATION_PARAMETERS) -> int:
    """Columns of the ``transformation`` target, anchor state included."""
    return transformation_width(scale_targets, num_rotation_parameters) + 3
