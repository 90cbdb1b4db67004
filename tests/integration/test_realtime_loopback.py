"""Real-time loopback (HIL rehearsal): the fleet in its own process, real MAVLink/CAN/Zenoh/NatNet on 127.0.0.1."""

from __future__ import annotations

import os
from pathlib import Path

import can
import pytest

from ground_station.cli import main

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


@pytest.mark.slow
@pytest.mark.network
def test_paper_case1_in_real_time_over_the_real_protocols(tmp_path: Path) -> None:
    import json

    out = tmp_path / "run"
    rc = main(
        [
            "run",
            str(EXP / "paper_case1_realtime.yaml"),
            "--out",
            str(out),
            "-q",
            "--set",
            "duration_s=16",
            "--set",
            "simulation.faults=[{t_s: 7.0, vehicle: f2, gamma: [0.0, 0.9]}]",
            "--set",
            "outputs.figures=false",
        ]
    )
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "realtime"
    # the severe fault report crossed Zenoh, the decision was taken, the survivor re-assigned
    (d,) = [e for e in s["events"] if e["type"] == "decision"]
    assert d["decision"] == "reassign" and d["removed"] == {"f2": "fault"}
    assert d["slot_map"] == {"f1": {"distance_m": 0.75, "angle_deg": 90.0}}
    assert s["vehicles"]["f2"]["status"] == "removed"
    # every link carried traffic both ways, nothing undecodable
    for name in ("leader", "f1", "f2"):
        link = s["links"][name]
        assert link["sent"] > 100 and link["received"] > 5, (name, link)
        assert link["decode_errors"] == 0
    # mocap came from real NatNet datagrams
    assert s["mocap"]["received"] > 1000 and s["mocap"]["decode_errors"] == 0
    # loop timing was measured, not assumed
    assert s["loop"]["lateness_ms"] is not None and s["loop"]["ticks"] > 1000
    # the UAV flew: altitude reached within 5 cm of 1 m
    assert abs(s["vehicles"]["leader"]["final_pose"]["z_m"] - 1.0) < 0.05
    # raw traffic recorded in standard formats
    assert (out / "mavlink.tlog").stat().st_size > 10_000
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(out / "mavlink.tlog"), dialect="common")
    n = 0
    while tlog.recv_match(blocking=False) is not None:
        n += 1
    assert n > 1000
    frames = list(can.LogReader(str(out / "can.log")))
    assert len(frames) > 100
