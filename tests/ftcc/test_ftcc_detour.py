"""Deadlock escape of the CBF filter: a survivor blocked by stopped robots goes around them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ground_station.config import load_config
from ground_station.coordinator import TeamCoordinator
from ground_station.ftcc.supervisor import VehicleState

HEXAGON = Path(__file__).resolve().parents[2] / "config" / "experiments" / "hexagon_nominal.yaml"
NAMES = ["f1", "f2", "f3", "f4", "f5", "f6"]


def slot_goals(coord: TeamCoordinator) -> np.ndarray:
    slots = coord.slots_array()  # leader at the origin, heading 0
    return slots[:, :1] * np.stack([np.cos(slots[:, 1]), np.sin(slots[:, 1])], axis=1)


def simulate(
    coord: TeamCoordinator, pos: np.ndarray, seconds: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Double integrators (the feedback-linearised robots) under a PD input toward their slots (the
    MPC's part), through the coordinator's filter; the removed ones stand still. Returns the
    positions over time (k, n, 2), the goals (n, 2) and the active mask."""
    dt = 1.0 / coord.cfg.controller.rate_hz
    goals = slot_goals(coord)
    active = coord.active_mask()
    vel = np.zeros_like(pos)
    out = []
    for _ in range(round(seconds / dt)):
        u = np.where(active[:, None], 1.0 * (goals - pos) - 1.5 * vel, 0.0)
        norm = np.maximum(np.hypot(u[:, 0], u[:, 1]) / 0.5, 1.0)  # |u| <= 0.5 m/s²
        a = coord.filter_accelerations(pos, vel, u / norm[:, None])
        a = np.where(active[:, None], a, 0.0)
        pos = pos + vel * dt + 0.5 * a * dt**2
        vel = vel + a * dt
        out.append(pos.copy())
    return np.array(out), goals, active


def test_a_survivor_goes_around_two_stopped_robots_too_close_to_pass_between() -> None:
    # f2 and f3 stopped 0.82 m apart (a robot needs 2 × 0.45 m to pass between them), square across
    # the straight way of f1 to its slot; f4..f6 sit at their slots. The fixed 60° turn for 2 s that
    # the escape was took f1 from one stopped robot to the other and back (campaign seed 1055, cbf).
    cfg = load_config(HEXAGON)
    assert cfg.ftcc.collision.cbf and not cfg.ftcc.collision.impedance  # the default
    coord = TeamCoordinator(cfg, NAMES, "leader")
    vehicles = dict(coord.state.vehicles)
    vehicles["f2"] = VehicleState(health="removed")
    vehicles["f3"] = VehicleState(health="removed")
    coord.state = replace(coord.state, vehicles=MappingProxyType(vehicles))
    goals = slot_goals(coord)
    g1 = goals[0]  # f1's slot: (0.9 m, 30°)
    pos = goals.copy()
    pos[0] = g1 + np.array([-1.6, 0.0])
    pos[1] = (g1[0] - 0.8, g1[1] + 0.41)
    pos[2] = (g1[0] - 0.8, g1[1] - 0.41)
    traj, _, _ = simulate(coord, pos, 40.0)
    err = np.hypot(*(traj[:, 0] - g1).T)
    rate = round(cfg.controller.rate_hz)
    assert err[-5 * rate :].max() < 0.03, err[-1]  # there and staying, as the campaign's criterion
    for j in (1, 2):
        assert np.hypot(*(traj[:, 0] - traj[:, j]).T).min() >= 0.4
    assert coord.deadlock_escapes <= 2


def test_a_survivor_behind_a_stopped_robot_goes_around_it_once() -> None:
    # f1 coming in from outside the hexagon, the stopped f2 right on its straight way to its slot: one
    # detour takes it around, and ends there.
    cfg = load_config(HEXAGON)
    coord = TeamCoordinator(cfg, NAMES, "leader")
    vehicles = dict(coord.state.vehicles)
    vehicles["f2"] = VehicleState(health="removed")
    coord.state = replace(coord.state, vehicles=MappingProxyType(vehicles))
    goals = slot_goals(coord)
    g1 = goals[0]
    out = g1 / np.hypot(*g1)
    pos = goals.copy()
    pos[1] = g1 + 0.8 * out
    pos[0] = g1 + 1.3 * out
    traj, _, _ = simulate(coord, pos, 30.0)
    assert np.hypot(*(traj[-1, 0] - g1)) < 0.03
    assert np.hypot(*(traj[:, 0] - traj[:, 1]).T).min() >= 0.4
    assert coord.deadlock_escapes == 1
