"""The printout of a side-by-side (A/B) benchmark of whole runs: both variants' times and medians."""

from __future__ import annotations

import statistics
from typing import TextIO


def print_ab(out: TextIO, title: str, a: tuple[str, list[float]], b: tuple[str, list[float]]) -> tuple[float, float]:
    """Print ``title`` and one line a variant (label, each run's time [s], median); return the medians."""
    width = max(len(a[0]), len(b[0])) + 1
    print(title, file=out)
    medians = []
    for label, xs in (a, b):
        m = statistics.median(xs)
        medians.append(m)
        print(f"  {label + ':':<{width}} {' '.join(f'{x:.3f}' for x in xs)}  median {m:.3f}", file=out)
    return medians[0], medians[1]
