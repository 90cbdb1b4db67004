"""Smoke run of the MAVLink carriers probe (tools/bench/mavlink_links.py): every carrier completes its trips."""

from __future__ import annotations

from tools.bench import mavlink_links


def test_every_carrier_completes_its_round_trips() -> None:
    cs = mavlink_links.run(trips=8, blocks=2)
    assert [c.label for c in cs] == ["UDP", "UDP signed", "TCP", "serial (pty)"]
    for c in cs:
        assert len(c.trips_us) == 8 and c.lost == 0, c.label
        assert c.ground.stats.decode_errors == 0 and c.vehicle.stats.decode_errors == 0
    assert "median vs UDP" in mavlink_links.render(cs, "cmd")
