"""Leader trajectory: take-off profile, path geometry, derivative consistency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground_station.config import TrajectoryConfig
from ground_station.trajectory import LeaderTrajectory


def traj(path: dict, **kw: float) -> LeaderTrajectory:
    cfg = TrajectoryConfig.model_validate({"path": path, **kw})
    return LeaderTrajectory(cfg, (-0.5, 0.5))


def test_takeoff_is_smooth_and_reaches_height() -> None:
    t = traj({"type": "hover"}, takeoff_height_m=1.0, takeoff_start_s=1.0, takeoff_duration_s=4.0)
    assert t.at(0.5).pos_m == (-0.5, 0.5, 0.0)
    assert t.at(3.0).pos_m[2] == pytest.approx(0.5)
    assert t.at(5.0).pos_m[2] == pytest.approx(1.0)
    assert t.at(1.0).vel_mps[2] == pytest.approx(0.0)
    assert t.at(5.0).vel_mps[2] == pytest.approx(0.0, abs=1e-9)


def test_circle_radius_speed_and_centripetal_acceleration() -> None:
    t = traj({"type": "circle", "center_m": [0.0, 0.0], "radius_m": 0.8, "speed_mps": 0.1, "laps": 1})
    # mid-path, at cruise speed, on the circle
    s = t.cfg.path_start_s + t.path_duration_s / 2
    r = t.at(s)
    assert math.hypot(r.pos_m[0], r.pos_m[1]) == pytest.approx(0.8, abs=1e-9)
    assert math.hypot(r.vel_mps[0], r.vel_mps[1]) == pytest.approx(0.1, abs=1e-9)
    acc = np.array(r.acc_mps2[:2])
    assert np.linalg.norm(acc) == pytest.approx(0.1**2 / 0.8, rel=1e-6)
    assert float(acc @ np.array(r.pos_m[:2])) < 0  # points to the centre


@pytest.mark.parametrize(
    "path",
    [
        {"type": "line", "end_m": [1.0, -1.0], "speed_mps": 0.2},
        {"type": "waypoints", "points_m": [[0.0, 0.0], [1.0, 0.5], [0.5, -1.0]], "speed_mps": 0.15, "loop": True},
        {"type": "circle", "center_m": [0.3, 0.0], "radius_m": 0.6, "speed_mps": 0.1, "direction": "cw"},
    ],
)
def test_velocity_is_derivative_of_position(path: dict) -> None:
    t = traj(path)
    h = 1e-4
    for s in np.linspace(t.cfg.path_start_s + 0.5, t.end_s - 0.5, 40):
        p0, p1 = np.array(t.at(s - h).pos_m), np.array(t.at(s + h).pos_m)
        np.testing.assert_allclose((p1 - p0) / (2 * h), t.at(s).vel_mps, atol=2e-3)
    # ends at rest at the end of the path
    assert np.linalg.norm(t.at(t.end_s + 1).vel_mps) == pytest.approx(0.0)


def test_speed_never_exceeds_cruise() -> None:
    t = traj({"type": "line", "end_m": [3.0, 0.5], "speed_mps": 0.3})
    speeds = [math.hypot(*t.at(s).vel_mps[:2]) for s in np.linspace(0, t.end_s + 2, 500)]
    assert max(speeds) <= 0.3 + 1e-12
