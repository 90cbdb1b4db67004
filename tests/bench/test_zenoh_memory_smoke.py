"""Smoke run of the zenoh memory probe (tools/bench/zenoh_memory.py): it runs and samples memory."""

from __future__ import annotations

import math

import pytest

from tools.bench import zenoh_memory


@pytest.mark.network
def test_probe_runs_and_samples_memory() -> None:
    samples = zenoh_memory.run(duration_s=1.5, port=17993, every_s=0.5)
    assert len(samples) >= 3
    assert all(math.isfinite(m) and m > 1.0 for _, m in samples)
    assert [t for t, _ in samples] == sorted(t for t, _ in samples)
