"""benchmark.py precision: matching a precision's detections to f32's, by hand."""

import math

import numpy as np

from benchmarks.bench_precision import format_table, match_to_reference


def _outputs(boxes, scores, labels, rotations, translations):
    """Prediction outputs of one image (batch 1), padded with one score -1 entry."""
    pad = lambda values, fill, width: np.concatenate([np.asarray(values, np.float32).reshape(-1, width),
                                                      np.full((1, width), fill, np.float32)])[None]
    return {"boxes": pad(boxes, -1, 4), "scores": pad(scores, -1, 1)[..., 0],
            "labels": pad(labels, -1, 1)[..., 0].astype(np.int32), "rotations": pad(rotations, -1, 3),
            "translations": pad(translations, -1, 3)}


def test_matching_to_f32_by_hand():
    reference = _outputs([[0, 0, 10, 10], [50, 50, 60, 60], [0, 0, 10, 10]], [0.9, 0.8, 0.3], [0, 1, 0],
                         np.zeros((3, 3)), [[0, 0, 1000], [0, 0, 500], [0, 0, 1]])
    # Box 1 overlaps box 0 with IoU 100 / 121 (inclusive pixels) and is rotated by pi/2 about z (axis-angle / pi = 0.5)
    # and moved by (3, 4, 0); the second reference detection (label 1) is found with label 0: no match.
    other = _outputs([[0, 0, 9, 9], [50, 50, 60, 60]], [0.95, 0.7], [0, 0],
                     [[0, 0, 0.5], [0, 0, 0]], [[3, 4, 1000], [0, 0, 500]])
    # The 0.3 reference detection is below the 0.5 threshold: two compared, one matched.
    result = match_to_reference([reference], [other], threshold=0.5)
    assert (result["reference_detections"], result["matched"], result["share"]) == (2, 1, 0.5)
    assert math.isclose(result["mean_translation_difference"], 5.0, rel_tol=1e-6)
    assert math.isclose(result["mean_rotation_difference"], 90.0, rel_tol=1e-6)
    # A detection that overlaps too little (IoU 36 / 206 < 0.5) does not match.
    shifted = _outputs([[5, 5, 15, 15]], [0.9], [0], np.zeros((1, 3)), [[0, 0, 1000]])
    assert match_to_reference([reference], [shifted], threshold=0.5)["matched"] == 0
    assert math.isnan(match_to_reference([reference], [shifted], threshold=0.5)["mean_translation_difference"])


def test_a_box_clipped_to_no_area_matches_its_copy():
    # A detection clipped at the image border to zero width: f32 compared with itself reproduces it.
    # Two of them clipped to the same corner are equal boxes: each still matches its own copy.
    boxes = [[639, 10, 639, 50], [100, 100, 140, 160], [639, 479, 639, 479], [639, 479, 639, 479]]
    outputs = _outputs(boxes, [0.9, 0.8, 0.7, 0.6], [0, 0, 0, 0], np.zeros((4, 3)),
                       [[0, 0, 900], [0, 0, 800], [0, 0, 700], [0, 0, 600]])
    result = match_to_reference([outputs], [outputs], threshold=0.5)
    assert (result["reference_detections"], result["matched"], result["share"]) == (4, 4, 1.0)
    assert result["mean_translation_difference"] == 0.0 and result["mean_rotation_difference"] == 0.0


def test_table_lists_skipped_precisions():
    overall = {"ADD(-S)": 0.5, "mean_translation_error": 12.0, "mean_rotation_error": 3.0}
    match = {"share": 1.0, "mean_translation_difference": 0.0, "mean_rotation_difference": 0.0}
    lines = format_table({"precisions": {"f32": {"overall": overall, "match_f32": match},
                                         "bf16": {"skipped": "no BF16"}}})
    assert lines[1].split()[:4] == ["f32", "0.5000", "12.0000", "3.0000"]
    assert lines[2] == "bf16       skipped: no BF16"


def test_help_shows_this_benchmarks_options_then_evaluates(capsys):
    import pytest

    from benchmarks.bench_precision import main

    with pytest.raises(SystemExit) as exit_:
        main(["-h"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.index("--precisions") < out.index("--int8-ignore") < out.index("evaluate.py's options")
    assert "--max-images" in out.split("evaluate.py's options")[1]
