"""benchmark.py headfit: a fresh rotation head trained on frozen features, on made-up features."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from benchmarks.bench_headfit import FrozenSet, fit_head, head_rotations
from benchmarks.bench_probe import head_errors
from efficientpose.heads import Head
from efficientpose.losses import TransformationLoss, transformation_target_layout
from epose.core.geometry import cube_corners

SHAPES = [(4, 4), (2, 2), (1, 1), (1, 1), (1, 1)]
CHANNELS = 8


def _frozen(rng, count, informative=True):
    """Images whose features hold their rotation (axis-angle in channels 0-2 of every cell) or noise only.

    One positive anchor an image, the first (P3's top-left cell); one anchor a cell.
    """
    rotvecs = Rotation.random(count, random_state=int(rng.integers(1 << 30))).as_rotvec() * 0.5
    levels = []
    for height, width in SHAPES:
        level = rng.normal(0.0, 0.1, size=(count, height, width, CHANNELS))
        if informative:
            level[..., :3] += rotvecs[:, None, None, :]
        levels.append(level.astype(np.float16))
    anchors = sum(height * width for height, width in SHAPES)
    layout = transformation_target_layout(False)
    rows = np.zeros((count, 1, 9), np.float32)
    rows[:, 0, layout["rotation"]] = rotvecs / np.pi
    rows[:, 0, layout["translation"]] = [0.0, 0.0, 600.0]
    rows[:, 0, -1] = 1.0
    return FrozenSet(levels, [np.array([0])] * count, list(rows), Rotation.from_rotvec(rotvecs).as_matrix(),
                     np.full((count, 3, 3), np.nan), anchors, 9)


def _fit(train, test, steps=150):
    import keras

    keras.utils.set_random_seed(0)
    head = Head("rotation", width=CHANNELS, depth=2, outputs=[["", 6]], num_anchors=1, iteration_steps=1,
                norm="group", gn_groups=2)
    loss = TransformationLoss(cube_corners([100.0, 80.0, 60.0])[None], num_rotation_parameters=6)
    curve = fit_head(head, loss, [transformation_target_layout(False)["translation"]], train, test, 6,
                     steps=steps, batch=8, lr=1e-2, every=50, seed=0)
    return head, curve


def test_the_batch_puts_each_image_rows_at_its_positive_anchors_and_leaves_the_rest_out():
    frozen = _frozen(np.random.default_rng(0), 4)
    frozen.positives[2] = np.array([3, 5])
    frozen.rows[2] = np.repeat(frozen.rows[2], 2, axis=0)
    levels, targets = frozen.batch(np.array([2, 0]))
    assert [level.shape for level in levels] == [(2, h, w, CHANNELS) for h, w in SHAPES]
    assert levels[0].dtype == np.float32 and targets.shape == (2, frozen.anchors, 9)
    assert list(np.flatnonzero(targets[0, :, -1] == 1)) == [3, 5] and list(np.flatnonzero(targets[1, :, -1])) == [0]
    np.testing.assert_array_equal(targets[0, 3], frozen.rows[2][0])


def test_a_fresh_head_learns_a_rotation_its_inputs_hold_and_not_one_they_do_not():
    rng = np.random.default_rng(1)
    held_out = _frozen(rng, 16)
    head, curve = _fit(_frozen(rng, 64), held_out)
    steps, _, train, test = zip(*curve)
    assert steps == (0, 50, 100, 150)
    assert test[0] > 30.0 and test[-1] < 0.5 * test[0] and train[-1] < 0.5 * train[0]
    # The curve's last figure is the head as it ends: proper rotations, scored against the truth.
    predicted = head_rotations(head, held_out, 6)
    assert predicted.shape == (16, 3, 3)
    np.testing.assert_allclose(predicted @ np.transpose(predicted, (0, 2, 1)), np.broadcast_to(np.eye(3), (16, 3, 3)),
                               atol=1e-5)
    assert head_errors(predicted, held_out.rotations)[0] == pytest.approx(test[-1])
    # Features of noise alone: the head cannot do better than a constant on held-out images.
    _, blind = _fit(_frozen(rng, 64, informative=False), _frozen(rng, 16, informative=False))
    assert blind[-1][3] > test[-1] + 10.0


@pytest.mark.parametrize("argv, message", [
    (["--weights", "RUN", "--steps", "0"], "--steps must be >= 1"),
    (["--weights", "RUN", "--lr", "nan"], "--lr must be a finite number > 0"),
])
def test_bad_options_are_refused_before_the_run_is_read(argv, message):
    from benchmarks.bench_headfit import run
    from epose.apps.runs import BadInput

    with pytest.raises(BadInput, match=message):
        run(argv)
