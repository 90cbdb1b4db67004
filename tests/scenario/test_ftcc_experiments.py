"""Scenario tests of the fault-tolerance layer: whole lockstep experiments, asserting the outcome."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from ground_station.config import load_config
from ground_station.runner import ExperimentRunner

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"
FAST = ["outputs.figures=false", "outputs.mcap=false"]


def run(name: str, out: Path, overrides: list[str] | None = None) -> tuple[dict[str, Any], ExperimentRunner]:
    cfg = load_config(EXP / name, [*FAST, *(overrides or [])])
    runner = ExperimentRunner(cfg, out)
    return runner.run(), runner


def decisions(summary: dict[str, Any], kind: str | None = None) -> list[dict[str, Any]]:
    return [e for e in summary["events"] if e["type"] == "decision" and (kind is None or e["decision"] == kind)]


def safety_distance(runner: ExperimentRunner) -> float:
    radii = [v.limits.safety_radius_m for v in runner.cfg.vehicles if v.kind == "ugv"]
    return 2 * max(radii)


def assert_survivors_in_slots(summary: dict[str, Any], tol_m: float = 0.03, tol_deg: float = 3.0) -> None:
    for name, f in summary["formation"].items():
        if f.get("status") == "removed":
            continue
        assert f["max_error_m_last_window"] < tol_m, (name, f)
        assert f["max_angle_error_deg_last_window"] < tol_deg, (name, f)


@pytest.mark.slow
def test_paper_case1_severe(tmp_path: Path) -> None:
    summary, runner = run("paper_case1_severe.yaml", tmp_path)
    (d,) = decisions(summary)
    assert d["decision"] == "reassign" and d["vehicle"] == "f2" and d["gamma"] >= 0.7
    assert d["since_fault_s"] < 2.0  # reconfiguration starts within 2 s of the fault
    assert d["slot_map"] == {"f1": {"distance_m": 0.75, "angle_deg": 90.0}}
    assert summary["vehicles"]["f2"]["status"] == "removed"
    assert runner.stop_sent["f2"] == "fault"
    f1 = summary["formation"]["f1"]
    assert abs(f1["final_distance_m"] - 0.75) < 0.03 and abs(f1["final_angle_deg"] - 90.0) < 3.0
    assert_survivors_in_slots(summary)
    assert summary["min_ground_separation_m"] > safety_distance(runner)
    # the faulty robot stopped: its true speed is zero at the end
    world = runner.world
    assert world is not None and world.ground is not None
    assert abs(world.ground.v_mps[world.ugv_index["f2"]]) < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["paper", "timescale"])
def test_paper_case2_degraded(tmp_path: Path, mode: str) -> None:
    summary, runner = run("paper_case2_degraded.yaml", tmp_path, [f"ftcc.replanner.mode={mode}"])
    (d,) = decisions(summary)
    assert d["decision"] == "degrade" and abs(d["gamma"] - 0.38) < 0.05
    for name, sp in d["speeds_mps"].items():
        assert 0.59 <= sp["ratio"] <= 0.65, (mode, name, sp)
    assert all(v["status"] != "removed" for v in summary["vehicles"].values())
    assert summary["vehicles"]["f2"]["status"] == "degraded"
    for f in summary["formation"].values():
        assert f["rms_error_m"] < 0.05
    assert summary["min_ground_separation_m"] > safety_distance(runner)


@pytest.mark.slow
def test_two_severe_faults_one_after_another(tmp_path: Path) -> None:
    summary, runner = run("hexagon_two_severe_sequential.yaml", tmp_path)
    re = decisions(summary, "reassign")
    assert [d["vehicle"] for d in re] == ["f2", "f5"]
    assert len(re[0]["slot_map"]) == 5 and len(re[1]["slot_map"]) == 4
    assert {n for n, v in summary["vehicles"].items() if v["status"] == "removed"} == {"f2", "f5"}
    assert_survivors_in_slots(summary)
    assert summary["min_ground_separation_m"] > safety_distance(runner)


@pytest.mark.slow
def test_two_simultaneous_severe_faults(tmp_path: Path) -> None:
    summary, runner = run("hexagon_two_severe_simultaneous.yaml", tmp_path)
    (d,) = decisions(summary, "reassign")
    assert set(d["removed"]) == {"f2", "f5"} and len(d["slot_map"]) == 4
    assert_survivors_in_slots(summary)
    assert summary["min_ground_separation_m"] > safety_distance(runner)


@pytest.mark.slow
def test_degraded_then_severe(tmp_path: Path) -> None:
    summary, runner = run("hexagon_degrade_then_severe.yaml", tmp_path)
    kinds = [(d["decision"], d["vehicle"]) for d in decisions(summary)]
    assert kinds == [("degrade", "f3"), ("reassign", "f4")]
    assert summary["vehicles"]["f3"]["status"] == "degraded"
    assert summary["vehicles"]["f4"]["status"] == "removed"
    assert summary["ftcc"]["replanner"]["gamma"] == pytest.approx(0.3, abs=0.05)
    assert_survivors_in_slots(summary)
    assert summary["min_ground_separation_m"] > safety_distance(runner)


@pytest.mark.slow
def test_lost_heartbeat_removes_the_vehicle(tmp_path: Path) -> None:
    summary, runner = run("paper_lost_heartbeat.yaml", tmp_path)
    (d,) = decisions(summary, "reassign")
    assert d["removed"] == {"f2": "link_loss"}
    timeout = runner.coord.settings.link_timeout_s
    assert 25.0 + timeout - 1.0 <= d["t_s"] <= 25.0 + timeout + 1.0  # last heard up to 1 s before the cut
    world = runner.world
    assert world is not None and world.ground is not None
    # the ground station's stop could not get through; the robot's own watchdog stopped it
    assert world.onboard["f2"].stopped
    assert abs(world.ground.v_mps[world.ugv_index["f2"]]) < 1e-9
    assert_survivors_in_slots(summary)
    assert runner.cfg.ftcc.collision.cbf  # the default avoidance: it keeps the safety distance
    assert summary["min_ground_separation_m"] > safety_distance(runner)


@pytest.mark.slow
def test_short_mocap_dropout_holds_then_resumes(tmp_path: Path) -> None:
    summary, runner = run("paper_mocap_dropout_short.yaml", tmp_path)
    kinds = [(d["decision"], d["vehicle"]) for d in decisions(summary)]
    assert kinds == [("hold", "f1"), ("resume", "f1")]
    hold, resume = decisions(summary)
    assert 25.0 < hold["t_s"] < 25.3 < resume["t_s"] < 25.6
    assert all(v["status"] == "active" for v in summary["vehicles"].values())
    assert_survivors_in_slots(summary)
    assert summary["min_ground_separation_m"] > safety_distance(runner)


@pytest.mark.slow
def test_long_mocap_dropout_removes_the_vehicle(tmp_path: Path) -> None:
    summary, runner = run("paper_mocap_dropout_long.yaml", tmp_path)
    kinds = [(d["decision"], d["vehicle"]) for d in decisions(summary)]
    assert kinds == [("hold", "f2"), ("reassign", "f2")]
    assert decisions(summary, "reassign")[0]["removed"] == {"f2": "mocap_loss"}
    assert runner.stop_sent["f2"] == "mocap_loss"
    assert_survivors_in_slots(summary)
    assert summary["min_ground_separation_m"] > safety_distance(runner)


def _leader_log(run_dir: Path) -> tuple[list[tuple[float, list[float]]], list[tuple[float, list[float]]]]:
    """The leader's PWM commands and its mocap-measured position minus its reference, from ``log.mcap``."""
    import json
    import math

    from ground_station.logread import LogScan

    pwm: list[tuple[float, list[float]]] = []
    off: list[tuple[float, list[float]]] = []
    ref = None
    for _schema, ch, msg in LogScan(run_dir / "log.mcap"):
        t = msg.log_time / 1e9
        if ch.topic == "/command/leader":
            pwm.append((t, json.loads(msg.data)["pwm"]))
        elif ch.topic == "/reference/leader":
            ref = json.loads(msg.data)["pos_m"]
        elif ch.topic == "/mocap" and ref is not None:
            for b in json.loads(msg.data)["bodies"]:
                if b["name"] == "leader" or b["id"] == 1:
                    off.append((t, [math.dist(b["pos_m"], ref)]))
    return pwm, off


@pytest.mark.slow
def test_a_leader_mocap_dropout_under_the_timeout_hovers_blind_then_resumes(tmp_path: Path) -> None:
    """The leader's rigid body lost for 0.95 s in flight (the timeout is 1 s): its motors get the hover
    PWM, all four alike, from the hold on (the inner loop cannot close); tracking resumes after it.
    With the inner loop's output on the frozen last estimate it flew 8.7 m off."""
    outage = "simulation.mocap.outages=[{vehicle: leader, start_s: 20.0, end_s: 20.95}]"
    summary, runner = run("paper_mocap_dropout_short.yaml", tmp_path, [outage, "duration_s=26", "outputs.mcap=true"])
    events = [(e["type"], e["vehicle"]) for e in summary["events"] if e["vehicle"] == "leader"]
    assert ("hold", "leader") in events and ("resume", "leader") in events
    assert ("abort", "leader") not in events
    hover = runner.uav_params.hover_pwm
    pwm, off = _leader_log(tmp_path)
    hold_s = runner.coord.settings.mocap_hold_s
    blind = [p for t, p in pwm if 20.0 + hold_s + 0.02 < t < 20.95]
    assert len(blind) > 100 and all(p == [hover] * 4 for p in blind)
    assert all(p != [hover] * 4 for t, p in pwm if 19.0 < t < 20.0)  # the inner loop's own before
    worst = max(d for t, (d,) in off if 19.0 <= t <= 26.0)
    assert worst < 0.3, worst  # measured 0.14 m
    assert all(v["status"] == "active" for v in summary["vehicles"].values())


@pytest.mark.slow
def test_the_leaders_link_going_silent_aborts_the_mission(tmp_path: Path) -> None:
    """Nothing heard from the leader after 10 s: the mission is aborted for link_loss once the link
    timeout has passed (its stop cannot get through; its own watchdog lands it). The timeout is 1.5 s
    here: with the default 4.5 s, the leader's watchdog landing (from 10.5 s) makes it 0.5 m low first,
    and that aborts the mission (below)."""
    cut = "simulation.link_outages=[{vehicle: leader, start_s: 10.0, end_s: 1000.0}]"
    timeout = ["ftcc.supervisor.link_timeout_s=1.5"]
    summary, runner = run("paper_lost_heartbeat.yaml", tmp_path, [cut, "duration_s=30", *timeout])
    (abort,) = [e for e in summary["events"] if e["type"] == "abort"]
    assert abort["vehicle"] == "leader" and "not heard from" in abort["message"]
    timeout = runner.coord.settings.link_timeout_s
    assert 10.0 + timeout - 1.0 <= abort["t_s"] <= 10.0 + timeout + 0.1  # last heard up to 1 s before the cut
    assert [e["reason"] for e in summary["events"] if e["type"] == "stop_all"] == ["link_loss"]
    world = runner.world
    assert world is not None and world.onboard["leader"].stopped  # its watchdog: no commands got through
    assert runner.stop_sent["f1"] == "link_loss"
    # the default timeout: the leader, landed by its own watchdog, is off its altitude first
    summary, runner = run("paper_lost_heartbeat.yaml", tmp_path / "default", [cut, "duration_s=30"])
    (abort,) = [e for e in summary["events"] if e["type"] == "abort"]
    assert "off its altitude for 1 s" in abort["message"] and 11.0 < abort["t_s"] < 10.0 + 4.5, (
        abort
    )  # before the link timeout


def run_campaign_scenario(
    seed: int, option: str, duration_s: float, out: Path
) -> tuple[dict[str, Any], ExperimentRunner]:
    from ground_station.config import load_config_dict
    from tools.campaign import OPTIONS, scenario

    raw = scenario(seed, duration_s)
    raw["ftcc"] = {"assignment_cost": "squared_distance", "collision": OPTIONS[option]}
    runner = ExperimentRunner(load_config_dict(raw, f"campaign scenario {seed}"), out)
    return runner.run(), runner


@pytest.mark.slow
@pytest.mark.parametrize(
    ("seed", "option"),
    [
        (1147, "both"),  # degraded f2 (γ 0.45, right wheel) reversed into the stopped f3: 0.393 m
        (1090, "cbf"),  # degraded f2 (γ 0.39) crept into the stopped f3 while turning in place: 0.316 m
    ],
)
def test_campaign_seeds_that_collided_keep_the_safety_distance(tmp_path: Path, seed: int, option: str) -> None:
    # Before the degraded wheel's command was compensated by its known γ, the filter's model (the
    # robot moves as commanded) was wrong for a degraded robot, and these runs collided.
    summary, runner = run_campaign_scenario(seed, option, 30.0, tmp_path)
    assert any(d["decision"] == "degrade" for d in decisions(summary))
    assert summary["min_ground_separation_m"] >= safety_distance(runner)


@pytest.mark.slow
def test_campaign_seed_whose_new_slot_ran_over_the_stopped_robot(tmp_path: Path) -> None:
    # Seed 1003: f3 stops at its 270° slot; the library's 2-robot shape put f2's new slot (240°) 0.11 m
    # from it as the leader flew on, so f2 never got there. The shape is now turned clear of it.
    summary, runner = run_campaign_scenario(1003, "cbf", 30.0, tmp_path)
    (d,) = decisions(summary, "reassign")
    assert d["removed"] == {"f3": "fault"}
    assert sorted(s["angle_deg"] for s in d["slot_map"].values()) != [120.0, 240.0]
    assert_survivors_in_slots(summary)
    assert summary["min_ground_separation_m"] >= safety_distance(runner)


@pytest.mark.slow
@pytest.mark.parametrize(
    "seed",
    [
        1002,  # f2 waited behind the stopped f1 while its slot passed through f1; the 2 s escape turn left it there
        1043,  # the clearance turn's 15° steps missed every orientation clear at the end: a slot 0.30 m from f5
        1055,  # two stopped robots 0.82 m apart between f2 and its slot: the escape turn went between the two
        1026,  # f2 waited 17 s behind the stopped f1 while its slot passed through it, went around it too late
    ],
)
def test_campaign_seeds_that_did_not_reach_the_new_formation(tmp_path: Path, seed: int) -> None:
    # The cbf option's unreached runs of the 200-scenario campaign (45 s): 1002, 1043, 1055 at e4b1df8/aecb5cc,
    # 1026 with the first detour (9c09ffc). The campaign's criterion: every survivor within 3 cm of its slot
    # over the last 5 s.
    summary, runner = run_campaign_scenario(seed, "cbf", 45.0, tmp_path)
    assert decisions(summary, "reassign")
    for name, f in summary["formation"].items():
        if f.get("status") != "removed":
            assert f["max_error_m_last_window"] < 0.03, (name, f)
    assert summary["min_ground_separation_m"] >= safety_distance(runner)


@pytest.mark.slow
def test_with_the_ftcc_off_a_lost_robot_still_holds_then_stops(tmp_path: Path) -> None:
    """The FTCC off decides nothing (no re-assignment), but a robot whose pose is stale gets zero wheels
    instead of commands computed from its frozen estimate, and a robot lost for good (pose or link) is
    stopped."""
    import json

    from ground_station.logread import LogScan

    off = ["ftcc.enabled=false", "duration_s=30"]
    summary, runner = run("paper_mocap_dropout_short.yaml", tmp_path / "short", [*off, "outputs.mcap=true"])
    assert not decisions(summary) and set(runner.stop_sent.values()) == {"exit"}  # held, then on; stopped at the end
    hold_s = runner.coord.settings.mocap_hold_s
    wheels = [
        (msg.log_time / 1e9, json.loads(msg.data))
        for _s, ch, msg in LogScan(tmp_path / "short" / "log.mcap")
        if ch.topic == "/command/f1"
    ]
    stale = [w for t, w in wheels if 25.0 + hold_s + 0.03 < t < 25.3]  # the outage is 25.0-25.3 s
    assert stale and all(w["right_radps"] == 0.0 == w["left_radps"] for w in stale)
    assert any(w["right_radps"] != 0.0 for t, w in wheels if 25.5 < t < 27.0)  # tracking again after it
    summary, runner = run("paper_mocap_dropout_long.yaml", tmp_path / "long", off)
    assert not decisions(summary) and runner.stop_sent == {"f2": "mocap_loss", "leader": "exit", "f1": "exit"}
    summary, runner = run("paper_lost_heartbeat.yaml", tmp_path / "link", off)
    assert not decisions(summary) and runner.stop_sent == {"f2": "link_loss", "leader": "exit", "f1": "exit"}


@pytest.mark.slow
@pytest.mark.parametrize(
    ("gamma", "message"), [(0.9, "leader removed (fault, γ 0.9"), (0.3, "off its altitude for 1 s")]
)
def test_a_fault_on_the_leaders_motors_is_simulated_and_ends_the_mission(
    gamma: float, message: str, tmp_path: Path
) -> None:
    """The leader's motors lose effectiveness at 15 s (the simulator applies it; it was only reported):
    a severe fault (its own FDD, γ ≥ γ̂) aborts the mission; a degraded one it cannot fly with (it
    sinks) is degraded first, then aborted once it is 0.5 m off its altitude for 1 s."""
    fault = f"simulation.faults=[{{t_s: 15, vehicle: leader, gamma: [{gamma}, {gamma}, {gamma}, {gamma}]}}]"
    summary, runner = run("paper_nominal.yaml", tmp_path, [fault, "duration_s=30"])
    (abort,) = [e for e in summary["events"] if e["type"] == "abort"]
    assert message in abort["message"] and 15.0 < abort["t_s"] < 20.0, abort
    assert set(runner.stop_sent.values()) == {"fault"}
    kinds = {(d["decision"], d["vehicle"]) for d in decisions(summary)}
    assert kinds == ({("abort", "leader")} if gamma >= 0.7 else {("degrade", "leader")})
    world = runner.world
    assert world is not None and world.quad is not None
    thrust = world.quad._eff8[world.uav_index["leader"], 0:4] / world.quad._k_thrust  # the effectiveness set
    assert thrust == pytest.approx([1.0 - gamma] * 4)
