"""Operator commands in the loop (lockstep; the same queue the terminal keys and `ctl` feed)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ground_station.config import load_config
from ground_station.control_channel import OperatorCommand
from ground_station.runner import ExperimentRunner

CASE1 = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_case1_severe.yaml"
FAST = ["outputs.figures=false", "outputs.mcap=false", "outputs.report=false", "simulation.faults=[]"]


def runner_with(tmp_path: Path, schedule: dict[float, OperatorCommand], duration: float) -> ExperimentRunner:
    runner = ExperimentRunner(load_config(CASE1, [*FAST, f"duration_s={duration}"]), tmp_path)
    pending = dict(sorted(schedule.items()))

    def progress(t: float, _d: float) -> None:
        for at in [a for a in pending if a <= t]:
            runner.operator_queue.append(pending.pop(at))

    runner.progress = progress
    return runner


def test_pause_freezes_the_mission_and_resume_continues(tmp_path: Path) -> None:
    r = runner_with(tmp_path, {12.0: OperatorCommand("pause"), 17.0: OperatorCommand("resume")}, 22.0)
    summary = r.run()
    cmds = [e["cmd"] for e in summary["events"] if e["type"] == "operator_command"]
    assert cmds == ["pause", "resume"]
    assert r.coord.mission_time() == pytest.approx(22.0 - 5.0, abs=0.15)
    t = r.series.t
    i0, i1 = next(i for i, x in enumerate(t) if x > 14.0), next(i for i, x in enumerate(t) if x > 16.5)
    held = r.series.pos["leader"][i0:i1]  # the leader held its place while paused (after the stop)
    assert max(abs(p[0] - held[0][0]) + abs(p[1] - held[0][1]) for p in held) < 0.03
    assert max(r.series.speed["leader"][-50:]) > 0.05  # and moves again after resume


def test_injected_fault_is_handled_like_a_scheduled_one(tmp_path: Path) -> None:
    r = runner_with(tmp_path, {10.0: OperatorCommand("inject", ("f2", "0,0.9"))}, 16.0)
    summary = r.run()
    assert [e["type"] for e in summary["events"] if e["type"] == "fault_injected"] == ["fault_injected"]
    (d,) = [e for e in summary["events"] if e.get("decision") == "reassign"]
    assert d["removed"] == {"f2": "fault"} and 10.0 < d["t_s"] < 12.0
    bad = runner_with(tmp_path / "b", {10.0: OperatorCommand("inject", ("f2", "0.5"))}, 11.0).run()
    assert [e["reason"] for e in bad["events"] if e["type"] == "inject_refused"] == ["2 values in [0, 1] needed"]


def test_land_brings_the_leader_down_and_ends_the_run(tmp_path: Path) -> None:
    r = runner_with(tmp_path, {12.0: OperatorCommand("land")}, 40.0)
    summary = r.run()
    assert not [e for e in summary["events"] if e["type"] == "abort"]  # the operator's landing: a normal end
    (landed,) = [e for e in summary["events"] if e["type"] == "landed"]
    assert landed["message"] == "landed on operator request" and landed["level"] == 2
    assert 12.0 + 1.0 / 0.3 <= landed["t_s"] < 22.0  # 1 m at 0.3 m/s, then down
    assert summary["vehicles"]["leader"]["final_pose"]["z_m"] < 0.05
    assert set(r.stop_sent.values()) == {"operator"}


def test_estop_stops_everything_at_once(tmp_path: Path) -> None:
    r = runner_with(tmp_path, {9.0: OperatorCommand("estop")}, 30.0)
    summary = r.run()
    (abort,) = [e for e in summary["events"] if e["type"] == "abort"]
    assert abort["message"] == "operator e-stop" and abort["t_s"] < 9.3
    assert set(r.stop_sent.values()) == {"estop"} and set(r.stop_sent) == {"leader", "f1", "f2"}
