"""The learning benchmark's pieces that need no training: its plot, its figures, its options."""

import math

import cv2
import pytest

from benchmarks import bench_learning


class _Clock:
    steps, train_s = 120, 90.0
    curve = [[40, 0.0, 0.5], [80, 0.05, 1.0], [120, 0.125, 1.5]]


def test_figures_take_the_last_evaluation_and_drop_undefined_values():
    logs = {"ADD(-S)": 0.125, "ADD": 0.125, "ADD-S": 0.5, "mAP": 0.75, "mean_translation_error": 31.5,
            "mean_rotation_error": math.nan}
    figures = bench_learning._figures(logs, _Clock(), minutes=2.0)
    assert figures["ADD(-S)"] == 0.125 and figures["ADD-S"] == 0.5 and figures["translation_error_mm"] == 31.5
    assert figures["rotation_error_deg"] is None  # NaN (no detection) is not a figure
    assert figures["curve"] == [[40, 0.0], [80, 0.05], [120, 0.125]] and figures["minutes"] == 1.5
    assert figures["steps"] == 120 and figures["budget_minutes"] == 2.0


def test_plot_writes_a_real_png_of_the_curves(tmp_path):
    figures = bench_learning._figures({"ADD(-S)": 0.125}, _Clock(), minutes=2.0)
    path = tmp_path / "learning.png"
    bench_learning.plot({"base": figures, "cube": dict(figures, curve=[[40, 0.25]])}, path)
    image = cv2.imread(str(path))
    assert image is not None and image.shape == (400, 700, 3)
    assert len({tuple(pixel) for pixel in image.reshape(-1, 3)[::97]}) > 3  # not a blank canvas


def test_options_default_to_the_base_variant_and_refuse_a_zero_budget(capsys):
    args = bench_learning.parse_args([])
    assert args.minutes == 30.0 and args.variant is None and not args.full
    assert bench_learning.parse_args(["--variant", "cube", "--variant", "scale"]).variant == ["cube", "scale"]
    with pytest.raises(SystemExit):
        bench_learning.parse_args(["--minutes", "0"])
    assert "--minutes must be > 0" in capsys.readouterr().err
