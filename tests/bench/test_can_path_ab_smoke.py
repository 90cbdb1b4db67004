"""Smoke run of ``python -m tools.bench.can_path_ab`` (direct CAN paths against python-can's), so it never rots."""

from __future__ import annotations

import pytest

from drivers.can_bus import SocketcandClient
from drivers.can_link import CanLog
from tools.bench import can_path_ab


@pytest.mark.network
def test_both_variants_carry_every_frame_and_the_class_is_put_back() -> None:
    direct = (SocketcandClient.__dict__["send_frame"], SocketcandClient.__dict__["take_frames"], CanLog.write_frame)
    sides = can_path_ab.run(ticks=8, blocks=2)
    assert len(sides) == 3
    for side in sides:
        n = len(side.poll_us)
        assert n == 8 and len(side.send_us) == n  # per tick: the three links' polls, their sends
        assert side.reports == side.commands == 3 * n  # every fault report and every command got through
    assert "Ratios" in can_path_ab.render(sides, "cmd")
    restored = (SocketcandClient.__dict__["send_frame"], SocketcandClient.__dict__["take_frames"], CanLog.write_frame)
    assert restored == direct
