"""Side-by-side (A/B) benchmarks of whole runs: both variants run alternately, then their times and medians."""

from __future__ import annotations

import statistics
from collections.abc import Callable
from typing import TextIO

Variant = tuple[str, Callable[[int], float]]
"""A label and a function running repetition ``i`` of that variant, returning its time [s]."""


def run_ab(out: TextIO, title: str, repeat: int, a: Variant, b: Variant) -> tuple[float, float]:
    """Run ``a`` and ``b`` ``repeat`` times each, alternating (so that load changes hit both alike);
    print ``title`` and one line a variant (each run's time, the median); return the two medians."""
    times: tuple[list[float], list[float]] = ([], [])
    for i in range(repeat):
        times[0].append(a[1](i))
        times[1].append(b[1](i))
    width = max(len(a[0]), len(b[0])) + 1
    print(f"{title}, {repeat} runs each (loop wall time [s]):", file=out)
    for (label, _), xs in zip((a, b), times, strict=True):
        runs = " ".join(f"{x:.3f}" for x in xs)
        print(f"  {label + ':':<{width}} {runs}  median {statistics.median(xs):.3f}", file=out)
    return statistics.median(times[0]), statistics.median(times[1])
