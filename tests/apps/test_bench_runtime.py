"""benchmark.py runtime: its JSON and goal lines from measured rows (no timing here)."""

import json

import pytest

from benchmarks.bench_runtime import goal_lines, kernel_precision, profile_lines, summarize_profile, to_json


def _stats(ms):
    return {"median": ms / 1e3, "min": ms / 1e3, "max": ms / 1e3, "runs": 15}


def test_json_holds_every_row_in_ms_with_its_paired_ratio_and_the_goals():
    results = {"baseline": _stats(80.0), "baseline (end of run)": _stats(82.0), "skipped": [
        ("EfficientPose", "openvino-bf16", "no bf16 on this CPU")]}
    results[("EfficientPose", "onnxruntime", "end to end")] = (_stats(60.0), _stats(80.0))
    results[("EfficientPose", "openvino-f32", "end to end")] = (_stats(50.0), _stats(100.0))
    data = json.loads(json.dumps(to_json(results)))
    assert data["baseline_b0_512_ms"]["median"] == 80.0 and data["skipped"][0][1] == "openvino-bf16"
    rows = {row["runtime"]: row for row in data["rows"]}
    assert rows["onnxruntime"]["ms"]["median"] == 60.0 and rows["onnxruntime"]["ratio_to_b0"] == 0.75
    assert rows["openvino-f32"]["ratio_to_b0"] == 0.5 and rows["openvino-f32"]["paired_b0_ms"]["median"] == 100.0
    assert data["goals"] == goal_lines(results)
    assert any("openvino-f32 end to end 0.50x vs ONNX Runtime's best 0.75x" in line and "(met" in line
               for line in data["goals"])


def test_kernel_precision_reads_the_exec_type():
    assert kernel_precision("brgconv_avx512_1x1_bf16") == "bf16"
    assert kernel_precision("jit_avx512_I8") == "i8"
    assert kernel_precision("ref_f32") == "f32" and kernel_precision("unknown_i32") == "i32"
    assert kernel_precision("undef") == "" and kernel_precision("") == ""


def test_profile_sums_nodes_by_type_and_kernel_and_takes_medians_over_calls():
    conv, concat = ("Convolution", "brgconv_avx512_1x1_bf16"), ("Concat", "ref_f32")
    # Two convolution nodes a call (summed), one concat; the third call is slow (a median ignores it).
    calls = [[(*conv, 0.004), (*conv, 0.006), (*concat, 0.002)],
             [(*conv, 0.005), (*conv, 0.005), (*concat, 0.003)],
             [(*conv, 0.050), (*conv, 0.050), (*concat, 0.002)]]
    summary = summarize_profile(calls)
    assert summary["total_ms"] == pytest.approx(13.0)  # the call totals are 12, 13 and 102 ms
    first, second = summary["ops"]
    assert (first["node_type"], first["exec_type"], first["precision"]) == ("Convolution", *conv[1:], "bf16")
    assert first["ms"] == pytest.approx(10.0) and first["share"] == pytest.approx(10.0 / 13.0, abs=1e-4)
    assert (second["node_type"], second["precision"], second["ms"]) == ("Concat", "f32", pytest.approx(2.0))
    assert summary["by_precision"] == {"bf16": pytest.approx(10.0), "f32": pytest.approx(2.0)}
    lines = profile_lines("EfficientPose", "openvino-bf16", summary)
    assert lines[0].startswith("Profile EfficientPose / openvino-bf16: 13.0 ms") and "bf16 10.0 ms, f32 2.0 ms" in lines[0]
    assert "Convolution (brgconv_avx512_1x1_bf16): 10.00 ms, 76.9 %" in lines[1]
    with pytest.raises(ValueError, match="at least one call"):
        summarize_profile([])


def test_json_carries_the_profiles():
    summary = summarize_profile([[("Convolution", "jit_avx512_I8", 0.001)]])
    results = {"baseline": _stats(80.0), "baseline (end of run)": _stats(80.0), "skipped": [],
               "profiles": [("EfficientPose", "openvino-int8", summary)]}
    data = json.loads(json.dumps(to_json(results)))
    assert data["profiles"] == [{"variant": "EfficientPose", "runtime": "openvino-int8", **summary}]
    assert to_json({**results, "profiles": []})["profiles"] == []
