"""Simulated quadrotor (paper Eqs. 2–4): hand-derived checks of the dynamics, contact and outputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from ground_station.params import QuadrotorParams
from sim_backends.quadrotor import QuadrotorBackend, euler_to_quat_xyzw

P = QuadrotorParams()
DT = 0.001


def hovering(z_m: float = 1.0, yaw_rad: float = 0.0, n: int = 1) -> QuadrotorBackend:
    """n quadrotors at height z with the motors at steady hover level and hover PWM commanded."""
    sim = QuadrotorBackend(P, np.tile([0.0, 0.0, z_m], (n, 1)), np.full(n, yaw_rad), motor_level0=P.hover_pwm)
    for i in range(n):
        sim.set_pwm(i, [P.hover_pwm] * 4)
    return sim


def run(sim: QuadrotorBackend, t_s: float, dt_s: float = DT) -> None:
    for _ in range(round(t_s / dt_s)):
        sim.step(dt_s)


def test_hover_pwm_value() -> None:
    assert P.hover_pwm == pytest.approx(1.4 * 9.81 / (4 * 120.0))
    assert P.hover_pwm == pytest.approx(0.0286, abs=1e-4)


def test_hover_pwm_holds_altitude() -> None:
    sim = hovering(1.0)
    run(sim, 5.0)
    st = sim.state_of(0)
    assert st.pos_m == pytest.approx((0.0, 0.0, 1.0), abs=1e-9)
    assert st.vel_mps == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert st.euler_rad == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert st.motor_level == pytest.approx((P.hover_pwm,) * 4, abs=1e-15)
    assert sim.t_s == pytest.approx(5.0)
    assert not st.on_ground


def test_free_fall_follows_half_g_t_squared() -> None:
    sim = QuadrotorBackend(P, [[0.3, -0.2, 1.0]], [0.5])
    sim.set_pwm(0, [0.0] * 4)
    t = 0.4
    run(sim, t)
    st = sim.state_of(0)
    assert st.pos_m[2] == pytest.approx(1.0 - 0.5 * 9.81 * t * t, abs=1e-9)  # 0.2152 m
    assert st.vel_mps[2] == pytest.approx(-9.81 * t, abs=1e-9)
    assert st.pos_m[:2] == pytest.approx((0.3, -0.2), abs=1e-12)


def test_motor_lag_first_order() -> None:
    sim = QuadrotorBackend(P, [[0.0, 0.0, 0.0]], [0.0])
    sim.set_pwm(0, [0.03, 0.02, 0.01, 0.0])
    run(sim, 0.1)
    expected = np.array([0.03, 0.02, 0.01, 0.0]) * (1.0 - math.exp(-15.0 * 0.1))
    np.testing.assert_allclose(sim.motor_level[0], expected, atol=1e-12)


@pytest.mark.parametrize(
    ("delta", "axis", "inertia"),
    [
        # F1 > F2: Uθ = L (F1 − F2) > 0, pitch accelerates positive
        ((+1, -1, 0, 0), 1, P.jyy_kgm2),
        # F3 > F4: Uφ = L (F3 − F4) > 0, roll accelerates positive
        ((0, 0, +1, -1), 0, P.jxx_kgm2),
    ],
)
def test_pair_asymmetry_gives_eq3_torque(delta: tuple[int, int, int, int], axis: int, inertia: float) -> None:
    dv = 0.002  # PWM units: ΔF = K·dv = 0.24 N per motor
    sim = hovering(2.0)
    levels = P.hover_pwm + dv * np.array(delta, dtype=float)
    sim.motor_level[0] = levels
    sim.set_pwm(0, levels)
    t = 0.05
    run(sim, t)
    torque = P.arm_m * 2 * P.k_thrust_n * dv  # L (F_a − F_b) = 0.2 · 0.48 = 0.096 N·m
    acc = torque / inertia  # 3.2 rad/s²
    st = sim.state_of(0)
    assert st.euler_rate_radps[axis] == pytest.approx(acc * t, rel=1e-9)
    assert st.euler_rad[axis] == pytest.approx(0.5 * acc * t * t, rel=1e-9)
    others = [a for a in range(3) if a != axis]
    for a in others:
        assert st.euler_rad[a] == pytest.approx(0.0, abs=1e-12)


def test_yaw_torque_sign_and_magnitude() -> None:
    dv = 0.0005
    sim = hovering(2.0)
    levels = P.hover_pwm + dv * np.array([1.0, 1.0, -1.0, -1.0])
    sim.motor_level[0] = levels
    sim.set_pwm(0, levels)
    t = 0.05
    run(sim, t)
    acc = P.k_yaw_nm * 4 * P.k_thrust_n * dv / P.jzz_kgm2  # K_yaw (ΣF12 − ΣF34) / Jzz = 24 rad/s²
    st = sim.state_of(0)
    assert st.euler_rate_radps[2] == pytest.approx(acc * t, rel=1e-9)
    assert st.euler_rad[:2] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert st.pos_m[2] == pytest.approx(2.0, abs=1e-9)  # total thrust unchanged


@pytest.mark.parametrize(
    ("euler", "acc"),
    [
        # pitch θ > 0 at ψ = 0: ẍ = sinθ cosφ Uz/M
        ((0.0, 0.1, 0.0), (math.sin(0.1) * 9.81, 0.0, math.cos(0.1) * 9.81 - 9.81)),
        # roll φ > 0 at ψ = 0: ÿ = −sinφ Uz/M
        ((0.1, 0.0, 0.0), (0.0, -math.sin(0.1) * 9.81, math.cos(0.1) * 9.81 - 9.81)),
        # roll φ > 0 at ψ = 90°: ẍ = sinψ sinφ Uz/M
        ((0.1, 0.0, math.pi / 2), (math.sin(0.1) * 9.81, 0.0, math.cos(0.1) * 9.81 - 9.81)),
    ],
)
def test_translational_acceleration_of_tilt(euler: tuple[float, float, float], acc: tuple[float, ...]) -> None:
    sim = hovering(2.0)
    sim.euler_rad[0] = euler
    h = 1e-4
    sim.step(h)
    np.testing.assert_allclose(sim.vel_mps[0] / h, acc, atol=1e-9)


def _eq2_rhs(t: float, x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eqs. 2–4 written out directly (reference for the integrator)."""
    phi, theta, psi = x[6:9]
    f = P.k_thrust_n * x[12:16]
    uz = f.sum()
    uphi = P.arm_m * (f[2] - f[3])
    utheta = P.arm_m * (f[0] - f[1])
    upsi = P.k_yaw_nm * (f[0] + f[1] - f[2] - f[3])
    s, c = np.sin, np.cos
    d = np.empty(16)
    d[0:3] = x[3:6]
    d[3] = (s(psi) * s(phi) + c(psi) * s(theta) * c(phi)) * uz / P.mass_kg
    d[4] = (s(psi) * s(theta) * c(phi) - c(psi) * s(phi)) * uz / P.mass_kg
    d[5] = -P.gravity_mps2 + c(theta) * c(phi) * uz / P.mass_kg
    d[6:9] = x[9:12]
    d[9:12] = (uphi / P.jxx_kgm2, utheta / P.jyy_kgm2, upsi / P.jzz_kgm2)
    d[12:16] = P.motor_bw_radps * (u - x[12:16])
    return d


def test_matches_reference_integration_of_eq2() -> None:
    """1 s of random piecewise-constant PWM (20 ms segments) vs a tight DOP853 solution of Eq. 2–4."""
    rng = np.random.default_rng(7)
    sim = QuadrotorBackend(P, [[0.5, -0.5, 20.0]], [0.3], motor_level0=P.hover_pwm)
    x = sim.state[0].copy()
    peak = np.zeros(3)
    for _ in range(50):
        d = rng.uniform(-0.002, 0.002, 3)  # pitch pair, roll pair, yaw
        u = P.hover_pwm + np.array([d[0], -d[0], d[1], -d[1]]) + 0.05 * d[2] * np.array([1, 1, -1, -1])
        sim.set_pwm(0, u)
        run(sim, 0.02)
        sol = solve_ivp(_eq2_rhs, (0.0, 0.02), x, method="DOP853", rtol=1e-12, atol=1e-13, args=(u,))
        x = sol.y[:, -1]
        peak = np.maximum(peak, np.abs(x[6:9]))
    assert np.all(peak > 0.1)  # roll, pitch and yaw were all exercised (0.13, 0.23, 0.41 rad)
    np.testing.assert_allclose(sim.state[0], x, rtol=0.0, atol=1e-10)  # agrees to ≈ 3e-13


def test_vehicles_are_independent() -> None:
    sims = [hovering(1.0) for _ in range(2)]
    many = hovering(1.0, n=2)
    cmds = ([0.03, 0.028, 0.029, 0.0285], [0.027, 0.0286, 0.03, 0.026])
    for i, c in enumerate(cmds):
        sims[i].set_pwm(0, c)
        many.set_pwm(i, c)
    for _ in range(300):
        many.step(DT)
        for s in sims:
            s.step(DT)
    for i in range(2):
        np.testing.assert_allclose(many.state[i], sims[i].state[0], atol=1e-14)


# --------------------------------------------------------------------------- outputs


@pytest.mark.parametrize(
    ("euler", "quat"),
    [
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
        ((0.0, 0.0, math.pi / 2), (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5))),
        ((math.pi / 2, 0.0, 0.0), (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))),
        ((0.0, math.pi / 2, 0.0), (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))),
        ((0.0, 0.0, math.pi), (0.0, 0.0, 1.0, 0.0)),
    ],
)
def test_quaternion_of_known_euler(euler: tuple[float, float, float], quat: tuple[float, ...]) -> None:
    np.testing.assert_allclose(euler_to_quat_xyzw(np.array(euler)), quat, atol=1e-15)


def test_quaternion_is_zyx_and_matches_thrust_direction() -> None:
    rng = np.random.default_rng(3)
    euler = rng.uniform(-1.2, 1.2, (20, 3))
    q = euler_to_quat_xyzw(euler)
    ref = Rotation.from_euler("ZYX", euler[:, ::-1]).as_quat()  # intrinsic yaw, pitch, roll; xyzw
    np.testing.assert_allclose(q * np.sign(q[:, 3:4]), ref * np.sign(ref[:, 3:4]), atol=1e-14)
    # body z axis in the world equals Eq. 2's thrust direction
    phi, theta, psi = euler.T
    direction = np.stack(
        (
            np.sin(psi) * np.sin(phi) + np.cos(psi) * np.sin(theta) * np.cos(phi),
            np.sin(psi) * np.sin(theta) * np.cos(phi) - np.cos(psi) * np.sin(phi),
            np.cos(theta) * np.cos(phi),
        ),
        axis=1,
    )
    np.testing.assert_allclose(Rotation.from_quat(q).apply([0.0, 0.0, 1.0]), direction, atol=1e-14)


def test_poses_and_snapshot() -> None:
    sim = QuadrotorBackend(P, [[1.0, 2.0, 0.0], [3.0, 4.0, 0.5]], [0.0, math.pi / 2])
    pos, quat = sim.poses()
    assert pos.shape == (2, 3) and quat.shape == (2, 4)
    np.testing.assert_allclose(pos, [[1.0, 2.0, 0.0], [3.0, 4.0, 0.5]])
    np.testing.assert_allclose(quat[1], (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)), atol=1e-15)
    pos[0, 0] = 99.0  # a copy
    assert sim.pos_m[0, 0] == 1.0
    st = sim.state_of(1)
    assert st.pos_m == (3.0, 4.0, 0.5) and st.euler_rad == (0.0, 0.0, math.pi / 2)
    assert sim.state_of(0).on_ground and not st.on_ground
    with pytest.raises(AttributeError):
        st.pos_m = (0.0, 0.0, 0.0)  # type: ignore[misc]


# --------------------------------------------------------------------------- ground contact


def test_rests_on_ground_without_thrust() -> None:
    sim = QuadrotorBackend(P, [[0.2, 0.1, 0.0]], [0.4])
    run(sim, 1.0)
    st = sim.state_of(0)
    assert st.pos_m == (0.2, 0.1, 0.0) and st.vel_mps == (0.0, 0.0, 0.0)
    assert st.euler_rad == (0.0, 0.0, 0.4) and st.on_ground


def test_fall_stops_at_ground() -> None:
    sim = QuadrotorBackend(P, [[0.0, 0.0, 1.0]], [0.0])
    run(sim, 1.0)  # reaches the ground at t = √(2/g) = 0.45 s
    st = sim.state_of(0)
    assert st.pos_m[2] == 0.0 and st.vel_mps == (0.0, 0.0, 0.0)


def test_no_sliding_or_tipping_on_ground_below_lift_off() -> None:
    """Asymmetric PWM with total thrust below the weight: the vehicle sits still and level."""
    sim = QuadrotorBackend(P, [[0.0, 0.0, 0.0]], [0.0])
    sim.set_pwm(0, [0.05, 0.0, 0.04, 0.0])  # Uz = 120·0.09 = 10.8 N < M g = 13.7 N; large torques
    run(sim, 1.0)
    st = sim.state_of(0)
    assert st.pos_m == (0.0, 0.0, 0.0) and st.vel_mps == (0.0, 0.0, 0.0)
    assert st.euler_rad == (0.0, 0.0, 0.0) and st.euler_rate_radps == (0.0, 0.0, 0.0)
    assert st.motor_level[0] > 0.049  # motors spin as usual


def test_lifts_off_when_thrust_exceeds_weight() -> None:
    sim = QuadrotorBackend(P, [[0.0, 0.0, 0.0]], [0.0])
    u = 0.035  # Uz = 16.8 N > 13.73 N: net acceleration 2.19 m/s² at steady level
    sim.set_pwm(0, [u] * 4)
    run(sim, 2.0)
    st = sim.state_of(0)
    assert st.pos_m[2] > 0.5 * (4 * P.k_thrust_n * u / P.mass_kg - 9.81) * (2.0 - 0.3) ** 2 * 0.9
    assert st.pos_m[:2] == (0.0, 0.0)


# --------------------------------------------------------------------------- inputs


def test_pwm_saturation_and_nan() -> None:
    sim = QuadrotorBackend(P, [[0.0, 0.0, 0.0]], [0.0])
    sim.set_pwm(0, [-1.0, 0.1, math.nan, 0.02])
    np.testing.assert_array_equal(sim.pwm_cmd[0], [0.0, 0.05, 0.0, 0.02])
    sim.set_pwm(0, [math.inf, -math.inf, 0.05, 0.0])
    np.testing.assert_array_equal(sim.pwm_cmd[0], [0.05, 0.0, 0.05, 0.0])
    run(sim, 0.01)
    assert np.all(np.isfinite(sim.state))


def test_motor_effectiveness_scales_thrust() -> None:
    sim = hovering(5.0)
    sim.set_motor_effectiveness(0, [0.5, 0.5, 0.5, 0.5])
    np.testing.assert_allclose(sim.motor_effectiveness[0], 0.5)
    t = 0.2
    run(sim, t)
    # half the hover thrust: z̈ = −g/2
    assert sim.pos_m[0, 2] == pytest.approx(5.0 - 0.25 * 9.81 * t * t, abs=1e-9)


def test_constructor_validates_shapes() -> None:
    with pytest.raises(ValueError):
        QuadrotorBackend(P, [[0.0, 0.0, 0.0]], [0.0, 1.0])
    sim = QuadrotorBackend(P, [[0.0, 0.0, 0.0]], [0.0])
    with pytest.raises(ValueError):
        sim.step(0.0)


# --------------------------------------------------------------------------- code paths


def _random_flight(sim: QuadrotorBackend, seed: int, n_cmd: int = 100, steps_per_cmd: int = 20) -> None:
    """Random PWM every 20 ms (take-off from the ground, contact, a weak motor), advanced with step_n."""
    rng = np.random.default_rng(seed)
    for k in range(n_cmd):
        for i in range(sim.n):
            sim.set_pwm(i, rng.uniform(0.022, 0.036, 4) if k > 5 else rng.uniform(0.0, 0.03, 4))
        if k == 50:
            sim.set_motor_effectiveness(sim.n - 1, [0.6, 1.0, 1.0, 0.9])
        sim.step_n(DT, steps_per_cmd)


def test_scalar_and_vectorised_paths_agree() -> None:
    """The plain-float path (small teams) and the numpy path (large teams) are the same arithmetic."""
    start = [[0.0, 0.0, 0.0], [0.5, 0.2, 0.3], [0.0, 0.0, 5.0]]
    scalar = QuadrotorBackend(P, start, [0.1, 0.5, -2.0])
    assert scalar.n <= QuadrotorBackend.scalar_max_n
    saved = QuadrotorBackend.scalar_max_n
    try:
        QuadrotorBackend.scalar_max_n = 0
        vectorised = QuadrotorBackend(P, start, [0.1, 0.5, -2.0])
    finally:
        QuadrotorBackend.scalar_max_n = saved
    _random_flight(vectorised, 11)
    _random_flight(scalar, 11)
    assert np.ptp(scalar.state[:, 6:9]) > 0.1  # the attitude really moved
    np.testing.assert_allclose(scalar.state, vectorised.state, rtol=0.0, atol=1e-10)
    assert scalar.t_s == vectorised.t_s


def test_step_n_equals_repeated_step() -> None:
    a = QuadrotorBackend(P, [[0.2, 0.0, 0.0]], [0.3])
    b = QuadrotorBackend(P, [[0.2, 0.0, 0.0]], [0.3])
    for sim in (a, b):
        sim.set_pwm(0, [0.036, 0.035, 0.0355, 0.0352])
    a.step_n(DT, 700)
    run(b, 0.7)
    np.testing.assert_allclose(a.state, b.state, rtol=0.0, atol=1e-13)
    assert a.t_s == b.t_s
    a.step_n(DT, 0)  # no step: nothing changes
    np.testing.assert_array_equal(a.state, b.state)
    with pytest.raises(ValueError):
        a.step_n(0.0, 3)
    with pytest.raises(ValueError):
        a.step_n(DT, -1)


def test_set_pwm_writes_one_row_and_counts_negative_indices_from_the_end() -> None:
    p = QuadrotorParams()
    quad = QuadrotorBackend(p, np.zeros((3, 3)), np.zeros(3))
    quad.set_pwm(-1, (p.pwm_max * 2, p.pwm_min - 1.0, math.nan, 0.5 * (p.pwm_min + p.pwm_max)))
    np.testing.assert_array_equal(quad.pwm_cmd[:2], np.full((2, 4), p.pwm_min))
    np.testing.assert_array_equal(quad.pwm_cmd[2], [p.pwm_max, p.pwm_min, p.pwm_min, 0.5 * (p.pwm_min + p.pwm_max)])
    with pytest.raises(IndexError):
        quad.set_pwm(3, (p.pwm_min,) * 4)
    empty = QuadrotorBackend(p, np.zeros((0, 3)), np.zeros(0))  # an empty team is still a team
    empty.step_n(0.001, 5)
    assert empty.state.shape == (0, 16)
