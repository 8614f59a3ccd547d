"""What the diagnostics of a training run share (``benchmark.py gradients``, ``probe`` and
``headfit``).

Each takes a train.py run folder, rebuilds its model at one of its checkpoints
(or with fresh random weights) and its training arguments, and writes its
figures as JSON.
"""

from __future__ import annotations

import json

import numpy as np

from epose.core.anchors import bbox_transform_inv

AT = ("best", "last", "init")


def add_run_options(parser, json_name):
    """``--weights RUN``, ``--at best|last|init`` and ``--json FILE`` (default name ``json_name``)."""
    parser.add_argument("--weights", required=True, metavar="RUN", help="a train.py run folder")
    parser.add_argument("--at", choices=AT, default="best",
                        help="the run's best checkpoint, its last one, or fresh random weights (default best)")
    parser.add_argument("--json", default=None, help=f"write the figures to this file (e.g. {json_name})")


def check_run(run_dir) -> None:
    """Raises ``BadInput`` naming ``--weights`` unless ``run_dir`` holds a train.py run (its config.json)."""
    from epose.apps.runs import BadInput, read_run_config

    try:
        read_run_config(run_dir)
    except BadInput as error:
        raise BadInput(f"--weights {run_dir}: {error}") from None


def load_run(run_dir, at):
    """(training arguments, model) of a run folder that ``check_run`` accepted: the arguments as
    ``--resume`` reads them, the model with the ``at`` checkpoint or, for ``"init"``, with random weights
    seeded by the run's ``--seed``."""
    import keras

    from epose.apps.runs import load_run_model
    from epose.apps.training.cli import parse_args

    arguments = parse_args(["--resume", str(run_dir)])
    keras.utils.set_random_seed(int(arguments.seed))
    return arguments, load_run_model(run_dir, weights=None if at == "init" else at)


def write_results(results, path) -> None:
    """Writes ``results`` as JSON to ``path`` (replaced whole or not at all) and says so; nothing if None."""
    from epose.core.files import write_atomically

    if path is not None:
        write_atomically(path, json.dumps(results, indent=2))
        print(f"Written to {path}")


def head_inputs_model(model):
    """A Keras model of the same inputs whose outputs are the five BiFPN levels that the rotation head
    reads, (B, H_l, W_l, C) for P3..P7, then the ``transformation`` and the ``regression`` (box deltas)
    outputs."""
    import keras

    node = model.get_layer("rotation_net")._inbound_nodes[0]
    pyramid = node.input_tensors[0] if isinstance(node.input_tensors[0], (list, tuple)) else node.input_tensors
    return keras.Model(model.inputs, [*pyramid, model.get_layer("transformation").output,
                                      model.get_layer("regression").output])


def nearest_rotations(matrices):
    """(N, 3, 3) rotations nearest (Frobenius) to (N, 9) or (N, 3, 3) matrices."""
    u, _, vt = np.linalg.svd(np.asarray(matrices, np.float64).reshape(-1, 3, 3))
    # u diag(1, 1, det(u vt)) vt: a proper rotation, not a reflection.
    u[:, :, 2] *= np.linalg.det(u @ vt)[:, None]
    return u @ vt


def mean_rotation(matrices):
    """(3, 3): the rotation nearest to the mean of (P, 3, 3) rotation matrices; NaN for P = 0."""
    matrices = np.asarray(matrices)
    return nearest_rotations(matrices.mean(0))[0] if len(matrices) else np.full((3, 3), np.nan)


def run_losses(train_args, generator):
    """The run's losses (``build_losses``: by output name), as ``train.py`` compiled them from
    ``train_args``, on the generator's loss points."""
    from efficientpose.losses import build_losses
    from epose.core.config import ROTATION_PARAMETERS

    return build_losses(generator.get_all_3d_model_points_array_for_loss(), scale_subnet=train_args.scale_subnet,
                        symmetric_loss=train_args.symmetric_loss, volume_weight=train_args.volume_weight,
                        num_rotation_parameters=ROTATION_PARAMETERS[train_args.rotation],
                        pose_loss=train_args.pose_loss, rotation_weight=train_args.rotation_weight,
                        pose_weighting=train_args.pose_weighting, scale_loss=train_args.scale_loss)


def single_object_images(model, generator, num_rotation_parameters, augment_seed=None, chunk=16):
    """The images of ``generator`` that show exactly one object, passed through ``model`` in chunks.

    Yields, per chunk, ``(levels, images)``: the five BiFPN levels the rotation head reads (arrays
    (n, H_l, W_l, C), P3..P7), and per image a dict with ``box`` (x0, y0, x1, y1, network-input
    pixels), ``label`` (its class), ``rotation`` (3, 3, the true one), ``translation`` (3, the true one,
    dataset units),
    ``positive`` (int array: its positive anchors), ``targets`` (A, T + 3, its transformation
    targets), ``run_head`` (3, 3: the model's own rotation averaged over the positive anchors, NaN
    without one), ``run_translation`` (3: the model's translation averaged over them, NaN without one)
    and ``run_box_side`` (the mean over them of the side sqrt(w * h) of the box the model predicts there,
    network-input pixels, NaN without one).

    With ``augment_seed`` the generator's augmentation draws from a generator seeded by
    (``augment_seed``, image index), so that a rerun sees the same images.
    """
    from scipy.spatial.transform import Rotation

    from efficientpose.rotations import rotation_matrix

    both = head_inputs_model(model)
    for first in range(0, generator.size(), chunk):
        inputs_of, images = [], []
        for index in range(first, min(first + chunk, generator.size())):
            rng = None if augment_seed is None else np.random.default_rng((augment_seed, index))
            inputs, targets, annotations = generator.compute_inputs_targets([index], debug=True, rng=rng)
            if len(annotations[0]["bboxes"]) != 1:
                continue
            target = targets["transformation"][0]
            inputs_of.append(inputs)
            images.append({"box": annotations[0]["bboxes"][0], "targets": target,
                           "label": int(annotations[0]["labels"][0]),
                           "translation": np.asarray(annotations[0]["translations"][0], np.float64),
                           "positive": np.flatnonzero(np.round(target[:, -1]) == 1),
                           "rotation": Rotation.from_rotvec(annotations[0]["rotations"][0][:3]).as_matrix()})
        if not images:
            continue
        *levels, transformation, regression = both.predict_on_batch([np.stack([inputs[0][0] for inputs in inputs_of]),
                                                         np.stack([inputs[1][0] for inputs in inputs_of])])
        for n, image in enumerate(images):
            predicted = transformation[n][image["positive"], :num_rotation_parameters]
            image["run_head"] = mean_rotation(np.asarray(rotation_matrix(predicted, num_rotation_parameters)))
            # The translation is the output's last three columns, after the rotation [and the scale].
            translations = transformation[n][image["positive"], -3:]
            image["run_translation"] = translations.mean(axis=0) if len(translations) else np.full(3, np.nan)
            boxes = bbox_transform_inv(generator.anchors[image["positive"]], regression[n][image["positive"]])
            sides = np.sqrt((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
            image["run_box_side"] = float(sides.mean()) if len(sides) else float("nan")
        yield levels, images
