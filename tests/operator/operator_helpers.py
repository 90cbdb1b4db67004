"""Shared bits of the operator-experience tests (run fixtures live in conftest.py)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
CASE1 = REPO / "config" / "experiments" / "paper_case1_severe.yaml"
SHORT_RUN = ["duration_s=8", "simulation.faults[0].t_s=3"]
"""Paper Case 1 cut to 8 s, f2's severe fault moved from 25 s to 3 s (a reassign at ≈ 3.8 s)."""


@dataclass
class ShortRun:
    run_dir: Path
    summary: dict[str, Any]
    tick_ms: list[float]
