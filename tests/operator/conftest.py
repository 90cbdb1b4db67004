"""Operator-experience tests: one short real lockstep run (paper Case 1, fault moved to t = 3 s), shared."""

from __future__ import annotations

import pytest
from operator_helpers import CASE1, SHORT_RUN, ShortRun

from ground_station.config import load_config
from ground_station.runner import ExperimentRunner


@pytest.fixture(scope="session")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> ShortRun:
    """8 s of paper Case 1 in lockstep with f2's severe fault at 3 s (a reassign decision at ≈ 3.8 s)."""
    run_dir = tmp_path_factory.mktemp("short_run")
    runner = ExperimentRunner(load_config(CASE1, SHORT_RUN), run_dir)
    summary = runner.run()
    return ShortRun(run_dir, summary, list(runner.tick_ms))
