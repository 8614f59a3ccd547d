"""benchmarks.timing: interleaved timing calls each callable as often as it says."""

from benchmarks.timing import time_interleaved


def _counter():
    calls = []
    return calls, lambda: calls.append(1)


def test_interleaved_in_blocks_times_runs_calls_after_an_untimed_one_per_turn():
    a_calls, a = _counter()
    b_calls, b = _counter()
    stats = time_interleaved({"a": a, "b": b}, runs=12, warmup=2, block=5)
    assert stats["a"]["runs"] == stats["b"]["runs"] == 12
    # 2 warm-up calls, 3 turns (5 + 5 + 2 timed calls), each after one untimed call
    assert len(a_calls) == len(b_calls) == 2 + 12 + 3
    assert 0 <= stats["a"]["min"] <= stats["a"]["median"] <= stats["a"]["max"]


def test_interleaved_one_by_one_has_no_untimed_calls():
    calls, fn = _counter()
    time_interleaved({"fn": fn}, runs=7, warmup=1)
    assert len(calls) == 8
