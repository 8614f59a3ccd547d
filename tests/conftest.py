"""Shared test fixtures: quiet TensorFlow, the reference fixtures folder."""

import os
import pathlib

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import pytest  # noqa: E402

PROJECT_ROOT = pathlib.Path(__file__).resolve().parents[1]


def reference_dir() -> pathlib.Path:
    """The original implementations' outputs: $EPOSE_REFERENCE_DIR or ../shared/fixtures/reference."""
    env = os.environ.get("EPOSE_REFERENCE_DIR")
    return pathlib.Path(env) if env else PROJECT_ROOT.parent / "shared" / "fixtures" / "reference"


@pytest.fixture
def reference_fixture():
    """Returns a loader ``name -> folder`` that skips when the fixture is absent."""

    def load(name):
        folder = reference_dir() / name
        if not (folder / "weights.h5").is_file() or not (folder / "reference.npz").is_file():
            pytest.skip(f"reference fixture {folder} is absent (set EPOSE_REFERENCE_DIR to its parent)")
        return folder

    return load
