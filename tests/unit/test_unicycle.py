"""Unicycle simulator (paper Eqs. 5–7): hand-derived motions, loss of effectiveness, clamping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground_station.params import UnicycleParams
from sim_backends.unicycle import UnicycleBackend, wrap_angle

P = UnicycleParams()  # r = 0.05 m, h = 0.12 m, wheel limit 12 rad/s


def run(sim: UnicycleBackend, t_s: float, dt_s: float) -> None:
    for _ in range(round(t_s / dt_s)):
        sim.step(dt_s)


def test_straight_line_equal_wheels() -> None:
    # heading 30°, both wheels 8 rad/s for 2.5 s: distance r ω t = 0.05 * 8 * 2.5 = 1.0 m along the heading
    sim = UnicycleBackend(P, np.array([[0.2, -0.1, math.radians(30.0)]]))
    sim.set_wheels(0, 8.0, 8.0)
    run(sim, 2.5, 0.01)
    expected = np.array([0.2 + math.cos(math.radians(30.0)), -0.1 + math.sin(math.radians(30.0))])
    np.testing.assert_allclose(sim.pose[0, :2], expected, atol=1e-12)
    assert sim.pose[0, 2] == pytest.approx(math.radians(30.0), abs=1e-12)
    assert sim.v_mps[0] == pytest.approx(0.4)
    assert sim.omega_radps[0] == pytest.approx(0.0)


def test_spin_in_place() -> None:
    # ω_R = −ω_L = 6 rad/s: v = 0, ω = r (12) / (2h) = 0.05 * 12 / 0.24 = 2.5 rad/s
    sim = UnicycleBackend(P, np.array([[1.0, 2.0, 0.0]]))
    sim.set_wheels(0, 6.0, -6.0)
    run(sim, 0.5, 0.001)
    assert sim.omega_radps[0] == pytest.approx(2.5)
    assert sim.v_mps[0] == pytest.approx(0.0)
    np.testing.assert_allclose(sim.pose[0, :2], [1.0, 2.0], atol=1e-12)
    assert sim.pose[0, 2] == pytest.approx(1.25, abs=1e-9)


def test_circle_closes_with_radius_v_over_omega() -> None:
    # ω_R = 10, ω_L = 6: v = 0.05*16/2 = 0.4 m/s, ω = 0.05*4/0.24 = 5/6 rad/s, R = v/ω = 0.48 m
    v, om = 0.4, 0.05 * 4.0 / 0.24
    radius = v / om
    period = 2.0 * math.pi / om
    for n_steps in (7, 5000):  # exact arc integration: the step size does not matter
        sim = UnicycleBackend(P, np.array([[0.0, 0.0, 0.0]]))
        sim.set_wheels(0, 10.0, 6.0)
        seen = []
        for _ in range(n_steps):
            sim.step(period / n_steps)
            seen.append(sim.pose[0, :2].copy())
        np.testing.assert_allclose(sim.pose[0, :2], [0.0, 0.0], atol=1e-9)
        pts = np.array(seen)
        # every point lies on the circle centred at (0, R) (left turn from heading 0)
        np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1] - radius), radius, atol=1e-9)


def test_single_big_step_equals_many_small_steps() -> None:
    a = UnicycleBackend(P, np.array([[0.3, 0.4, 2.0]]))
    b = UnicycleBackend(P, np.array([[0.3, 0.4, 2.0]]))
    for sim in (a, b):
        sim.set_wheels(0, -3.0, 7.5)
    a.step(1.7)
    run(b, 1.7, 0.0017)
    np.testing.assert_allclose(a.pose, b.pose, atol=1e-9)


def test_loss_of_effectiveness_scales_left_wheel_to_62_percent() -> None:
    sim = UnicycleBackend(P, np.zeros((1, 3)))
    sim.set_wheels(0, 10.0, 10.0)
    sim.set_loss(0, 0.0, 0.38)
    np.testing.assert_allclose(sim.wheel_actual_radps[0], [10.0, 6.2])
    np.testing.assert_allclose(sim.wheel_cmd[0], [10.0, 10.0])  # the command itself is untouched
    sim.step(0.01)
    # v = r (10 + 6.2)/2 = 0.405 m/s, ω = r (10 − 6.2)/(2h) = 0.7916… rad/s (turns toward the weak wheel's side)
    assert sim.v_mps[0] == pytest.approx(0.05 * 16.2 / 2.0)
    assert sim.omega_radps[0] == pytest.approx(0.05 * 3.8 / 0.24)
    # equal loss on both wheels: same path, 62 % of the speed
    sim2 = UnicycleBackend(P, np.zeros((1, 3)))
    sim2.set_wheels(0, 10.0, 10.0)
    sim2.set_loss(0, 0.38, 0.38)
    sim2.step(1.0)
    assert sim2.pose[0, 0] == pytest.approx(0.62 * 0.5)


def test_clamping_and_nan() -> None:
    sim = UnicycleBackend(P, np.zeros((2, 3)))
    sim.set_wheels(0, 50.0, -1e9)
    np.testing.assert_array_equal(sim.wheel_cmd[0], [12.0, -12.0])
    sim.set_wheels(1, float("nan"), 3.0)
    np.testing.assert_array_equal(sim.wheel_cmd[1], [0.0, 3.0])
    sim.set_all_wheels(np.array([[float("inf"), 5.0], [-13.0, float("nan")]]))
    np.testing.assert_array_equal(sim.wheel_cmd, [[0.0, 5.0], [-12.0, 0.0]])
    sim.set_loss(0, 1.7, float("nan"))
    np.testing.assert_array_equal(sim.gamma[0], [1.0, 0.0])
    sim.step(0.1)
    assert np.all(np.isfinite(sim.pose))
    sim.stop(1)
    np.testing.assert_array_equal(sim.wheel_cmd[1], [0.0, 0.0])


def test_vectorised_robots_with_own_params() -> None:
    small = UnicycleParams(wheel_radius_m=0.02, half_track_m=0.05, wheel_speed_max_radps=20.0)
    sim = UnicycleBackend([P, small, P], np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2], [0.0, 1.0, math.pi]]))
    sim.set_all_wheels(np.array([[4.0, 4.0], [15.0, 15.0], [30.0, 30.0]]))
    np.testing.assert_array_equal(sim.wheel_cmd[2], [12.0, 12.0])
    sim.step(1.0)
    np.testing.assert_allclose(sim.pose[:, :2], [[0.2, 0.0], [1.0, 0.3], [-0.6, 1.0]], atol=1e-12)


def test_poses_quaternion_and_heading_wrap() -> None:
    sim = UnicycleBackend(P, np.array([[0.5, -0.5, 3.0], [0.0, 0.0, -7.0]]))
    assert sim.pose[1, 2] == pytest.approx(float(wrap_angle(-7.0)))
    sim.set_wheels(0, 6.0, -6.0)  # ω = 2.5 rad/s: 3 + 0.25 wraps past π
    sim.step(0.1)
    assert -math.pi <= sim.pose[0, 2] < math.pi
    assert sim.pose[0, 2] == pytest.approx(3.25 - 2 * math.pi)
    pos, quat = sim.poses()
    assert pos.shape == (2, 3) and quat.shape == (2, 4)
    np.testing.assert_array_equal(pos[:, 2], 0.0)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0)
    yaw = 2.0 * np.arctan2(quat[:, 2], quat[:, 3])
    np.testing.assert_allclose(wrap_angle(yaw - sim.pose[:, 2]), 0.0, atol=1e-12)
    np.testing.assert_array_equal(quat[:, :2], 0.0)


def test_bad_construction() -> None:
    with pytest.raises(ValueError):
        UnicycleBackend(P, np.zeros((2, 2)))
    with pytest.raises(ValueError):
        UnicycleBackend([P], np.zeros((2, 3)))
    with pytest.raises(ValueError):
        UnicycleBackend(P, np.full((1, 3), np.nan))
    sim = UnicycleBackend(P, np.zeros((1, 3)))
    with pytest.raises(ValueError):
        sim.step(0.0)


def test_step_n_equals_repeated_steps_on_both_paths() -> None:
    rng = np.random.default_rng(4)
    pose0 = rng.uniform(-2.0, 2.0, (5, 3))
    wheels = rng.uniform(-12.0, 12.0, (5, 2))
    saved = UnicycleBackend.scalar_max_n
    try:
        for limit in (saved, 0):  # plain floats, then numpy
            UnicycleBackend.scalar_max_n = limit
            a, b = UnicycleBackend(P, pose0), UnicycleBackend(P, pose0)
            for sim in (a, b):
                sim.set_all_wheels(wheels)
                sim.set_loss(2, 0.0, 0.8)
            a.step_n(0.001, 250)
            run(b, 0.25, 0.001)
            np.testing.assert_allclose(a.pose, b.pose, atol=1e-12)
            np.testing.assert_allclose(a.v_mps, b.v_mps, atol=1e-15)
            np.testing.assert_allclose(a.omega_radps, b.omega_radps, atol=1e-15)
            assert a.t_s == b.t_s
    finally:
        UnicycleBackend.scalar_max_n = saved


def test_scalar_and_vectorised_paths_agree() -> None:
    rng = np.random.default_rng(5)
    pose0 = rng.uniform(-2.0, 2.0, (6, 3))
    sims = []
    saved = UnicycleBackend.scalar_max_n
    try:
        for limit in (saved, 0):
            UnicycleBackend.scalar_max_n = limit
            sims.append(UnicycleBackend(P, pose0))
    finally:
        UnicycleBackend.scalar_max_n = saved
    for _ in range(200):
        w = rng.uniform(-14.0, 14.0, (6, 2))
        w[0] = [3.0, 3.0]  # a straight line (ω = 0: the sinc limit)
        for sim in sims:
            for i in range(6):
                sim.set_wheels(i, w[i, 0], w[i, 1])
            sim.step_n(0.001, 5)
    a, b = sims
    np.testing.assert_allclose(a.pose, b.pose, atol=1e-12)
    assert np.all(a.pose[:, 2] >= -math.pi) and np.all(a.pose[:, 2] < math.pi)


def test_set_wheels_writes_one_row_and_counts_negative_indices_from_the_end() -> None:
    sim = UnicycleBackend(UnicycleParams(wheel_speed_max_radps=10.0), np.zeros((3, 3)))
    sim.set_wheels(-1, 20.0, -3.0)
    sim.set_wheels(0, math.nan, math.inf)
    np.testing.assert_array_equal(sim.wheel_cmd, [[0.0, 0.0], [0.0, 0.0], [10.0, -3.0]])
    with pytest.raises(IndexError):
        sim.set_wheels(3, 1.0, 1.0)
    empty = UnicycleBackend([], np.zeros((0, 3)))  # an empty team is still a team
    empty.step_n(0.001, 5)
    assert empty.pose.shape == (0, 3)
