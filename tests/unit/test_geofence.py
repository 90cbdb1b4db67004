"""The geofence: its box, the config checks that refuse a plan leaving it, the supervisor's removal."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ground_station.config import ConfigError, load_config
from ground_station.ftcc.shapes import ShapeLibrary, Slot
from ground_station.ftcc.supervisor import CAUSE_GEOFENCE, SupervisorSettings, initial_state, supervisor_step
from ground_station.geofence import Geofence
from ground_station.preflight import place_checks

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"
LAB = "safety.geofence={x_m: [-2, 2], y_m: [-2, 2], z_max_m: 2.5, margin_m: 0.2}"


def fence() -> Geofence:
    return Geofence(-2.0, 2.0, -1.5, 1.5, 2.5, margin_m=0.2)


def test_breach_names_the_bound_crossed() -> None:
    f = fence()
    assert f.breach(0.0, 0.0, 1.0) is None
    assert f.breach(2.0, 1.5, 2.5) is None  # on the edge is inside
    assert f.breach(2.134, 0.0) == "x = 2.134 m > 2 m"
    assert f.breach(0.0, -1.6) == "y = -1.600 m < -1.5 m"
    assert f.breach(0.0, 0.0, 2.6) == "z = 2.600 m > 2.5 m"
    assert f.breach(0.0, 0.0) is None  # no z: ground robots have no ceiling
    assert f.breach(math.nan, 0.0) is not None  # a NaN position is never "inside"
    assert f.breach(1.9, 0.0, inset_m=0.2) == "x = 1.900 m > 1.8 m"  # the soft box


def test_outside_mask_ignores_untracked_rows() -> None:
    xy = np.array([[0.0, 0.0], [2.1, 0.0], [0.0, -1.51], [math.nan, math.nan], [-2.0, 1.5]])
    assert fence().outside(xy).tolist() == [False, True, True, False, False]


def test_hold_inside_stops_the_reference_at_the_soft_edge() -> None:
    f = fence()
    z_ref = np.zeros((3, 4, 4))
    z_ref[0, :, 0] = [1.6, 1.7, 1.8, 1.9]  # crosses x = 1.8 at its last point
    z_ref[0, :, 2] = 5.0
    z_ref[1, :, 1] = -1.4  # beyond y = -1.3 everywhere
    z_ref[1, :, 3] = -1.0
    z_ref[2, :, :] = 0.5  # inside
    inside = z_ref[2].copy()
    moved = f.hold_inside(z_ref)
    assert moved.tolist() == [True, True, False]
    assert z_ref[0, :, 0].tolist() == [1.6, 1.7, 1.8, 1.8]
    assert z_ref[0, :, 2].tolist() == [5.0, 5.0, 5.0, 0.0]  # no velocity pulling past the edge
    assert np.all(z_ref[1, :, 1] == -1.3) and np.all(z_ref[1, :, 3] == 0.0)
    assert np.array_equal(z_ref[2], inside)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((2.0, -2.0, -1.0, 1.0, 2.0), "x_m [2, -2] must be wider than twice margin_m"),
        ((-1.0, 1.0, -0.1, 0.1, 2.0), "y_m [-0.1, 0.1] must be wider than twice margin_m"),
        ((-1.0, 1.0, -1.0, 1.0, 0.1), "z_max_m (0.1) must be above margin_m"),
        ((-1.0, math.inf, -1.0, 1.0, 2.0), "must be finite"),
    ],
)
def test_a_box_that_cannot_hold_anything_is_refused(args: tuple[float, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        Geofence(*args)


def test_the_lab_fence_accepts_the_paper_experiments() -> None:
    for name in ("paper_case1_severe.yaml", "paper_case2_degraded.yaml"):
        cfg = load_config(EXP / name, [LAB])
        assert cfg.safety.geofence is not None and cfg.safety.geofence.x_m == (-2.0, 2.0)
    # six robots on a 0.9 m hexagon about the leader's circle reach y = -1.80 m: a 4 m lab with a
    # 0.2 m margin is too small (the check says which slot, where), a 5 m one is not
    with pytest.raises(ConfigError, match=r"formation.followers.f5: this slot leaves .* y = -1.802 m < -1.8 m"):
        load_config(EXP / "hexagon_nominal.yaml", [LAB])
    load_config(EXP / "hexagon_nominal.yaml", [LAB.replace("-2, 2", "-2.5, 2.5")])


def _issues(overrides: list[str]) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as exc:
        load_config(EXP / "paper_case1_severe.yaml", overrides)
    return exc.value.issues


def test_a_plan_leaving_the_fence_is_refused_before_anything_starts() -> None:
    # the circle (radius 0.7 about the origin) and f1's slot (0.75 m at 120°) reach y = 1.35 m
    issues = dict(_issues(["safety.geofence={x_m: [-2, 2], y_m: [-1.4, 1.4], z_max_m: 2.5, margin_m: 0.2}"]))
    assert set(issues) == {"formation.followers.f1", "formation.followers.f2", "formation.shapes.1[0]"}
    assert "this slot leaves safety.geofence (x ∈ [-2, 2] m, y ∈ [-1.4, 1.4] m" in issues["formation.followers.f1"]
    assert "y = 1.2" in issues["formation.followers.f1"] or "y = 1.3" in issues["formation.followers.f1"]
    # the leader's own path
    issues = dict(_issues(["safety.geofence={x_m: [-0.6, 2], y_m: [-2, 2], z_max_m: 2.5, margin_m: 0.0}"]))
    assert "the leader's path leaves" in issues["trajectory.path"] and "x = -0.6" in issues["trajectory.path"]
    assert "vehicles[1].initial_pose" in issues  # f1 starts at x = -1.1
    assert "'f1' starts outside" in issues["vehicles[1].initial_pose"]
    # the take-off, against the ceiling less the margin
    issues = dict(_issues(["safety.geofence={x_m: [-2, 2], y_m: [-2, 2], z_max_m: 1.1, margin_m: 0.2}"]))
    assert issues == {
        "trajectory.takeoff_height_m": "1 m is above the ceiling of safety.geofence (x ∈ [-2, 2] m, y ∈ [-2, 2] m, "
        "z ≤ 1.1 m, margin 0.2 m) less its margin"
    }


def test_a_malformed_fence_is_refused_naming_it() -> None:
    issues = _issues(["safety.geofence={x_m: [2, -2], y_m: [-2, 2], z_max_m: 2.5}"])
    assert [p for p, _ in issues] == ["safety.geofence"]
    assert "x_m [2, -2] must be wider than twice margin_m" in issues[0][1]
    issues = _issues(["safety.geofence={x_m: [-2, 2], z_max_m: 2.5}"])
    assert [p for p, _ in issues] == ["safety.geofence.y_m"]


def test_miswiring_only_ground_robots() -> None:
    issues = dict(_issues(["simulation.miswired=[{vehicle: leader, t_s: 3}, {vehicle: f9}]"]))
    assert issues == {
        "simulation.miswired[0].vehicle": "'leader' is not a ground robot",
        "simulation.miswired[1].vehicle": "no vehicle named 'f9'",
    }


def test_the_supervisor_removes_a_follower_it_is_told_to_and_reassigns() -> None:
    s = SupervisorSettings(leader="uav")
    lib = ShapeLibrary()
    state = initial_state(s, ["ugv1", "ugv2"], lib)
    positions = {"ugv1": np.array([-0.5, 0.6]), "ugv2": np.array([2.1, -0.4])}
    out = {"ugv2": CAUSE_GEOFENCE}
    state, dec = supervisor_step(s, state, 3.0, [], {}, {}, positions, (0.0, 0.0, 0.0), lib, removals=out)
    assert [d.decision for d in dec] == ["reassign"]
    assert dict(dec[0].removed) == {"ugv2": CAUSE_GEOFENCE} and dec[0].cause == CAUSE_GEOFENCE
    assert state.status("ugv2") == "removed" and state.vehicles["ugv2"].cause == CAUSE_GEOFENCE
    assert dict(state.slot_map) == {"ugv1": Slot(0.75, 90.0)}
    # a removed vehicle is not removed again
    state, dec = supervisor_step(s, state, 3.02, [], {}, {}, positions, (0.0, 0.0, 0.0), lib, removals=out)
    assert dec == ()


def test_preflight_shows_where_each_vehicle_stands() -> None:
    cfg = load_config(EXP / "paper_case1_severe.yaml", [LAB])
    rows = place_checks(
        cfg,
        {
            "leader": (-0.56, 0.45, 0.01),  # on its mark
            "f1": (-0.5, 0.98, 0.0),  # 0.6 m from its initial pose
            "f2": (-1.1, -2.05, 0.0),  # outside the fence (and far from its mark)
        },
    )
    got = {(r.check, r.subject): (r.ok, r.detail) for r in rows}
    assert got[("start", "leader")] == (True, "0.01 m from its initial_pose (-0.5652, 0.4467) m")
    assert got[("fence", "leader")] == (True, "at (-0.56, 0.45, 0.01) m, inside")
    ok, detail = got[("start", "f1")]
    assert not ok and detail.startswith("0.60 m from its initial_pose (-1.1, 0.98) m (> 0.3 m)")
    assert got[("fence", "f1")][0]
    assert got[("fence", "f2")] == (False, "at (-1.10, -2.05, 0.00) m, outside: y = -2.050 m < -2 m")
    # without a fence: only the start rows
    assert {r.check for r in place_checks(load_config(EXP / "paper_case1_severe.yaml"), {"f1": (-1.1, 0.98, 0)})} == {
        "start"
    }
