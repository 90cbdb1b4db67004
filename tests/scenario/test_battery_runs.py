"""Battery supervision in whole lockstep experiments: a draining robot is warned about, then stopped
and replaced; a leader whose battery fails lands and everything stops; the replay decides the same."""

from __future__ import annotations

from pathlib import Path

from test_geofence_runs import EXP, FAST, _events, _run

from ground_station.config import load_config
from ground_station.replay import replay

LIMITS = "{warn_v: 11.1, critical_v: 10.5, confirm_s: 1.0}"


def test_a_draining_robot_is_warned_then_taken_out_and_replaced(tmp_path: Path) -> None:
    cfg = load_config(
        EXP / "paper_case1_severe.yaml",
        [
            *FAST,
            "duration_s=24",
            f"vehicles.f2.battery={LIMITS}",
            f"vehicles.leader.battery={LIMITS}",
            # 12 V falling 0.1 V/s, reported twice a second: below 11.1 V after 9 s, below 10.5 V after 15 s
            "simulation.batteries=[{vehicle: f2, start_v: 12.0, drain_v_per_s: 0.1}, {vehicle: leader, start_v: 12.4}]",
            "simulation.faults=[]",
        ],
    )
    summary, runner = _run(cfg, tmp_path)
    (low,) = _events(summary, "battery_low")
    assert low["vehicle"] == "f2" and 9.0 < low["t_s"] < 9.6 and low["volts"] < 11.1
    (crit,) = _events(summary, "battery_critical")
    # first reading below 10.5 V at 15.5 s (15.0 gives 10.5 itself); critical after a second of them
    assert crit["vehicle"] == "f2" and 16.5 <= crit["t_s"] < 16.52 and crit["level"] == 4
    (d,) = [e for e in _events(summary, "decision") if e["decision"] == "reassign"]
    assert d["removed"] == {"f2": "battery"} and d["slot_map"] == {"f1": {"distance_m": 0.75, "angle_deg": 90.0}}
    assert 0.0 < d["t_s"] - crit["t_s"] <= 0.02  # at the next control tick
    assert runner.stop_sent["f2"] == "battery"
    assert next(e["reason"] for e in _events(summary, "stop_confirmed") if e["vehicle"] == "f2") == "battery"
    b = summary["battery"]
    assert b["leader"] == {"last_v": 12.4, "min_v": 12.4, "low_at_s": None, "critical_at_s": None}
    assert b["f2"]["critical_at_s"] == crit["t_s"] and b["f2"]["low_at_s"] == low["t_s"]
    assert summary["vehicles"]["f2"]["status"] == "removed" and summary["vehicles"]["f1"]["status"] == "active"


def test_a_leader_whose_battery_fails_lands_and_everything_stops(tmp_path: Path) -> None:
    cfg = load_config(
        EXP / "paper_case1_severe.yaml",
        [
            *FAST,
            "outputs.mcap=true",
            "duration_s=30",
            f"vehicles.leader.battery={LIMITS}",
            "simulation.batteries=[{vehicle: leader, start_v: 12.4, drop_at_s: 12.0, drop_v: 2.5}]",  # a dead cell
        ],
    )
    summary, runner = _run(cfg, tmp_path / "run")
    (crit,) = _events(summary, "battery_critical")
    assert crit["vehicle"] == "leader" and 13.0 <= crit["t_s"] < 13.02
    (abort,) = _events(summary, "abort")
    assert abort["message"] == "landed: battery at 9.90 V (critical 10.5 V)"
    assert 3.0 < abort["t_s"] - crit["t_s"] < 4.5 and summary["sim_time_s"] < 20.0  # a 1 m descent at 0.3 m/s
    (stop_all,) = _events(summary, "stop_all")
    assert stop_all["reason"] == "battery"
    assert runner.world is not None and runner.world.quad is not None and runner.world.quad.state[0, 2] < 0.05
    # the recorded reports give the replay the same decisions
    result = replay(tmp_path / "run")
    assert result["identical"], result["first_differences"]
