"""The geofence in whole lockstep experiments: a robot that drives off is stopped at the fence and
replaced, the leader lands when it leaves the box, a slot beyond the margin is followed to the edge
only. (The config checks refuse a plan that leaves the fence, so the leader's and the slot's cases
are made with a fence put on a validated config, as a changed lab would be.)"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ground_station.config import ExperimentConfig, GeofenceConfig, load_config
from ground_station.runner import ExperimentRunner

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"
FAST = ["outputs.figures=false", "outputs.mcap=false", "outputs.report=false"]


def _run(cfg: ExperimentConfig, out: Path) -> tuple[dict[str, Any], ExperimentRunner]:
    runner = ExperimentRunner(cfg, out)
    return runner.run(), runner


def _events(summary: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [e for e in summary["events"] if e["type"] == kind]


def _fenced(cfg: ExperimentConfig, fence: GeofenceConfig) -> ExperimentConfig:
    return cfg.model_copy(update={"safety": cfg.safety.model_copy(update={"geofence": fence})})


def test_a_robot_driving_off_is_stopped_at_the_fence_and_its_slot_taken(tmp_path: Path) -> None:
    summary, runner = _run(load_config(EXP / "paper_geofence_runaway.yaml", FAST), tmp_path)
    (breach,) = _events(summary, "geofence_breach")
    assert breach["vehicle"] == "f1" and breach["bound"].startswith("y = 2.0") and breach["bound"].endswith("> 2 m")
    assert 15.0 < breach["t_s"] < 20.0  # miswired at 15 s
    (d,) = [e for e in _events(summary, "decision") if e["decision"] == "reassign"]
    assert d["removed"] == {"f1": "geofence"} and d["cause"] == "geofence" and d["t_s"] == breach["t_s"]
    assert d["slot_map"] == {"f2": {"distance_m": 0.75, "angle_deg": 90.0}}
    assert runner.stop_sent["f1"] == "geofence"
    (ack,) = [e for e in _events(summary, "stop_confirmed") if e["vehicle"] == "f1" and e["reason"] == "geofence"]
    assert ack["after_s"] == 0.005
    # stopped where it crossed: within a control period of driving (≤ 0.6 m/s × 20 ms) of the box
    assert 2.0 <= summary["vehicles"]["f1"]["final_pose"]["y_m"] < 2.015
    pos = np.asarray(runner.series.pos["f1"])
    assert pos[:, 1].max() < 2.015
    f2 = summary["formation"]["f2"]
    assert abs(f2["final_distance_m"] - 0.75) < 0.02 and abs(f2["final_angle_deg"] - 90.0) < 2.0
    assert summary["geofence"]["breaches"] == [{"vehicle": "f1", "t_s": breach["t_s"], "bound": breach["bound"]}]
    assert tuple(summary["geofence"]["x_m"]) == (-2.0, 2.0) and summary["geofence"]["margin_m"] == 0.2


def test_without_the_fence_the_same_robot_leaves_the_lab(tmp_path: Path) -> None:
    summary, runner = _run(load_config(EXP / "paper_geofence_runaway.yaml", [*FAST, "safety.geofence=null"]), tmp_path)
    assert not _events(summary, "geofence_breach") and summary["geofence"] is None
    assert runner.stop_sent["f1"] == "exit"  # only the end's stop
    pos = np.asarray(runner.series.pos["f1"])
    assert np.abs(pos[:, :2]).max() > 2.5  # through the wall of a 4 m × 4 m lab


def test_the_leader_leaving_the_fence_lands_and_everything_stops(tmp_path: Path) -> None:
    cfg = load_config(EXP / "paper_case1_severe.yaml", [*FAST, "duration_s=30"])
    # a ceiling below the take-off height (1 m): the leader crosses it climbing, about 3.5 s in
    cfg = _fenced(cfg, GeofenceConfig(x_m=(-2.0, 2.0), y_m=(-2.0, 2.0), z_max_m=0.9, margin_m=0.0))
    summary, runner = _run(cfg, tmp_path)
    (breach,) = _events(summary, "geofence_breach")
    assert breach["vehicle"] == "leader" and breach["bound"].startswith("z = 0.9") and "> 0.9 m" in breach["bound"]
    assert 2.0 < breach["t_s"] < 5.0
    (abort,) = _events(summary, "abort")
    assert abort["message"] == f"landed: left the geofence ({breach['bound']})"
    # it lands from where it was (≈ 0.9 m at 0.3 m/s), not from its take-off height; then all stop, the run ends
    assert 2.9 < abort["t_s"] - breach["t_s"] < 4.0 and summary["sim_time_s"] < 10.0
    (stop_all,) = _events(summary, "stop_all")
    assert stop_all["reason"] == "geofence"
    assert runner.stop_sent == {"leader": "geofence", "f1": "geofence", "f2": "geofence"}
    assert runner.world is not None and runner.world.quad is not None
    assert runner.world.quad.state[0, 2] < 0.05  # on the ground
    assert summary["uav"]["pwm_max_sent"] <= summary["uav"]["pwm_limits"][1]
    assert all(c["unconfirmed"] == 0 for c in summary["stops"].values())


def test_a_slot_beyond_the_margin_is_followed_to_the_edge_only(tmp_path: Path) -> None:
    cfg = load_config(EXP / "paper_case1_severe.yaml", FAST)
    # f1's slot (0.75 m at 120°, then 90° after f2's removal at 25 s) reaches y = 1.35-1.45 m as the
    # leader passes the top of its circle (at the end of the 60 s); the soft box ends at y = 1.3 m
    cfg = _fenced(cfg, GeofenceConfig(x_m=(-2.0, 2.0), y_m=(-2.0, 1.5), z_max_m=2.5, margin_m=0.2))
    summary, runner = _run(cfg, tmp_path)
    assert not _events(summary, "geofence_breach")
    holds = [e for e in _events(summary, "geofence_hold") if e["vehicle"] == "f1"]
    assert holds and holds[0]["held"] is True and holds[0]["level"] == 3
    assert summary["geofence"]["held"]["f1"] == sum(1 for e in holds if e["held"])
    pos = np.asarray(runner.series.pos["f1"])
    assert 1.25 < pos[:, 1].max() < 1.32  # up to the edge of the soft box, not to the slot
    assert summary["vehicles"]["f1"]["status"] == "active"
    # the rest of the experiment as without the fence: f2 removed for its fault, f1 re-assigned
    (d,) = [e for e in _events(summary, "decision") if e["decision"] == "reassign"]
    assert d["removed"] == {"f2": "fault"}


def test_with_the_ftcc_off_the_fence_still_stops_the_robot(tmp_path: Path) -> None:
    summary, runner = _run(load_config(EXP / "paper_geofence_runaway.yaml", [*FAST, "ftcc.enabled=false"]), tmp_path)
    (breach,) = _events(summary, "geofence_breach")
    assert breach["vehicle"] == "f1"
    assert not _events(summary, "decision")  # no supervisor, no re-assignment
    assert runner.stop_sent["f1"] == "geofence"
    assert summary["vehicles"]["f1"]["final_pose"]["y_m"] < 2.015


def _glitch(runner: ExperimentRunner, body_id: int, at_s: float, xy: tuple[float, float]) -> list[float]:
    """One mocap frame, the first released at or after ``at_s``, shows ``body_id`` at ``xy`` (a
    swapped marker); returns [that frame's time] once it went out."""
    import dataclasses

    world = runner.world
    assert world is not None
    orig = world.released_frames
    done: list[float] = []

    def released(now_s: float) -> list[Any]:
        frames = orig(now_s)
        if frames and not done and now_s >= at_s:
            f = frames[-1]
            bodies = tuple(
                dataclasses.replace(b, pos_m=(xy[0], xy[1], b.pos_m[2])) if b.body_id == body_id else b
                for b in f.bodies
            )
            frames[-1] = dataclasses.replace(f, bodies=bodies)
            done.append(f.t_s)
        return frames

    world.released_frames = released  # type: ignore[method-assign]
    return done


def test_confirm_s_rides_out_a_one_frame_mocap_glitch(tmp_path: Path) -> None:
    # the tracker's innovation gate would refuse the glitch itself (test_mocap_outliers): off here
    no_gate = ["controller.estimator.gate_m=null", "controller.estimator.gate_deg=null"]
    base = load_config(EXP / "paper_case1_severe.yaml", [*FAST, "duration_s=12", *no_gate])
    fence = GeofenceConfig(x_m=(-2.0, 2.0), y_m=(-2.0, 2.0), z_max_m=2.5, margin_m=0.2)
    results = {}
    for confirm_s in (0.0, 0.1):
        cfg = _fenced(base, fence.model_copy(update={"confirm_s": confirm_s}))
        runner = ExperimentRunner(cfg, tmp_path / f"c{confirm_s}")
        # f2 "seen" 6 m beyond the wall in the frame a control tick reads (ticks at 0.005 + 0.02 k s)
        glitched = _glitch(runner, 3, 10.005, (8.0, 0.0))
        results[confirm_s] = (runner.run(), runner, glitched)
    summary, runner, glitched = results[0.0]
    assert glitched and 9.99 <= glitched[0] < 10.01
    (breach,) = _events(summary, "geofence_breach")  # at once: stopped on the glitch
    assert breach["vehicle"] == "f2" and breach["bound"].startswith("x = ") and runner.stop_sent["f2"] == "geofence"
    summary, runner, glitched = results[0.1]
    assert glitched  # the same glitch, ridden out
    assert not _events(summary, "geofence_breach")
    assert runner.stop_sent["f2"] == "exit"  # only the end's stop
    assert summary["vehicles"]["f2"]["status"] == "active"


def test_confirm_s_delays_the_stop_of_a_robot_that_stays_outside(tmp_path: Path) -> None:
    runaway = load_config(EXP / "paper_geofence_runaway.yaml", [*FAST, "duration_s=20"])
    times = {}
    for confirm_s in (0.0, 0.1):
        assert runaway.safety.geofence is not None
        cfg = _fenced(runaway, runaway.safety.geofence.model_copy(update={"confirm_s": confirm_s}))
        (breach,) = _events(ExperimentRunner(cfg, tmp_path / f"c{confirm_s}").run(), "geofence_breach")
        times[confirm_s] = breach["t_s"]
    assert abs(times[0.1] - times[0.0] - 0.1) < 1e-6  # five control ticks later, the same robot
