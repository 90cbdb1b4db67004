"""The operator's ``rejoin``: a removed robot taken back into the team once its cause is gone, and
refused, with the reason, while it is not."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ground_station.config import load_config
from ground_station.control_channel import OperatorCommand
from ground_station.messages import ArmAck
from ground_station.replay import replay
from ground_station.runner import ExperimentRunner

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"
FAST = ["outputs.figures=false", "outputs.report=false"]
# f2's radio is silent from 25 s to 30 s: removed for link loss at ≈ 29.5 s (4.5 s without a word)
OUTAGE = ["simulation.link_outages=[{vehicle: f2, start_s: 25.0, end_s: 30.0}]"]


def _runner(
    tmp_path: Path, name: str, overrides: list[str], schedule: dict[float, OperatorCommand]
) -> ExperimentRunner:
    runner = ExperimentRunner(load_config(EXP / name, [*FAST, *overrides]), tmp_path)
    pending = dict(sorted(schedule.items()))

    def progress(t: float, _d: float) -> None:  # the operator's commands, as `ctl` would send them
        for at in [a for a in pending if a <= t]:
            runner.operator_queue.append(pending.pop(at))

    runner.progress = progress
    return runner


def _events(summary: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [e for e in summary["events"] if e["type"] == kind]


@pytest.mark.parametrize("codec", ["wire", "mavlink", "can"])
def test_a_robot_whose_link_came_back_rejoins_the_team(tmp_path: Path, codec: str) -> None:
    """Over each protocol's bytes (the loopback medium carries the real codecs): the stop, the arm
    request that lifts it (MAVLink ``COMPONENT_ARM_DISARM`` and its ``COMMAND_ACK``, CAN ``FTCC_Arm``)."""
    schedule = {27.0: OperatorCommand("rejoin", ("f2",)), 33.0: OperatorCommand("rejoin", ("f2",))}
    link = f"vehicles.f2.transport=loopback://f2?codec={codec}"
    runner = _runner(tmp_path / "run", "paper_lost_heartbeat.yaml", [*OUTAGE, link], schedule)
    summary = runner.run()
    (refused,) = _events(summary, "rejoin_refused")  # at 27 s it was still in the team
    assert refused["vehicle"] == "f2" and refused["reason"] == "not removed (it is nominal)"
    removal, back = [e for e in _events(summary, "decision") if e["decision"] in ("reassign", "rejoin")]
    assert removal["removed"] == {"f2": "link_loss"}
    assert removal["slot_map"] == {"f1": {"distance_m": 0.75, "angle_deg": 90.0}}
    (asked,) = _events(summary, "rejoin_requested")
    assert 33.0 <= asked["t_s"] < 33.3
    # armed again (its latched stop lifted) and taken back within a few control ticks
    assert back["decision"] == "rejoin" and back["vehicle"] == "f2" and 0 < back["t_s"] - asked["t_s"] < 0.1
    assert back["slot_map"] == {
        "f1": {"distance_m": 0.75, "angle_deg": 120.0},
        "f2": {"distance_m": 0.75, "angle_deg": 240.0},
    }
    assert summary["vehicles"]["f2"]["status"] == "active" and runner.stop_sent["f2"] == "exit"
    # it drove back into its slot: the last window's formation as before the outage
    f2 = summary["formation"]["f2"]
    assert f2["max_error_m_last_window"] < 0.05, f2
    t = np.asarray(runner.series.t)
    pos = np.asarray(runner.series.pos["f2"])
    assert np.linalg.norm(pos[-1, :2] - pos[t < back["t_s"]][-1, :2]) > 0.2  # it moved after the rejoin
    # the recorded arm answer gives the replay the same rejoin, at the same tick
    result = replay(tmp_path / "run")
    assert result["identical"], result["first_differences"]


def test_rejoin_is_refused_while_the_cause_is_still_there(tmp_path: Path) -> None:
    # a severe fault: its FDD still reports it
    s1 = _runner(tmp_path / "a", "paper_case1_severe.yaml", ["duration_s=30", "outputs.mcap=false"],
                 {28.0: OperatorCommand("rejoin", ("f2",))}).run()  # fmt: skip
    (r,) = _events(s1, "rejoin_refused")
    assert re.fullmatch(r"its last FDD report says γ = 0\.(8[5-9]|9\d) \(healthy is ≤ 0\.1\)", r["reason"]), r
    # outside the geofence (the runaway stopped at the fence)
    s2 = _runner(tmp_path / "b", "paper_geofence_runaway.yaml", ["duration_s=22", "outputs.mcap=false"],
                 {20.0: OperatorCommand("rejoin", ("f1",)), 21.0: OperatorCommand("rejoin", ("leader",)),
                  21.5: OperatorCommand("rejoin", ())}).run()  # fmt: skip
    reasons = [(e.get("vehicle"), e["reason"]) for e in _events(s2, "rejoin_refused")]
    assert reasons[0][0] == "f1" and reasons[0][1].startswith("it is outside the geofence (y = 2.00")
    assert reasons[1:] == [("leader", "not a follower"), ("", "expected VEHICLE, got []")]
    assert s2["vehicles"]["f1"]["status"] == "removed"


def test_a_vehicle_that_does_not_answer_stays_out(tmp_path: Path) -> None:
    runner = _runner(tmp_path, "paper_lost_heartbeat.yaml", [*OUTAGE, "duration_s=38", "outputs.mcap=false"],
                     {33.0: OperatorCommand("rejoin", ("f2",))})  # fmt: skip
    assert runner.world is not None
    for s, port, _ob in runner.world._vehicle_ends:  # f2's end obeys, but never answers an arm request
        if s.name == "f2":
            orig = port.send
            port.send = lambda msg, orig=orig: None if isinstance(msg, ArmAck) else orig(msg)  # type: ignore[method-assign]
    summary = runner.run()
    (failed,) = _events(summary, "rejoin_failed")
    assert failed["reason"] == "no answer within 3 s" and 3.0 < failed["t_s"] - 33.0 < 3.4
    assert not [e for e in _events(summary, "decision") if e["decision"] == "rejoin"]
    assert summary["vehicles"]["f2"]["status"] == "removed" and runner.stop_sent["f2"] == "link_loss"
