"""The garbage collector's pauses (ground_station.gc_pauses): every collection counted, and their sum,
which the loop reads across a tick to give each of its slowest ticks the collector's share."""

from __future__ import annotations

import gc
from typing import Any

import pytest

from ground_station.gc_pauses import GcWatch


def test_every_collection_is_recorded_and_summed_per_generation() -> None:
    watch = GcWatch()
    watch.start(freeze=False)
    try:
        before = watch.total_ms
        gc.collect(0)
        gc.collect(1)
        gc.collect(2)
    finally:
        watch.stop()
    assert list(watch.generations) == [0, 1, 2]
    assert watch.total_ms - before == pytest.approx(sum(watch.pauses_ms), rel=1e-4)
    assert all(ms > 0 for ms in watch.pauses_ms)
    s = watch.summary()
    assert [s[f"gen{g}"]["collections"] for g in (0, 1, 2)] == [1, 1, 1]
    n = len(watch.pauses_ms)
    gc.collect(0)  # stopped: not counted
    assert len(watch.pauses_ms) == n


def test_freeze_moves_what_is_alive_out_of_reach_until_stopped() -> None:
    alive = [[1.0, 2.0]]  # tracked by the collector, alive when the watch starts
    assert any(o is alive for o in gc.get_objects())
    watch = GcWatch()
    watch.start(freeze=True, collect=False)
    try:
        # frozen: in the permanent generation, which no collection walks (gc.get_objects leaves it out)
        assert not any(o is alive for o in gc.get_objects())
        # the count at the freeze; a frozen object freed since (here or in another thread) leaves the
        # permanent generation, so the count now can only be lower
        assert watch.frozen_objects >= gc.get_freeze_count() > 0
        assert watch.summary()["frozen_objects"] == watch.frozen_objects
    finally:
        watch.stop()
    assert gc.get_freeze_count() == 0
    assert any(o is alive for o in gc.get_objects())


def test_a_runs_slowest_ticks_carry_the_collectors_share_and_the_part_up_to_the_commands(tmp_path: Any) -> None:
    from ground_station.runner import ExperimentRunner
    from tools.bench.teams import team_config

    summary = ExperimentRunner(team_config(2, 2.0, mcap=False), tmp_path).run()
    slow = summary["loop"]["slowest_ticks"]
    assert len(slow) == 10 and slow == sorted(slow, key=lambda t: -t["ms"])
    for t in slow:
        assert 0.0 <= t["gc_ms"] <= t["ms"] and 0.0 < t["to_commands_ms"] <= t["ms"], t
        assert "sys_ms" not in t  # lockstep: no per-thread kernel figures
