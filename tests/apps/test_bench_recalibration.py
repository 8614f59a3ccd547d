"""benchmark.py recalibration: the settings it takes, the weight a moving average gives, the spread it reports."""

import math

import numpy as np
import pytest

from benchmarks.bench_recalibration import FIGURES, effective_batches, run, settings_of, spread
from epose.apps.runs import BadInput


def test_a_moving_average_rests_on_about_one_plus_m_over_one_minus_m_batches():
    # The training callback's 20 batches at 0.8 weigh as about 9 equal ones, not 20.
    assert effective_batches(20, 0.8) == pytest.approx(8.8, abs=0.05)
    assert effective_batches(20, 0.8) < effective_batches(200, 0.8) == pytest.approx(1.8 / 0.2, rel=1e-6)
    assert effective_batches(100, 0.98) == pytest.approx(75.8, abs=0.2)
    # Momentum 0: the last batch alone; a plain mean over N batches would be N.
    assert effective_batches(50, 0.0) == pytest.approx(1.0)


def test_settings_are_read_as_batches_and_momentum_and_bad_ones_are_named():
    assert settings_of([("20", "0.8"), ("100", "0.98")]) == [(20, 0.8), (100, 0.98)]
    for bad, said in ((("ten", "0.8"), "give an integer number of batches"), (("0", "0.8"), "batches must be >= 1"),
                      (("20", "1"), "momentum in [0, 1)")):
        with pytest.raises(BadInput, match=f"--setting {bad[0]} {bad[1]}: .*{said[:12]}"):
            settings_of([bad])


def test_spread_gives_mean_std_and_range_per_figure_leaving_undefined_values_out():
    rows = [dict.fromkeys(FIGURES, value) for value in (0.01, 0.03, 0.02)]
    rows[1]["mean_rotation_error"] = math.nan
    summary = spread(rows)
    assert summary["ADD(-S)"] == pytest.approx({"mean": 0.02, "std": np.std([0.01, 0.03, 0.02]), "min": 0.01,
                                                "max": 0.03})
    assert summary["mean_rotation_error"]["max"] == pytest.approx(0.02)
    assert spread([dict.fromkeys(FIGURES, math.nan)])["mAP"] is None


def test_bad_options_are_refused_before_any_model_is_built(tmp_path):
    with pytest.raises(BadInput, match="--repeats must be >= 1"):
        run(["--weights", str(tmp_path), "--repeats", "0"])
    with pytest.raises(BadInput, match="--at init: a model of random weights"):
        run(["--weights", str(tmp_path), "--at", "init"])
    with pytest.raises(BadInput, match=f"--weights {tmp_path}"):
        run(["--weights", str(tmp_path)])
