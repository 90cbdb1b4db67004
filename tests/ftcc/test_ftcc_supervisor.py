"""FDD listener and FTCC supervisor."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping

import numpy as np
import pytest

from ground_station.ftcc.shapes import ShapeLibrary, Slot
from ground_station.ftcc.supervisor import (
    CAUSE_FAULT,
    CAUSE_LINK_LOSS,
    CAUSE_MOCAP_LOSS,
    REJECT_ACTUATOR_COUNT,
    REJECT_BAD_TIME,
    REJECT_FUTURE,
    REJECT_GAMMA_NOT_FINITE,
    REJECT_GAMMA_RANGE,
    REJECT_MALFORMED,
    REJECT_STALE,
    REJECT_UNKNOWN_VEHICLE,
    Decision,
    SupervisorSettings,
    SupervisorState,
    clear_orientation,
    initial_state,
    reassign,
    screen_reports,
    supervisor_step,
    validate_report,
)
from ground_station.messages import FaultReport, Heartbeat

KNOWN = {"uav": 4, "ugv1": 2, "ugv2": 2}
LIB = ShapeLibrary()
DT_S = 0.02  # 50 Hz
LEADER_POSE = (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- listener


def test_valid_report_accepted() -> None:
    assert validate_report(FaultReport("ugv1", 9.95, (0.0, 0.38)), KNOWN, 10.0, 0.5) is None


@pytest.mark.parametrize(
    ("report", "reason"),
    [
        (FaultReport("ugv9", 10.0, (0.0, 0.0)), REJECT_UNKNOWN_VEHICLE),
        (FaultReport("ugv1", 10.0, (0.0, 0.0, 0.0)), REJECT_ACTUATOR_COUNT),
        (FaultReport("uav", 10.0, (0.0, 0.0)), REJECT_ACTUATOR_COUNT),
        (FaultReport("ugv1", 10.0, (math.nan, 0.0)), REJECT_GAMMA_NOT_FINITE),
        (FaultReport("ugv1", 10.0, (0.0, math.inf)), REJECT_GAMMA_NOT_FINITE),
        (FaultReport("ugv1", 10.0, (1.2, 0.0)), REJECT_GAMMA_RANGE),
        (FaultReport("ugv1", 10.0, (0.0, -0.01)), REJECT_GAMMA_RANGE),
        (FaultReport("ugv1", 9.0, (0.0, 0.0)), REJECT_STALE),
        (FaultReport("ugv1", 10.5, (0.0, 0.0)), REJECT_FUTURE),
        (FaultReport("ugv1", math.nan, (0.0, 0.0)), REJECT_BAD_TIME),
        (FaultReport("ugv1", 10.0, ("0.1", 0.0)), REJECT_MALFORMED),  # type: ignore[arg-type]
        (FaultReport("ugv1", 10.0, 0.5), REJECT_MALFORMED),  # type: ignore[arg-type]
        (Heartbeat("ugv1", 10.0), REJECT_MALFORMED),
    ],
)
def test_each_rejection_reason(report: object, reason: str) -> None:
    assert validate_report(report, KNOWN, 10.0, 0.5) == reason


def test_future_tolerance_and_screening_counts() -> None:
    r = FaultReport("ugv1", 10.03, (0.0, 0.0))
    assert validate_report(r, KNOWN, 10.0, 0.5) == REJECT_FUTURE
    assert validate_report(r, KNOWN, 10.0, 0.5, future_tolerance_s=0.05) is None
    batch = [r, FaultReport("x", 10.0, (0.0,)), FaultReport("x", 10.0, (0.0,)), FaultReport("ugv2", 9.0, (0.0, 0.0))]
    res = screen_reports(batch, KNOWN, 10.0, 0.5, future_tolerance_s=0.05)
    assert res.valid == (r,)
    assert dict(res.rejected) == {REJECT_UNKNOWN_VEHICLE: 2, REJECT_STALE: 1}


# --------------------------------------------------------------------------- harness

GammaFn = Callable[[str, float], tuple[float, float] | None]


def follower_names(n: int) -> list[str]:
    return [f"ugv{k}" for k in range(1, n + 1)]


def positions_for(state: SupervisorState) -> dict[str, np.ndarray]:
    """Each follower sits at its current slot (leader at the origin, heading +x)."""
    out = {}
    for name, slot in state.slot_map.items():
        th = math.radians(slot.angle_deg)
        out[name] = np.array([slot.distance_m * math.cos(th), slot.distance_m * math.sin(th)])
    return out


def run(
    n: int,
    gamma_fn: GammaFn,
    duration_s: float,
    settings: SupervisorSettings | None = None,
    link_age_fn: Callable[[str, float], float] | None = None,
    mocap_age_fn: Callable[[str, float], float] | None = None,
) -> tuple[SupervisorState, list[Decision]]:
    """Drive the supervisor at 50 Hz with per-follower γ reports from ``gamma_fn(name, t)``."""
    s = settings or SupervisorSettings()
    names = follower_names(n)
    state = initial_state(s, names, LIB)
    decisions: list[Decision] = []
    for k in range(1, round(duration_s / DT_S) + 1):
        t = k * DT_S
        reports = [FaultReport(v, t, g) for v in names if (g := gamma_fn(v, t)) is not None]
        known = {v: 2 for v in names}
        valid = screen_reports(reports, known, t, s.max_report_age_s).valid
        link = {v: (link_age_fn(v, t) if link_age_fn else 0.0) for v in names}
        mocap = {v: (mocap_age_fn(v, t) if mocap_age_fn else 0.0) for v in names}
        state, dec = supervisor_step(s, state, t, valid, link, mocap, positions_for(state), LEADER_POSE, LIB)
        decisions += dec
    return state, decisions


def step_fault(faults: Mapping[str, tuple[float, float]], sigma: float = 0.0, seed: int = 0) -> GammaFn:
    """Left-wheel γ steps to ``gamma`` at ``t_fault`` for each faulty follower, plus noise."""
    rng = np.random.default_rng(seed)

    def fn(name: str, t: float) -> tuple[float, float]:
        g = 0.0
        if name in faults and t >= faults[name][0]:
            g = faults[name][1]
        noisy = float(np.clip(g + rng.normal(0.0, sigma), 0.0, 1.0)) if sigma > 0 else g
        return (float(np.clip(rng.normal(0.0, sigma), 0.0, 1.0)) if sigma > 0 else 0.0, noisy)

    return fn


# --------------------------------------------------------------------------- decisions


def test_paper_case1_severe_fault_reassigns_survivor_to_90_deg() -> None:
    state, dec = run(2, step_fault({"ugv2": (25.0, 0.9)}), 27.0)
    assert [d.decision for d in dec] == ["reassign"]
    d = dec[0]
    assert d.vehicle == "ugv2" and d.cause == CAUSE_FAULT
    assert d.gamma == pytest.approx(0.9)
    assert 25.0 + 0.3 - 1e-9 <= d.t_s <= 25.0 + 0.3 + 2 * DT_S  # confirmation window
    assert dict(d.slot_map) == {"ugv1": Slot(0.75, 90.0)}
    assert dict(d.removed) == {"ugv2": CAUSE_FAULT}
    assert state.status("ugv2") == "removed" and state.survivors == ("ugv1",)
    assert state.worst_gamma == 0.0


def test_paper_case2_degrade_reports_worst_gamma() -> None:
    state, dec = run(2, step_fault({"ugv2": (25.0, 0.38)}, sigma=0.01), 27.0)
    assert [d.decision for d in dec] == ["degrade"]
    assert dec[0].gamma == pytest.approx(0.38, abs=0.01)
    assert state.status("ugv2") == "degraded"
    assert state.worst_gamma == pytest.approx(0.38, abs=0.01)
    assert dict(state.slot_map) == {"ugv1": Slot(0.75, 120.0), "ugv2": Slot(0.75, 240.0)}


@pytest.mark.parametrize("seed", range(20))
def test_noisy_gamma_near_threshold_decides_once(seed: int) -> None:
    _, dec = run(2, step_fault({"ugv2": (1.0, 0.7)}, sigma=0.03, seed=seed), 20.0)
    assert len(dec) <= 1
    assert len(dec) == 1  # and it does decide, one way or the other


def test_noisy_gamma_near_threshold_with_recovery_allowed() -> None:
    s = SupervisorSettings(allow_recovery=True)
    for seed in range(5):
        _, dec = run(2, step_fault({"ugv2": (1.0, 0.7)}, sigma=0.03, seed=seed), 20.0, settings=s)
        assert len(dec) == 1


def test_noise_on_healthy_robots_never_decides() -> None:
    _, dec = run(6, step_fault({}, sigma=0.03, seed=3), 30.0)
    assert dec == []


def test_converging_estimate_goes_straight_to_removal() -> None:
    def ramp(name: str, t: float) -> tuple[float, float]:
        g = 0.0 if name != "ugv2" else float(np.clip((t - 5.0) / 0.25, 0.0, 1.0) * 0.9)
        return (0.0, g)

    _, dec = run(2, ramp, 8.0)
    assert [d.decision for d in dec] == ["reassign"]


def test_two_simultaneous_severe_faults_one_reassignment() -> None:
    state, dec = run(6, step_fault({"ugv2": (10.0, 0.9), "ugv5": (10.0, 0.95)}), 12.0)
    assert [d.decision for d in dec] == ["reassign"]
    d = dec[0]
    assert dict(d.removed) == {"ugv2": CAUSE_FAULT, "ugv5": CAUSE_FAULT}
    assert d.gamma == pytest.approx(0.95)
    assert set(d.slot_map) == {"ugv1", "ugv3", "ugv4", "ugv6"}
    assert sorted(d.slot_map.values(), key=lambda s: s.angle_deg) == sorted(LIB.shape(4), key=lambda s: s.angle_deg)
    assert state.survivors == ("ugv1", "ugv3", "ugv4", "ugv6")


def test_sequential_severe_faults_two_reassignments() -> None:
    state, dec = run(6, step_fault({"ugv2": (10.0, 0.9), "ugv5": (20.0, 0.8)}), 22.0)
    assert state.survivors == ("ugv1", "ugv3", "ugv4", "ugv6")
    assert [d.decision for d in dec] == ["reassign", "reassign"]
    assert len(dec[0].slot_map) == 5 and len(dec[1].slot_map) == 4
    assert dict(dec[1].removed) == {"ugv5": CAUSE_FAULT}
    assert set(dec[1].slot_map.values()) == set(LIB.shape(4))


def test_degrade_then_severe_on_another_robot() -> None:
    state, dec = run(3, step_fault({"ugv1": (5.0, 0.3), "ugv3": (10.0, 0.9)}), 12.0)
    assert [(d.decision, d.vehicle) for d in dec] == [("degrade", "ugv1"), ("reassign", "ugv3")]
    assert state.worst_gamma == pytest.approx(0.3)  # the degraded survivor still governs
    assert set(state.slot_map) == {"ugv1", "ugv2"}


def test_degraded_robot_later_severe_stops_governing() -> None:
    state, dec = run(2, step_fault({"ugv2": (5.0, 0.3)}), 8.0)
    assert state.worst_gamma == pytest.approx(0.3)
    state, dec = run(2, lambda v, t: (0.0, 0.0 if v != "ugv2" or t < 5.0 else (0.3 if t < 8.0 else 0.85)), 10.0)
    assert [d.decision for d in dec] == ["degrade", "reassign"]
    assert state.worst_gamma == 0.0


def test_worsening_degraded_fault_updates_gamma() -> None:
    fn = lambda v, t: (0.0, 0.0 if v != "ugv1" or t < 2.0 else (0.2 if t < 5.0 else 0.5))  # noqa: E731
    state, dec = run(2, fn, 7.0)
    assert [d.decision for d in dec] == ["degrade", "degrade"]
    assert dec[1].gamma == pytest.approx(0.5)
    assert state.worst_gamma == pytest.approx(0.5)


def test_recovery_only_if_configured() -> None:
    fn = lambda v, t: (0.0, 0.3 if v == "ugv1" and 2.0 <= t < 5.0 else 0.0)  # noqa: E731
    state, dec = run(2, fn, 7.0)
    assert [d.decision for d in dec] == ["degrade"]
    assert state.status("ugv1") == "degraded"
    state, dec = run(2, fn, 7.0, settings=SupervisorSettings(allow_recovery=True))
    assert [d.decision for d in dec] == ["degrade", "recover"]
    assert state.status("ugv1") == "nominal" and state.worst_gamma == 0.0


def test_heartbeat_timeout_removes_vehicle() -> None:
    s = SupervisorSettings(link_timeout_s=4.5)

    def link_age(name: str, t: float) -> float:
        return max(0.0, t - 3.0) if name == "ugv2" else 0.0  # ugv2 silent from t = 3 s

    state, dec = run(2, lambda v, t: (0.0, 0.0) if v != "ugv2" or t < 3.0 else None, 9.0, s, link_age)
    assert [d.decision for d in dec] == ["reassign"]
    assert dec[0].cause == CAUSE_LINK_LOSS and dec[0].gamma is None
    assert dec[0].t_s == pytest.approx(3.0 + 4.5 + DT_S, abs=DT_S)
    assert state.status("ugv2") == "removed"
    assert dict(state.slot_map) == {"ugv1": Slot(0.75, 90.0)}


def test_short_mocap_gap_holds_then_resumes() -> None:
    def mocap_age(name: str, t: float) -> float:
        return t - 5.0 if name == "ugv1" and 5.0 <= t < 5.3 else 0.0  # 0.3 s dropout

    state, dec = run(2, step_fault({}), 8.0, mocap_age_fn=mocap_age)
    assert [(d.decision, d.vehicle) for d in dec] == [("hold", "ugv1"), ("resume", "ugv1")]
    assert dec[0].t_s == pytest.approx(5.0 + 0.1 + DT_S, abs=DT_S)
    assert dec[1].t_s == pytest.approx(5.3, abs=DT_S)
    assert state.status("ugv1") == "nominal"


def test_long_mocap_gap_holds_then_removes() -> None:
    def mocap_age(name: str, t: float) -> float:
        return t - 5.0 if name == "ugv1" and 5.0 <= t < 8.0 else 0.0  # 3 s dropout

    state, dec = run(2, step_fault({}), 9.0, mocap_age_fn=mocap_age)
    assert [d.decision for d in dec] == ["hold", "reassign"]
    assert dict(dec[1].removed) == {"ugv1": CAUSE_MOCAP_LOSS}
    assert state.status("ugv1") == "removed"
    assert dict(state.slot_map) == {"ugv2": Slot(0.75, 90.0)}


def test_leader_loss_aborts() -> None:
    s = SupervisorSettings(leader="uav")
    state = initial_state(s, ["ugv1", "ugv2"], LIB)
    assert state.status("uav") == "nominal"
    state, dec = supervisor_step(s, state, 10.0, [], {"uav": 6.0}, {}, {}, LEADER_POSE, LIB)
    assert [d.decision for d in dec] == ["abort"]
    assert state.aborted and dec[0].cause == CAUSE_LINK_LOSS


def test_duplicate_and_out_of_order_reports_ignored() -> None:
    s = SupervisorSettings()
    state = initial_state(s, ["ugv1", "ugv2"], LIB)
    reps = [FaultReport("ugv2", 1.0, (0.0, 0.9)), FaultReport("ugv2", 1.0, (0.0, 0.9))]
    state, dec = supervisor_step(s, state, 1.0, reps, {}, {}, {}, LEADER_POSE, LIB)
    assert state.pending["ugv2"].count == 1
    late = [FaultReport("ugv2", 0.5, (0.0, 0.9)), FaultReport("ugv2", 1.31, (0.0, 0.9))]
    state, dec = supervisor_step(s, state, 1.31, late, {}, {}, {}, LEADER_POSE, LIB)
    assert [d.decision for d in dec] == ["reassign"]


def test_assignment_uses_positions_and_cost() -> None:
    # Three followers; ugv2 fails; ugv1 sits where the 240° slot of the 2-shape is, ugv3 at 120°.
    s = SupervisorSettings(confirm_s=0.0)
    state = initial_state(s, ["ugv1", "ugv2", "ugv3"], LIB)
    pos = {
        "ugv1": np.array([0.75 * math.cos(math.radians(240)), 0.75 * math.sin(math.radians(240))]),
        "ugv3": np.array([0.75 * math.cos(math.radians(120)), 0.75 * math.sin(math.radians(120))]),
    }
    for cost in ("distance", "squared_distance"):
        new, _ = supervisor_step(
            s, state, 1.0, [FaultReport("ugv2", 1.0, (0.9, 0.0))], {}, {}, pos, LEADER_POSE, LIB, cost
        )
        assert dict(new.slot_map) == {"ugv1": Slot(0.75, 240.0), "ugv3": Slot(0.75, 120.0)}


def test_decision_to_dict_is_json() -> None:
    _, dec = run(2, step_fault({"ugv2": (1.0, 0.9)}), 2.0)
    doc = json.loads(json.dumps(dec[0].to_dict()))
    assert doc["type"] == "decision" and doc["decision"] == "reassign"
    assert doc["slot_map"] == {"ugv1": {"distance_m": 0.75, "angle_deg": 90.0}}


def test_settings_validation() -> None:
    with pytest.raises(ValueError):
        SupervisorSettings(gamma_hat=0.0)
    with pytest.raises(ValueError):
        SupervisorSettings(nominal_gamma_max=0.65)
    with pytest.raises(ValueError):
        SupervisorSettings(mocap_hold_s=2.0, mocap_timeout_s=1.0)
    with pytest.raises(ValueError):
        SupervisorSettings(confirm_s=-1.0)
    with pytest.raises(ValueError):
        initial_state(SupervisorSettings(leader="ugv1"), ["ugv1"], LIB)


def slot_xy(slot: Slot) -> np.ndarray:
    th = math.radians(slot.angle_deg)
    return np.array([slot.distance_m * math.cos(th), slot.distance_m * math.sin(th)])


def test_new_slots_are_turned_clear_of_the_stopped_robots() -> None:
    s = SupervisorSettings(obstacle_clearance_m=0.6)
    _, dec = run(6, step_fault({"ugv2": (10.0, 0.9), "ugv5": (10.0, 0.95)}), 12.0, settings=s)
    (d,) = dec
    assert set(d.slot_map) == {"ugv1", "ugv3", "ugv4", "ugv6"}
    # the library square (45°, 135°, 225°, 315°) has slots 0.34 m from the stopped robots (at their
    # hexagon slots, 60° and 240°, 1 m out); ±15° give 0.25 m and 0.51 m, +30° puts slots at 75° and
    # 255° (0.27 m), −30° keeps 0.71 m
    assert sorted(x.angle_deg for x in d.slot_map.values()) == [15.0, 105.0, 195.0, 285.0]
    stopped = [slot_xy(LIB.shape(6)[1]), slot_xy(LIB.shape(6)[4])]
    assert min(float(np.hypot(*(slot_xy(x) - o))) for x in d.slot_map.values() for o in stopped) >= 0.6
    assert [v.distance_m for v in d.slot_map.values()] == [0.75] * 4


def test_mocap_loss_survivor_slot_turned_clear() -> None:
    def mocap_age(name: str, t: float) -> float:
        return t - 5.0 if name == "ugv1" and 5.0 <= t < 8.0 else 0.0

    s = SupervisorSettings(obstacle_clearance_m=0.6)
    state, _ = run(2, step_fault({}), 9.0, settings=s, mocap_age_fn=mocap_age)
    # the library's 90° slot is 0.39 m from where ugv1 stopped (its 120° slot): turned to the nearest
    # 15° step that keeps 0.6 m (75° gives 0.57 m, 60° gives 0.75 m)
    assert dict(state.slot_map) == {"ugv2": Slot(0.75, 60.0)}


def test_reassignment_keeps_the_library_orientation_when_it_is_clear() -> None:
    far = np.array([[-0.375, -0.65]])  # stopped at the old 240° slot: 1.3 m from the 90° slot
    m = reassign(("ugv1",), {}, {"ugv1": np.array([-0.375, 0.65])}, LEADER_POSE, LIB, obstacles_xy_m=far,
                 clearance_m=0.6)  # fmt: skip
    assert dict(m) == {"ugv1": Slot(0.75, 90.0)}


def test_no_clear_orientation_takes_the_least_blocked() -> None:
    shape = LIB.shape(4)  # square at 45°, 135°, 225°, 315°, 0.75 m
    stopped = np.array([[0.75 * math.cos(a), 0.75 * math.sin(a)] for a in np.radians([40, 130, 220, 310])])
    here = np.zeros((1, 2))
    # the best a square can do is midway between them (45° away: 0.57 m), short of 0.6 m
    assert sorted(round(x.angle_deg) for x in clear_orientation(shape, here, 0.0, stopped, 0.6, 5.0)) == [
        85,
        175,
        265,
        355,
    ]
    # 0.5 m needs 38.9° from every stopped robot: the smallest turn is +35° (40° from them)
    assert clear_orientation(shape, here, 0.0, stopped, 0.5, 5.0)[0].angle_deg == pytest.approx(80.0)


def test_a_clear_orientation_between_the_steps_is_found() -> None:
    # one stopped robot 0.75 m out at 97.5°: a square's slots must keep 38.9° from it for 0.5 m; every
    # 15° step leaves one 37.5° or less from it (campaign seed 1043: the survivor could never reach the
    # slot it got), the turns of +2° … +13° are clear: the smallest is taken
    shape = LIB.shape(4)
    stopped = np.array([[0.75 * math.cos(math.radians(97.5)), 0.75 * math.sin(math.radians(97.5))]])
    here = np.zeros((1, 2))
    got = clear_orientation(shape, here, 0.0, stopped, 0.5, 15.0)
    assert sorted(round(x.angle_deg) for x in got) == [47, 137, 227, 317]
    assert min(float(np.hypot(*(slot_xy(x) - stopped[0]))) for x in got) >= 0.5
    # without a clear one in between either, the least blocked step is kept
    assert clear_orientation(shape, here, 0.0, stopped, 0.7, 15.0)[0].angle_deg % 15 == 0


def test_an_orientation_blocked_at_the_end_of_the_path_is_worse_than_a_pass_by() -> None:
    shape = (Slot(0.75, 270.0),)
    path = np.stack([np.linspace(0.0, 1.0, 11), np.zeros(11)], axis=1)  # leader flies 1 m along +x
    # one stopped robot where the slot ends up, one it passes early on
    stopped = np.array([[1.0, -0.75], [0.1, -0.75]])
    got = clear_orientation(shape, path, 0.0, stopped, 0.5, 15.0)
    c = np.hypot(*(path + slot_xy(got[0]) - stopped[0]).T)
    assert c[-1] >= 0.5


def test_readmit_takes_a_removed_follower_back_and_reassigns_the_team() -> None:
    from ground_station.ftcc.supervisor import CAUSE_REJOINED, readmit

    s = SupervisorSettings(leader="uav")
    state = initial_state(s, ["ugv1", "ugv2"], LIB)
    positions = {"ugv1": np.array([-0.5, 0.6]), "ugv2": np.array([-0.4, -0.7])}
    with pytest.raises(ValueError, match="'ugv1' is not removed"):
        readmit(s, state, 1.0, "ugv1", positions, LEADER_POSE, LIB)
    with pytest.raises(ValueError, match="'uav' is not a follower"):
        readmit(s, state, 1.0, "uav", positions, LEADER_POSE, LIB)
    state, _ = supervisor_step(s, state, 2.0, [], {"ugv2": 6.0}, {}, positions, LEADER_POSE, LIB)
    assert state.status("ugv2") == "removed" and dict(state.slot_map) == {"ugv1": Slot(0.75, 90.0)}
    back, d = readmit(s, state, 9.0, "ugv2", positions, LEADER_POSE, LIB)
    assert (d.decision, d.vehicle, d.cause, d.t_s) == ("rejoin", "ugv2", CAUSE_REJOINED, 9.0)
    assert back.status("ugv2") == "nominal" and back.vehicles["ugv2"].changed_t_s == 9.0
    # the library shape for two, optimally assigned: ugv1 (at +y) to 120°, ugv2 (at −y) to 240°
    assert dict(back.slot_map) == {"ugv1": Slot(0.75, 120.0), "ugv2": Slot(0.75, 240.0)} == dict(d.slot_map)
    assert back.survivors == ("ugv1", "ugv2") and state.status("ugv2") == "removed"  # pure: the old state stands
    aborted, _ = supervisor_step(s, state, 10.0, [], {"uav": 6.0}, {}, positions, LEADER_POSE, LIB)
    with pytest.raises(ValueError, match="aborted"):
        readmit(s, aborted, 11.0, "ugv2", positions, LEADER_POSE, LIB)
