"""What the diagnostics of a training run share (``benchmark.py gradients``, ``probe`` and
``headfit``).

Each takes a train.py run folder, rebuilds its model at one of its checkpoints
(or with fresh random weights) and its training arguments, and writes its
figures as JSON.
"""

from __future__ import annotations

import json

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
    reads, (B, H_l, W_l, C) for P3..P7, then the ``transformation`` output."""
    import keras

    node = model.get_layer("rotation_net")._inbound_nodes[0]
    pyramid = node.input_tensors[0] if isinstance(node.input_tensors[0], (list, tuple)) else node.input_tensors
    return keras.Model(model.inputs, [*pyramid, model.get_layer("transformation").output])
