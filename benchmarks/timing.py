"""Small timing helpers shared by the benchmarks."""

from __future__ import annotations

import statistics
import time


def time_calls(fn, runs=15, warmup=3):
    """Calls ``fn`` ``warmup`` times, then ``runs`` times; returns seconds per call.

    Returns:
        dict with ``median``, ``min``, ``max`` (seconds) and ``runs``.
    """
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples), "runs": runs}


def format_row(name, stats, baseline=None):
    """One line: name, median/min/max in ms and the ratio of medians to ``baseline``."""
    ratio = f"{stats['median'] / baseline['median']:6.2f}x" if baseline else "   base"
    return (f"{name:<44} median {stats['median'] * 1e3:8.1f} ms  min {stats['min'] * 1e3:8.1f}  "
            f"max {stats['max'] * 1e3:8.1f}  {ratio}")


def time_interleaved(fns, runs=15, warmup=3, block=1):
    """Times several callables in turn, ``block`` calls of each per round.

    On a shared, noisy machine every callable then sees the same load, so
    ratios of medians are fair even when absolute times drift. With
    ``block > 1`` each callable's turn starts with one untimed call, so no
    timed call overlaps the tail of another runtime's threads (ONNX
    Runtime's spinning workers keep a core busy for about 20 ms after a run,
    which slowed a following TensorFlow call by 20%), and each is timed in
    its steady state, as in a camera loop.

    Args:
        fns: dict name -> callable.
        runs: timed calls of each callable in all.
        block: consecutive timed calls of one callable per round.
    Returns:
        dict name -> ``{"median", "min", "max", "runs"}`` (seconds).
    """
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    samples = {name: [] for name in fns}
    while min(len(s) for s in samples.values()) < runs:
        for name, fn in fns.items():
            if block > 1:
                fn()
            for _ in range(min(block, runs - len(samples[name]))):
                start = time.perf_counter()
                fn()
                samples[name].append(time.perf_counter() - start)
    return {name: {"median": statistics.median(s), "min": min(s), "max": max(s), "runs": runs}
            for name, s in samples.items()}
