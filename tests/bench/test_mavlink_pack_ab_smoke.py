"""Smoke run of ``python -m tools.bench.mavlink_pack_ab`` (pymavlink's pack against the fast packer), so it
never rots: two tiny blocks each way."""

from __future__ import annotations

import io
import re

from tools.bench import mavlink_pack_ab


def test_mavlink_pack_ab_prints_both_ways_and_their_ratios() -> None:
    out = io.StringIO()
    argv = ["--profile", "actuator_target", "--profile", "rc_override", "--blocks", "2", "--block", "20"]
    assert mavlink_pack_ab.main(argv, stdout=out) == 0
    text = out.getvalue()
    assert text.startswith("leader MotorPwmCommand, signed: 2 blocks x 20 commands"), text
    for profile in ("actuator_target", "rc_override"):
        for what in ("command", "pack"):
            for name in ("pymavlink", "fast", "fast / pymavlink"):
                line = rf"{profile} {what} {re.escape(name)}: +median +\d+\.\d+ +p99 +\d+\.\d+"
                assert re.search(line, text), (line, text)
