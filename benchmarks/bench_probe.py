"""How much of the rotation the layers the heads share hold: a linear readout at the object's centre.

For a train.py run (``--weights RUN``), each image of its training split and
of its held-out split is passed through the model without augmentation; the
feature vector of the first annotated object is read at the pyramid cell of
its box centre on every BiFPN level (the rotation head's inputs there:
5 levels x the BiFPN width). A ridge regression from these vectors to the
object's rotation matrix is fitted on the training images; its predictions,
projected to the nearest rotation, are scored by the rotation error
(degrees) on both splits. The constant guess (the projected mean of the
training rotations) is the floor; ``--at init`` gives the same readout of the
model's fresh random weights, the head's own error is what ``evaluate.py``
reports. A readout well below the head's error says that the information is
in the features and that the head does not use it.

    python benchmark.py probe --weights RUN [--at best|last|init] [--ridge 10] [--json probe.json]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from eval.metrics import rotation_error


def nearest_rotations(matrices):
    """(N, 3, 3) rotations nearest (Frobenius) to (N, 9) or (N, 3, 3) matrices."""
    u, _, vt = np.linalg.svd(np.asarray(matrices, np.float64).reshape(-1, 3, 3))
    # u diag(1, 1, det(u vt)) vt: a proper rotation, not a reflection.
    u[:, :, 2] *= np.linalg.det(u @ vt)[:, None]
    return u @ vt


def ridge_readout(train_x, train_y, test_x, ridge):
    """Predictions for ``test_x`` of a ridge regression fitted on (train_x (N, D), train_y (N, K)).

    The features are standardised on the training set, a bias column is added (not penalised).
    """
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6

    def design(x):
        return np.c_[(x - mean) / std, np.ones(len(x))]

    a = design(train_x)
    penalty = ridge * np.eye(a.shape[1])
    penalty[-1, -1] = 0.0
    weights = np.linalg.solve(a.T @ a + penalty, a.T @ train_y)
    return design(test_x) @ weights


def readout_errors(train_x, train_r, test_x, test_r, ridge):
    """Mean rotation errors (degrees): the constant guess and the ridge readout, on the held-out and training sets.

    ``train_r``, ``test_r``: (N, 3, 3) true rotations.
    """
    train_y, constant = train_r.reshape(len(train_r), 9), nearest_rotations(train_r.mean(0))[0]
    return {
        "constant_test": float(np.mean(rotation_error(np.repeat(constant[None], len(test_r), 0), test_r))),
        "readout_test": float(np.mean(rotation_error(
            nearest_rotations(ridge_readout(train_x, train_y, test_x, ridge)), test_r))),
        "readout_train": float(np.mean(rotation_error(
            nearest_rotations(ridge_readout(train_x, train_y, train_x, ridge)), train_r))),
    }


def _parser():
    parser = argparse.ArgumentParser(prog="python benchmark.py probe", description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", required=True, metavar="RUN", help="a train.py run folder")
    parser.add_argument("--at", choices=("best", "last", "init"), default="best",
                        help="the run's best checkpoint, its last one, or fresh random weights (default best)")
    parser.add_argument("--ridge", type=float, default=10.0, help="ridge penalty on standardised features (10)")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    return parser


def _features(model, generator, image_size):
    """(features (N, levels x width), rotations (N, 3, 3)) of the first object of every image with one."""
    import keras
    from scipy.spatial.transform import Rotation

    node = model.get_layer("rotation_net")._inbound_nodes[0]
    pyramid = node.input_tensors[0] if isinstance(node.input_tensors[0], (list, tuple)) else node.input_tensors
    features = keras.Model(model.inputs, list(pyramid))
    images, cameras, centres, rotations = [], [], [], []
    for index in range(generator.size()):
        inputs, _, annotations = generator.compute_inputs_targets([index], debug=True)
        if len(annotations[0]["bboxes"]) == 0:
            continue
        x0, y0, x1, y1 = annotations[0]["bboxes"][0]
        centres.append(((x0 + x1) / 2.0, (y0 + y1) / 2.0))
        images.append(inputs[0][0])
        cameras.append(inputs[1][0])
        rotations.append(Rotation.from_rotvec(annotations[0]["rotations"][0][:3]).as_matrix())
    levels = features.predict([np.stack(images), np.stack(cameras)], batch_size=16, verbose=0)
    vectors = []
    for n, (cx, cy) in enumerate(centres):
        cells = []
        for level in levels:
            stride = image_size / level.shape[1]
            row, column = min(int(cy // stride), level.shape[1] - 1), min(int(cx // stride), level.shape[2] - 1)
            cells.append(level[n, row, column])
        vectors.append(np.concatenate(cells))
    return np.array(vectors), np.array(rotations)


def run(argv=None) -> dict:
    """The figures as a dict; raises ``BadInput`` for bad input."""
    from epose.apps.runs import BadInput
    from epose.core.cli import check_output_file

    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    if not args.ridge > 0:
        raise BadInput(f"--ridge must be > 0, got {args.ridge}")
    if args.json is not None:
        check_output_file(args.json, "--json", "probe.json")

    import keras

    from epose.apps.runs import load_run_model
    from epose.apps.training.cli import parse_args
    from generators import registry

    train_args = parse_args(["--resume", args.weights])
    registry.resolve_dataset_path(train_args)
    keras.utils.set_random_seed(int(train_args.seed))
    model = load_run_model(args.weights, weights=None if args.at == "init" else args.at)
    options = dict(phi=train_args.phi, image_size=train_args.image_size, batch_size=1,
                   points=train_args.loss_points, num_points=train_args.num_loss_points,
                   scale_targets=train_args.scale_subnet, seed=int(train_args.seed))
    splits = {}
    for split in ("train", "test"):
        generator = registry.create_generator(train_args, split, shuffle=False, use_6dof_augmentation=False,
                                              use_color_augmentation=False, **options)
        splits[split] = _features(model, generator, train_args.image_size)
    (train_x, train_r), (test_x, test_r) = splits["train"], splits["test"]
    figures = readout_errors(train_x, train_r, test_x, test_r, args.ridge)
    return {"weights": str(args.weights), "at": args.at, "ridge": args.ridge, "train_images": len(train_x),
            "test_images": len(test_x), "feature_size": int(train_x.shape[1]),
            "rotation_error_deg": figures, "json": args.json}


def main(argv=None):
    """Prints the figures and writes the JSON; returns 0 (bad input raises ``BadInput``: exit 2 in benchmark.py)."""
    from epose.core.files import write_atomically

    results = run(argv)
    errors = results["rotation_error_deg"]
    print(f"{results['weights']} ({results['at']}): {results['feature_size']} features at the object's centre, "
          f"ridge {results['ridge']:g}, {results['train_images']} training / {results['test_images']} held-out images")
    print(f"rotation error (deg): constant guess {errors['constant_test']:.1f} held out; linear readout "
          f"{errors['readout_test']:.1f} held out, {errors['readout_train']:.1f} on the training images")
    path = results.pop("json")
    if path is not None:
        write_atomically(path, json.dumps(results, indent=2))
        print(f"Written to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
