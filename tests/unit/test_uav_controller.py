"""UAV controller (paper §2.4: SMC for z, ψ, φ, θ; LQR for x/y): hand-derived steps and closed loops."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from ground_station.control import uav
from ground_station.control.uav import SmcGains, UavEstimate, UavGains, UavReference
from ground_station.params import QuadrotorParams
from sim_backends.quadrotor import QuadrotorBackend

P = QuadrotorParams()
G = 9.81
ZERO = (0.0, 0.0, 0.0)
HOVER_EST = UavEstimate((0.0, 0.0, 1.0), ZERO, ZERO, ZERO)
HOVER_REF = UavReference((0.0, 0.0, 1.0))


def dsg(**gains: Any) -> uav.UavDesign:
    return uav.design(P, dataclasses.replace(UavGains(), **gains), outer_dt_s=0.02, inner_dt_s=0.004)


def est(
    pos: tuple[float, float, float] = (0.0, 0.0, 1.0),
    vel: tuple[float, float, float] = ZERO,
    euler: tuple[float, float, float] = ZERO,
    rate: tuple[float, float, float] = ZERO,
) -> UavEstimate:
    return UavEstimate(pos, vel, euler, rate)


def no_lead() -> dict[str, Any]:
    """Gains whose lag compensation is the identity (τ_c = 1/ω_m): PWM = wanted motor level."""
    return {"motor_tc_s": 1.0 / P.motor_bw_radps}


# --------------------------------------------------------------------------- design


def test_lqr_gain_continuous_closed_form() -> None:
    # double integrator, Q = diag(q, qv), R = r: K = [√(q/r), √(qv/r + 2√(q/r))] = [2, √5]
    k = uav.lqr_gain(UavGains(), 0.0)
    np.testing.assert_allclose(k, [[2.0, math.sqrt(5.0)]], rtol=1e-9)


def test_lqr_gain_discrete_close_to_continuous() -> None:
    kc = uav.lqr_gain(UavGains(), 0.0)
    kd = uav.lqr_gain(UavGains(), 0.02)
    np.testing.assert_allclose(kd, kc, rtol=0.03)
    # the discrete closed loop is stable
    h = 0.02
    a = np.array([[1.0, h], [0.0, 1.0]]) - np.array([[0.5 * h * h], [h]]) @ kd
    assert max(abs(np.linalg.eigvals(a))) < 1.0


def test_design_validates_rates() -> None:
    assert uav.design(P, None, 0.02, 0.004).inner_per_outer == 5
    assert uav.design(P, None, 0.02, 0.005).inner_per_outer == 4
    with pytest.raises(ValueError):
        uav.design(P, None, 0.02, 0.003)
    with pytest.raises(ValueError):
        uav.design(P, None, 0.002, 0.004)
    with pytest.raises(ValueError):
        uav.design(P, UavGains(attitude=SmcGains(10.0, 0.0, 1.0)), 0.02, 0.004)


def test_safe_pwm_for_stop_and_initial_state() -> None:
    assert uav.safe_pwm_for_stop(P) == (0.0, 0.0, 0.0, 0.0)
    s0 = uav.initial_state(P)
    assert s0.motor_model == (0.0,) * 4 and s0.roll_des_rad == 0.0 and s0.z_integral_ms == 0.0
    assert uav.initial_state(P, P.hover_pwm).motor_model == (P.hover_pwm,) * 4
    assert uav.initial_state(P, 1.0).motor_model == (P.pwm_max,) * 4


# --------------------------------------------------------------------------- inner loop, hand-derived


def test_hover_equilibrium_gives_hover_pwm() -> None:
    d = dsg()
    s = uav.outer_step(d, uav.initial_state(P, P.hover_pwm), HOVER_EST, HOVER_REF)
    assert (s.roll_des_rad, s.pitch_des_rad) == (0.0, 0.0)
    pwm, s2 = uav.inner_step(d, s, HOVER_EST, HOVER_REF)
    assert pwm == pytest.approx((P.hover_pwm,) * 4, abs=1e-15)
    assert s2.motor_model == pytest.approx((P.hover_pwm,) * 4, abs=1e-15)
    assert s2.u_cmd == pytest.approx((P.mass_kg * G, 0.0, 0.0, 0.0), abs=1e-12)
    assert s2.z_integral_ms == 0.0


def test_altitude_smc_inside_boundary_layer_is_linear() -> None:
    # e = 0.01 m, ė = 0: s = λe = 0.02 < Φ → z̈ = −k s/Φ = −4·0.02 = −0.08 m/s² (no integral)
    _, s = uav.inner_step(dsg(altitude_ki_ps2=0.0), uav.initial_state(P, P.hover_pwm), est((0, 0, 1.01)), HOVER_REF)
    assert s.u_cmd[0] == pytest.approx(P.mass_kg * (G - 0.08), rel=1e-12)


def test_altitude_smc_integral_term() -> None:
    # as above with λ_i = 1: ∫e = 0.01·0.004, s = 0.02 + 4e-5, z̈ = −4 s − λ_i e
    _, s = uav.inner_step(dsg(), uav.initial_state(P, P.hover_pwm), est((0, 0, 1.01)), HOVER_REF)
    assert s.z_integral_ms == pytest.approx(4e-5)
    assert s.u_cmd[0] == pytest.approx(P.mass_kg * (G - 4.0 * (0.02 + 4e-5) - 0.01), rel=1e-12)


def test_altitude_smc_saturates_far_from_setpoint() -> None:
    # e = −1 m: s = −2 < −Φ → z̈ = +k = 4 m/s², Uz = M (g + 4) = 19.334 N; tilt-compensated
    roll = 0.2
    _, s = uav.inner_step(dsg(), uav.initial_state(P), est((0, 0, 0.0), euler=(roll, 0, 0)), HOVER_REF)
    assert s.u_cmd[0] == pytest.approx(P.mass_kg * (G + 4.0) / math.cos(roll), rel=1e-12)
    assert s.z_integral_ms == 0.0
    # absurd errors are bounded by the vertical acceleration limit (6 m/s²)
    _, s = uav.inner_step(dsg(), uav.initial_state(P), est((0, 0, -100.0), vel=(0, 0, -100.0)), HOVER_REF)
    assert s.u_cmd[0] == pytest.approx(P.mass_kg * (G + 6.0), rel=1e-12)


def test_attitude_smc_torque() -> None:
    # φ_r = 0.05, φ = 0: e = −0.05, s = λe = −0.5 (|s| < Φ = 2) → φ̈ = −k s/Φ = 5 rad/s², Uφ = 0.15 N·m
    s0 = dataclasses.replace(uav.initial_state(P, P.hover_pwm), roll_des_rad=0.05, pitch_des_rad=-0.02)
    _, s = uav.inner_step(dsg(), s0, HOVER_EST, HOVER_REF)
    assert s.u_cmd[1] == pytest.approx(P.jxx_kgm2 * 5.0, rel=1e-12)
    assert s.u_cmd[2] == pytest.approx(P.jyy_kgm2 * -2.0, rel=1e-12)
    assert s.u_cmd[3] == 0.0


def test_yaw_error_wraps() -> None:
    # ψ = 3.1, ψ_r = −3.1: error is 6.2 − 2π = −0.0832 rad, so the yaw torque is positive
    ref = dataclasses.replace(HOVER_REF, yaw_rad=-3.1)
    _, s = uav.inner_step(dsg(), uav.initial_state(P, P.hover_pwm), est(euler=(0, 0, 3.1)), ref)
    e = 6.2 - 2 * math.pi
    assert s.u_cmd[3] == pytest.approx(P.jzz_kgm2 * -4.0 * 4.0 * e / 1.0, rel=1e-9)


def test_mixer_inverse_reproduces_generalised_forces() -> None:
    u = (14.0, 0.12, -0.08, 0.02)
    f = uav.mix(P, *u)
    assert uav.generalised_forces(P, f) == pytest.approx(u, abs=1e-12)
    assert f[0] + f[1] == pytest.approx((u[0] + u[3] / P.k_yaw_nm) / 2)
    assert f[0] - f[1] == pytest.approx(u[2] / P.arm_m)
    assert f[2] - f[3] == pytest.approx(u[1] / P.arm_m)


@given(
    st.floats(5.0, 20.0),
    st.floats(-0.2, 0.2),
    st.floats(-0.2, 0.2),
    st.floats(-0.05, 0.05),
)
def test_mixer_inverse_property(uz: float, uphi: float, utheta: float, upsi: float) -> None:
    f = uav.mix(P, uz, uphi, utheta, upsi)
    assert uav.generalised_forces(P, f) == pytest.approx((uz, uphi, utheta, upsi), abs=1e-9)


def test_inner_step_pwm_realises_commanded_forces_when_unclamped() -> None:
    s0 = dataclasses.replace(uav.initial_state(P, P.hover_pwm), roll_des_rad=0.02, pitch_des_rad=-0.01)
    e = est((0.0, 0.0, 0.98), vel=(0, 0, 0.05), euler=(0.01, 0.0, 0.05), rate=(0.1, -0.1, 0.02))
    pwm, s = uav.inner_step(dsg(**no_lead()), s0, e, HOVER_REF)
    assert all(P.pwm_min < v < P.pwm_max for v in pwm)
    forces = [P.k_thrust_n * v for v in pwm]
    assert uav.generalised_forces(P, forces) == pytest.approx(s.u_cmd, abs=1e-12)


def test_lag_compensation_moves_model_with_time_constant_tc() -> None:
    s0 = dataclasses.replace(uav.initial_state(P, P.hover_pwm), roll_des_rad=0.02)
    v_des, _ = uav.inner_step(dsg(**no_lead()), s0, HOVER_EST, HOVER_REF)  # the wanted levels
    pwm, s = uav.inner_step(dsg(), s0, HOVER_EST, HOVER_REF)  # τ_c = 20 ms, h = 4 ms
    h, tc, wm = 0.004, 0.02, P.motor_bw_radps
    lead = (1 - math.exp(-h / tc)) / (1 - math.exp(-wm * h))  # ≈ 3.11
    for i in range(4):
        assert pwm[i] == pytest.approx(P.hover_pwm + lead * (v_des[i] - P.hover_pwm), rel=1e-12)
        assert s.motor_model[i] == pytest.approx(P.hover_pwm + (1 - math.exp(-h / tc)) * (v_des[i] - P.hover_pwm))


def test_motor_model_tracks_simulated_motor_levels() -> None:
    sim = QuadrotorBackend(P, [[0.0, 0.0, 0.0]], [0.0])
    d = dsg()
    s = uav.initial_state(P)
    for _ in range(100):
        pwm, s = uav.inner_step(d, s, est((0, 0, 0.0)), HOVER_REF)
        sim.set_pwm(0, pwm)
        for _ in range(4):
            sim.step(0.001)
    np.testing.assert_allclose(sim.motor_level[0], s.motor_model, atol=1e-12)


# --------------------------------------------------------------------------- outer loop


def test_outer_step_small_error_matches_eq9_inverse() -> None:
    d = dsg()
    kp, kv = d.lqr_k
    for yaw in (0.0, 0.7, math.pi / 2, -2.5):
        e = est((-0.01, 0.004, 1.0), vel=(0.002, -0.001, 0.0), euler=(0.0, 0.0, yaw))
        s = uav.outer_step(d, uav.initial_state(P), e, HOVER_REF)
        ax = -kp * -0.01 - kv * 0.002
        ay = -kp * 0.004 - kv * -0.001
        assert s.acc_des_mps2 == pytest.approx((ax, ay), rel=1e-12)
        # Eq. 9, first order: [θ; φ] = (M/U1) [[cψ, sψ], [sψ, −cψ]] [ẍ; ÿ] with U1 = M g
        c, sn = math.cos(yaw), math.sin(yaw)
        assert s.pitch_des_rad == pytest.approx((c * ax + sn * ay) / G, rel=1e-3)
        assert s.roll_des_rad == pytest.approx((sn * ax - c * ay) / G, rel=1e-3)


def test_outer_step_signs() -> None:
    d = dsg()
    behind = est((-0.1, 0.0, 1.0))  # the reference is ahead in +x
    s = uav.outer_step(d, uav.initial_state(P), behind, HOVER_REF)
    assert s.pitch_des_rad > 0.0 and s.roll_des_rad == pytest.approx(0.0, abs=1e-15)
    right = est((0.0, -0.1, 1.0))  # the reference is in +y: need ÿ > 0, i.e. roll < 0 at ψ = 0
    s = uav.outer_step(d, uav.initial_state(P), right, HOVER_REF)
    assert s.roll_des_rad < 0.0 and s.pitch_des_rad == pytest.approx(0.0, abs=1e-15)


def test_outer_step_clips_tilt() -> None:
    d = dsg()
    far = est((-50.0, 30.0, 1.0), vel=(-5.0, 3.0, 0.0), euler=(0.0, 0.0, 0.3))
    s = uav.outer_step(d, uav.initial_state(P), far, HOVER_REF)
    assert abs(s.roll_des_rad) <= 0.25 and abs(s.pitch_des_rad) <= 0.25
    assert math.hypot(*s.acc_des_mps2) == pytest.approx(G * math.tan(0.25))


_any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
_big = st.floats(-1e6, 1e6) | _any_float
_vec = st.tuples(_big, _big, _big)


DEFAULT_DESIGN = uav.design(P, None, outer_dt_s=0.02, inner_dt_s=0.004)


@settings(max_examples=200, deadline=None)
@given(_vec, _vec, _vec, _vec, _vec, st.floats(-10, 10), st.floats(0.0, 0.05))
def test_pwm_always_within_limits(
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    euler: tuple[float, float, float],
    rate: tuple[float, float, float],
    ref_pos: tuple[float, float, float],
    yaw_ref: float,
    level: float,
) -> None:
    d = DEFAULT_DESIGN
    e = UavEstimate(pos, vel, euler, rate)
    r = UavReference(ref_pos, yaw_rad=yaw_ref)
    s = uav.outer_step(d, uav.initial_state(P, level), e, r)
    assert abs(s.roll_des_rad) <= 0.25 and abs(s.pitch_des_rad) <= 0.25
    for _ in range(3):
        pwm, s = uav.inner_step(d, s, e, r)
        assert all(P.pwm_min <= v <= P.pwm_max for v in pwm)
        assert all(P.pwm_min <= v <= P.pwm_max for v in s.motor_model)
        assert math.isfinite(s.z_integral_ms)


# --------------------------------------------------------------------------- closed loop with the simulator

X0, Y0 = -0.5652, 0.4467
RefFn = Callable[[float], UavReference]


@dataclasses.dataclass
class Flight:
    t: NDArray[np.float64]
    pos: NDArray[np.float64]
    ref: NDArray[np.float64]
    euler: NDArray[np.float64]
    pwm_lo: float
    pwm_hi: float

    def err_z(self) -> NDArray[np.float64]:
        return np.asarray(np.abs(self.pos[:, 2] - self.ref[:, 2]))

    def err_xy(self) -> NDArray[np.float64]:
        return np.asarray(np.hypot(self.pos[:, 0] - self.ref[:, 0], self.pos[:, 1] - self.ref[:, 1]))


def fly(
    ref_of: RefFn,
    t_end: float,
    inner_hz: int = 250,
    plant: QuadrotorParams = P,
    noise: tuple[float, float] | None = None,
    gains: UavGains | None = None,
) -> Flight:
    """Sim at 1 kHz, inner loop at ``inner_hz`` (state sampled there), outer at 50 Hz; from the ground."""
    sim = QuadrotorBackend(plant, [[X0, Y0, 0.0]], [0.0])
    d = uav.design(P, gains, outer_dt_s=0.02, inner_dt_s=1.0 / inner_hz)
    every = 1000 // inner_hz
    rng = np.random.default_rng(42)
    s = uav.initial_state(P)
    rows: list[tuple[float, ...]] = []
    lo, hi = math.inf, -math.inf
    for k in range(round(t_end * inner_hz)):
        t = k / inner_hz
        x = sim.state[0]
        pos, euler = x[0:3].copy(), x[6:9].copy()
        if noise is not None:
            pos += rng.normal(0.0, noise[0], 3)
            euler += rng.normal(0.0, noise[1], 3)
        e = UavEstimate(
            (pos[0], pos[1], pos[2]), (x[3], x[4], x[5]), (euler[0], euler[1], euler[2]), (x[9], x[10], x[11])
        )
        r = ref_of(t)
        if k % d.inner_per_outer == 0:
            s = uav.outer_step(d, s, e, r)
        pwm, s = uav.inner_step(d, s, e, r)
        lo, hi = min(lo, *pwm), max(hi, *pwm)
        sim.set_pwm(0, pwm)
        assert np.all(sim.pwm_cmd[0] == pwm)  # never clipped by the vehicle: already within limits
        rows.append((t, *x[0:3], *r.pos_m, *x[6:9]))
        for _ in range(every):
            sim.step(0.001)
    a = np.array(rows)
    return Flight(a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7:10], lo, hi)


def hover_then_circle(t_circle: float, radius: float = 0.8, speed: float = 0.15) -> RefFn:
    """Take off to (X0, Y0, 1); from ``t_circle`` go round a circle through that point (centre −x of it)."""
    w = speed / radius

    def ref(t: float) -> UavReference:
        if t < t_circle:
            return UavReference((X0, Y0, 1.0))
        a = w * (t - t_circle)
        return UavReference(
            (X0 - radius + radius * math.cos(a), Y0 + radius * math.sin(a), 1.0),
            (-speed * math.sin(a), speed * math.cos(a), 0.0),
            (-speed * w * math.cos(a), -speed * w * math.sin(a), 0.0),
        )

    return ref


def test_closed_loop_takeoff_and_circle() -> None:
    f = fly(hover_then_circle(10.0), 24.0, inner_hz=250)
    after = f.t >= 8.0
    assert f.err_z()[after].max() < 0.05  # measured ≈ 1.0 mm
    assert f.err_z()[f.t >= 4.0].max() < 0.05  # overshoot ≈ 1.4 cm
    assert f.err_xy()[f.t < 10.0].max() < 1e-6  # straight up
    circling = f.t >= 13.0
    assert f.err_xy()[circling].max() < 0.10  # measured ≈ 1 mm (≈ 6 cm in the first 3 s)
    assert np.hypot(f.pos[-1, 0] - (X0 - 0.8), f.pos[-1, 1] - Y0) == pytest.approx(0.8, abs=0.01)
    assert np.abs(f.euler[:, 0:2]).max() < 0.1
    assert P.pwm_min <= f.pwm_lo and f.pwm_hi <= P.pwm_max


def test_closed_loop_noisy_sampled_state_is_stable() -> None:
    f = fly(hover_then_circle(9.0), 14.0, inner_hz=200, noise=(0.001, math.radians(0.2)))
    assert f.err_z()[f.t >= 8.0].max() < 0.05
    assert f.err_xy()[f.t >= 12.0].max() < 0.10
    assert np.abs(f.euler[f.t >= 3.0, 0:2]).max() < 0.05
    assert P.pwm_min <= f.pwm_lo and f.pwm_hi <= P.pwm_max


@pytest.mark.parametrize("plant", [QuadrotorParams(mass_kg=1.5), QuadrotorParams(k_thrust_n=110.0)])
def test_closed_loop_altitude_integral_rejects_model_error(plant: QuadrotorParams) -> None:
    """Controller assumes 1.4 kg and K = 120 N; the plant is 7 % heavier or 8 % weaker."""
    f = fly(hover_then_circle(math.inf), 10.0, plant=plant)
    assert f.err_z()[f.t >= 8.0].max() < 0.01  # without the integral the offset is ≈ 9–11 cm
    no_integral = fly(hover_then_circle(math.inf), 10.0, plant=plant, gains=UavGains(altitude_ki_ps2=0.0))
    assert no_integral.err_z()[-1] > 0.05


@pytest.mark.parametrize(("tc", "max_overshoot", "min_overshoot"), [(0.02, 0.02, -1.0), (1 / 15, 1.0, 0.10)])
def test_lag_compensation_keeps_stiff_attitude_damped(tc: float, max_overshoot: float, min_overshoot: float) -> None:
    """Attitude ω_n = 20 rad/s: with compensation a 0.05 rad roll step barely overshoots, without it > 10 %."""
    d = uav.design(P, UavGains(attitude=SmcGains(20.0, 80.0, 4.0), motor_tc_s=tc), 0.02, 0.004)
    sim = QuadrotorBackend(P, [[0.0, 0.0, 1.0]], [0.0], motor_level0=P.hover_pwm)
    s = dataclasses.replace(uav.initial_state(P, P.hover_pwm), roll_des_rad=0.05)
    roll = []
    for _ in range(250):
        x = sim.state[0]
        e = UavEstimate((x[0], x[1], x[2]), (x[3], x[4], x[5]), (x[6], x[7], x[8]), (x[9], x[10], x[11]))
        pwm, s = uav.inner_step(d, s, e, UavReference((0.0, 0.0, 1.0)))
        sim.set_pwm(0, pwm)
        for _ in range(4):
            sim.step(0.001)
        roll.append(sim.euler_rad[0, 0])
    overshoot = (max(roll) - 0.05) / 0.05  # measured: ≈ 0 % with τ_c = 20 ms, ≈ 21 % without compensation
    assert min_overshoot < overshoot < max_overshoot
    if tc < 1 / 15:
        assert roll[-1] == pytest.approx(0.05, abs=1e-4)


def test_blind_pwm_hovers_in_the_air_and_idles_on_the_ground() -> None:
    from ground_station.control.uav import BLIND_AIRBORNE_Z_M, blind_pwm

    p = QuadrotorParams()
    assert blind_pwm(p, 1.0) == (p.hover_pwm,) * 4  # thrust = weight, no torque
    assert blind_pwm(p, BLIND_AIRBORNE_Z_M / 2) == (p.pwm_min,) * 4  # on the ground: no blind take-off
    assert blind_pwm(p, float("nan")) == (p.pwm_min,) * 4
    low = QuadrotorParams(pwm_max=0.02)  # a limit below the hover PWM: clamped to it
    assert blind_pwm(low, 1.0) == (0.02,) * 4
