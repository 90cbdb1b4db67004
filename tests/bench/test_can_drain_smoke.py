"""Smoke run of the CAN drain probe (tools/bench/can_drain.py): both variants run and decode everything."""

from __future__ import annotations

from tools.bench import can_drain


def test_probe_runs_both_variants_and_every_frame_arrives() -> None:
    sides = can_drain.run(ticks=8, blocks=2)
    for side in sides:
        n = len(side.poll_us)
        assert n == 8 * len(can_drain.NAMES) and len(side.receive_us) == n
        assert side.reports == n and side.commands == n  # one report per link and tick, one command per vehicle
        assert min(side.poll_us) > 0
    assert "Ratios" in can_drain.render(sides, "cmd")
