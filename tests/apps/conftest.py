"""Fixtures of the export tests (every format): one tiny model and its inputs per module."""

import pytest

from tests._inference_fixture import tiny_inputs, tiny_model


@pytest.fixture(scope="module")
def model():
    """A tiny EfficientPose (``tests._inference_fixture.tiny_model``) whose filter keeps scores above 0.3."""
    return tiny_model(score_threshold=0.3)


@pytest.fixture(scope="module")
def inputs():
    """Three (image, camera) input pairs of the tiny model."""
    return tiny_inputs(3)
