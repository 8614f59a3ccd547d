"""benchmark.py runtime: its JSON and goal lines from measured rows (no timing here)."""

import json

from benchmarks.bench_runtime import goal_lines, to_json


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
