"""StepDataset: the endless seeded stream of batches, whole or cut into one slice per replica."""

import numpy as np
import pytest

from tests._linemod_fixture import make_linemod
from generators.keras_dataset import StepDataset
from generators.linemod import LinemodGenerator


@pytest.fixture(scope="module")
def generator(tmp_path_factory):
    root = tmp_path_factory.mktemp("linemod")
    make_linemod(str(root), object_ids=(1,), num_images=8, seed=0)
    return LinemodGenerator(str(root), 1, batch_size=4, image_size=128, seed=3, shuffle=True)


def _same(first, second):
    (inputs_a, targets_a), (inputs_b, targets_b) = first, second
    for a, b in zip(inputs_a, inputs_b, strict=True):
        np.testing.assert_array_equal(a, b)
    assert targets_a.keys() == targets_b.keys()
    for key in targets_a:
        np.testing.assert_array_equal(targets_a[key], targets_b[key])


def test_keras_batches_are_global_batches_of_the_stream_counted_from_the_start_epoch(generator):
    stream = StepDataset(generator, steps=3, epoch=2)
    # Keras epoch 2, batch 1 is global batch 2 * 3 + 1 of the stream.
    _same(stream[1], StepDataset(generator, steps=3).batch(7))


def test_the_slices_of_a_batch_are_its_images_in_order(generator):
    stream = StepDataset(generator, steps=3)
    (images, camera), _ = stream.batch(5)
    slices = [stream.batch(5, part, 2) for part in range(2)]
    assert all(piece[0][0].shape[0] == 2 for piece in slices)
    # Without augmentation a slice holds exactly its share of the whole batch.
    np.testing.assert_array_equal(np.concatenate([piece[0][0] for piece in slices]), images)
    np.testing.assert_array_equal(np.concatenate([piece[0][1] for piece in slices]), camera)


def test_a_slice_count_that_does_not_divide_the_batch_is_refused(generator):
    stream = StepDataset(generator, steps=3)
    with pytest.raises(ValueError, match="multiple of the number of replicas"):
        stream.batch(0, 0, 3)
    with pytest.raises(ValueError, match=r"part must be one of 0\.\.1, got 2"):
        stream.batch(0, 2, 2)
