"""Accommodation of a degraded wheel: its command is divided by its known effectiveness 1 − γ."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ground_station.config import load_config
from ground_station.control.ugv import FlState, FormationMpc, MpcSettings, ugv_control_step
from ground_station.coordinator import TeamCoordinator
from ground_station.messages import FaultReport
from ground_station.params import UnicycleParams

PAPER = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_nominal.yaml"
P = UnicycleParams()  # r = 0.05 m, h = 0.12 m, wheel limit 12 rad/s


def achieved(wheels: np.ndarray, eff: np.ndarray) -> tuple[float, float]:
    """(v, ω) the robot really gets from its wheel setpoints with effectiveness ``eff``."""
    wr, wl = wheels[0, 0] * eff[0], wheels[0, 1] * eff[1]
    r, h = P.wheel_radius_m, P.half_track_m
    return r * (wr + wl) / 2, r * (wr - wl) / (2 * h)


def step(eff: np.ndarray | None, u: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    mpc = FormationMpc(MpcSettings(), 1)
    z_ref = np.zeros((1, mpc.settings.horizon, 4))
    out = ugv_control_step(
        mpc,
        FlState.zeros(1),
        np.zeros((1, 2)),
        np.zeros((1, 2)),
        np.zeros(1),
        z_ref,
        P,
        u_filter=lambda _: np.array([u]),
        effectiveness=None if eff is None else eff[None, :],
    )
    return out.wheels_radps, out.twist


def test_turn_in_place_with_a_weak_wheel_does_not_drive_the_robot() -> None:
    eff = np.array([0.55, 1.0])  # right wheel at 55 %
    nominal_wheels, nominal_twist = step(None, (0.0, 0.05))  # at rest, acceleration to the left: turn in place
    assert nominal_twist[0, 0] == pytest.approx(0.0) and nominal_twist[0, 1] > 0
    v_uncomp, _ = achieved(nominal_wheels, eff)
    assert abs(v_uncomp) > 0.01  # the nominal command drives a degraded robot sideways into its turn
    wheels, twist = step(eff, (0.0, 0.05))
    v, om = achieved(wheels, eff)
    assert v == pytest.approx(0.0, abs=1e-12) and om == pytest.approx(nominal_twist[0, 1])
    assert twist[0] == pytest.approx([v, om])  # the returned twist is the achieved one
    assert np.all(np.abs(wheels) <= P.wheel_speed_max_radps + 1e-12)


def test_saturated_compensation_keeps_the_curvature() -> None:
    eff = np.array([1.0, 0.3])
    mpc = FormationMpc(MpcSettings(), 1)
    out = ugv_control_step(
        mpc,
        FlState(np.array([0.5])),
        np.zeros((1, 2)),
        np.array([[0.5, 0.0]]),
        np.zeros(1),
        np.zeros((1, mpc.settings.horizon, 4)),
        P,
        u_filter=lambda _: np.array([[0.0, 0.2]]),
        effectiveness=eff[None, :],
    )
    assert np.max(np.abs(out.wheels_radps)) == pytest.approx(P.wheel_speed_max_radps)
    v, om = achieved(out.wheels_radps, eff)
    assert out.twist[0] == pytest.approx([v, om])
    assert out.fl_state.xi_mps[0] == pytest.approx(v)  # ξ is the speed the robot really has


def test_coordinator_effectiveness_from_the_fdd_reports() -> None:
    cfg = load_config(PAPER)
    coord = TeamCoordinator(cfg, ["f1", "f2"], "leader")
    assert coord.wheel_effectiveness().tolist() == [[1.0, 1.0], [1.0, 1.0]]
    coord.on_message(FaultReport("f1", 1.0, (0.02, 0.0)), 1.0)  # FDD noise: no compensation
    coord.on_message(FaultReport("f2", 1.0, (0.0, 0.38)), 1.0)
    coord.control_tick(1.0, 0.02, np.array([[-1.1, 0.98], [-1.1, 0.0]]), {}, (0.0, 0.0, 0.0))
    assert coord.wheel_effectiveness() == pytest.approx(np.array([[1.0, 1.0], [1.0, 0.62]]))
    coord.on_message(FaultReport("f2", 1.02, (0.0, 0.97)), 1.02)
    coord.control_tick(1.02, 0.02, np.array([[-1.1, 0.98], [-1.1, 0.0]]), {}, (0.0, 0.0, 0.0))
    assert coord.wheel_effectiveness()[1] == pytest.approx([1.0, 0.3])  # never below 1 − γ̂


def test_deadlock_escape_keeps_its_side() -> None:
    # f1 at rest right behind f2 (at the barrier), its nominal input straight at f2 with a tiny
    # sideways part that flips sign every tick (noise): the escape must pick one side and keep it.
    cfg = load_config(PAPER, ["ftcc.collision.cbf=true"])
    coord = TeamCoordinator(cfg, ["f1", "f2"], "leader")
    rate = cfg.controller.rate_hz
    pos = np.array([[0.0, 0.0], [0.45, 0.0]])
    vel = np.zeros((2, 2))
    sides = []
    for k in range(int((coord.DEADLOCK_S + coord.ESCAPE_S) * rate) + 5):
        u = np.array([[1.0, 1e-3 * (-1) ** k], [0.0, 0.0]])
        out = coord.filter_accelerations(pos, vel, u)
        if abs(out[0, 1]) > 0.05:
            sides.append(np.sign(out[0, 1]))
    assert coord.deadlock_escapes == 1
    assert len(sides) >= coord.ESCAPE_S * rate - 2 and len(set(sides)) == 1
