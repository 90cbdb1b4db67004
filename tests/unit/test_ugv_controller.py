"""UGV controller: feedback linearisation, MPC (OSQP), wheel scaling, and closed loop with the simulator."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt
import osqp
import pytest

from ground_station.control.ugv import (
    FlSettings,
    FlState,
    FormationMpc,
    MpcSettings,
    double_integrator_zoh,
    fl_step,
    twist_from_wheels,
    ugv_control_step,
    wheels_from_twist,
)
from ground_station.params import UnicycleParams
from sim_backends.unicycle import UnicycleBackend

P = UnicycleParams()  # r = 0.05 m, h = 0.12 m, wheel limit 12 rad/s → v_max 0.6 m/s
S = MpcSettings()  # the default: the exact active-set solver
S_OSQP = MpcSettings(solver="osqp")
BOTH = pytest.mark.parametrize("settings", [S, S_OSQP], ids=["active_set", "osqp"])
FloatArray = npt.NDArray[np.float64]


def unit(phi: float) -> FloatArray:
    return np.array([math.cos(phi), math.sin(phi)])


# =========================================================================== feedback linearisation


@pytest.mark.parametrize("allow_reverse", [True, False])
def test_fl_reproduces_commanded_acceleration_exactly_in_continuous_time(allow_reverse: bool) -> None:
    # Regular region: ξ̇ e(φ) + v ω e⊥(φ) must equal u (the identity behind Eq. 11).
    rng = np.random.default_rng(0)
    n = 200
    phi = rng.uniform(-math.pi, math.pi, n)
    xi = rng.uniform(0.1, 0.5, n) * (rng.choice([-1.0, 1.0], n) if allow_reverse else 1.0)
    u = rng.uniform(-1.0, 1.0, (n, 2))
    dt = 0.02
    v, om, new = fl_step(FlState(xi), phi, u, dt, 0.05, 0.6, allow_reverse=allow_reverse)
    xidot = (v - xi) / dt
    e = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    e_perp = np.stack([-np.sin(phi), np.cos(phi)], axis=1)
    acc = xidot[:, None] * e + (v * om)[:, None] * e_perp
    np.testing.assert_allclose(acc, u, atol=1e-12)
    np.testing.assert_array_equal(new.xi_mps, v)


def test_fl_on_the_unicycle_gives_the_commanded_acceleration_by_finite_differences() -> None:
    # Apply fl_step's (v, ω) through the wheels to the simulator for one step and compare the
    # finite-difference acceleration of the velocity vector with u: the error must shrink like dt.
    phi0, xi0 = 0.7, 0.3
    u = np.array([[-0.4, 0.25]])
    errors = []
    for dt in (1e-2, 1e-3, 1e-4):
        v, om, _ = fl_step(FlState(np.array([xi0])), np.array([phi0]), u, dt, 0.05, 0.6)
        wr, wl = wheels_from_twist(v, om, P)
        assert np.all(np.abs([wr, wl]) < P.wheel_speed_max_radps)  # not saturated
        sim = UnicycleBackend(P, np.array([[0.0, 0.0, phi0]]))
        sim.set_wheels(0, float(wr[0]), float(wl[0]))
        sim.step(dt)
        vel_after = sim.v_mps[0] * unit(sim.pose[0, 2])
        vel_before = xi0 * unit(phi0)
        acc = (vel_after - vel_before) / dt
        errors.append(float(np.max(np.abs(acc - u[0]))))
    assert errors[-1] < 1e-4
    assert errors[1] < 0.2 * errors[0] and errors[2] < 0.2 * errors[1]  # first order in dt


def test_fl_closed_loop_position_follows_double_integrator() -> None:
    # 0.4 s of constant u, FL at 1 kHz on the simulator: p(t) ≈ p0 + v0 t + ½ u t²
    phi0, xi0, dt = -0.3, 0.35, 1e-3
    u = np.array([[0.3, 0.5]])
    sim = UnicycleBackend(P, np.array([[0.0, 0.0, phi0]]))
    st = FlState(np.array([xi0]))
    for _ in range(400):
        v, om, st = fl_step(st, sim.pose[:, 2], u, dt, 0.05, 0.6)
        wr, wl = wheels_from_twist(v, om, P)
        sim.set_wheels(0, float(wr[0]), float(wl[0]))
        sim.step(dt)
    t = 0.4
    expected = xi0 * unit(phi0) * t + 0.5 * u[0] * t * t
    np.testing.assert_allclose(sim.pose[0, :2], expected, atol=2e-3)


def test_fl_singularity_never_produces_nan_or_inf() -> None:
    grid_u = [0.0, 1e-300, 1e-9, 0.3, -0.3, 1.0, -1.0, 1e6, -1e6, 1e300, float("nan"), float("inf")]
    u = np.array([[a, b] for a in grid_u for b in grid_u])
    n = u.shape[0]
    for xi0 in (0.0, -0.0, 1e-300, -1e-300, 0.049999, 0.05, -0.05, 0.3, float("nan")):
        for phi0 in (0.0, math.pi / 2, -math.pi, 2.9, float("nan")):
            for rev in (True, False):
                v, om, st = fl_step(FlState(np.full(n, xi0)), np.full(n, phi0), u, 0.02, 0.05, 0.6, allow_reverse=rev)
                assert np.all(np.isfinite(v)) and np.all(np.isfinite(om)) and np.all(np.isfinite(st.xi_mps))
                assert np.all(np.abs(v) <= 0.6)
                if not rev:
                    assert np.all(v >= 0.0)


def test_fl_start_from_rest_rules() -> None:
    dt, xi_min = 0.02, 0.05
    zero = FlState(np.zeros(1))
    heading = np.zeros(1)
    # accelerate straight ahead: moves forward, no turn
    v, om, _ = fl_step(zero, heading, np.array([[1.0, 0.0]]), dt, xi_min, 0.6)
    assert v[0] == pytest.approx(0.02) and om[0] == 0.0
    # acceleration to the left at rest: turns in place to the left at |u|/ξ_min
    v, om, _ = fl_step(zero, heading, np.array([[0.0, 0.5]]), dt, xi_min, 0.6)
    assert v[0] == 0.0 and om[0] == pytest.approx(0.5 / xi_min)
    # acceleration straight behind: reverses (default) ...
    v, om, _ = fl_step(zero, heading, np.array([[-1.0, 0.0]]), dt, xi_min, 0.6)
    assert v[0] == pytest.approx(-0.02) and om[0] == 0.0
    # ... or, without reverse, turns in place at the full rate
    v, om, _ = fl_step(zero, heading, np.array([[-1.0, 0.0]]), dt, xi_min, 0.6, allow_reverse=False)
    assert v[0] == 0.0 and abs(om[0]) == pytest.approx(1.0 / xi_min)
    # behind-left without reverse: turns left
    v, om, _ = fl_step(zero, heading, np.array([[-1.0, 0.1]]), dt, xi_min, 0.6, allow_reverse=False)
    assert v[0] == 0.0 and om[0] > 0.0
    # reversing from rest with u behind-left: rear swings toward u (ω < 0)
    v, om, _ = fl_step(zero, heading, np.array([[-1.0, 0.1]]), dt, xi_min, 0.6)
    assert v[0] < 0.0 and om[0] < 0.0
    # no acceleration: stays at rest, no turn
    v, om, _ = fl_step(zero, heading, np.zeros((1, 2)), dt, xi_min, 0.6)
    assert v[0] == 0.0 and om[0] == 0.0
    # slow forward (inside the ξ_min band) and braking: slows down and may stop, never jumps to reverse
    v, om, _ = fl_step(FlState(np.array([0.03])), heading, np.array([[-0.5, 0.0]]), dt, xi_min, 0.6)
    assert v[0] == pytest.approx(0.02) and om[0] == 0.0
    # ξ is bounded by v_max and the ω cap applies
    v, om, _ = fl_step(FlState(np.array([0.59])), heading, np.array([[1.0, 1.0]]), dt, xi_min, 0.6, omega_max_radps=0.5)
    assert v[0] == pytest.approx(0.6) and om[0] == pytest.approx(0.5)


# =========================================================================== wheels


def test_wheels_match_eqs_6_7_when_within_limits() -> None:
    wr, wl = wheels_from_twist(np.array([0.2, -0.1, 0.0]), np.array([0.5, 1.0, -2.0]), P)
    np.testing.assert_allclose(wr, [(0.2 + 0.06) / 0.05, (-0.1 + 0.12) / 0.05, -0.24 / 0.05])
    np.testing.assert_allclose(wl, [(0.2 - 0.06) / 0.05, (-0.1 - 0.12) / 0.05, 0.24 / 0.05])
    v, om = twist_from_wheels(wr, wl, P)
    np.testing.assert_allclose(v, [0.2, -0.1, 0.0], atol=1e-15)
    np.testing.assert_allclose(om, [0.5, 1.0, -2.0])


def test_wheel_scaling_keeps_curvature_and_never_exceeds_the_limit() -> None:
    rng = np.random.default_rng(1)
    n = 5000
    v = rng.uniform(-3.0, 3.0, n)
    om = rng.uniform(-30.0, 30.0, n)
    om[:10] = 0.0  # straight lines
    v[10:20] = 0.0  # spins
    wr, wl = wheels_from_twist(v, om, P)
    peak = np.maximum(np.abs(wr), np.abs(wl))
    assert np.all(peak <= P.wheel_speed_max_radps)
    raw_peak = np.maximum(np.abs(v + 0.12 * om), np.abs(v - 0.12 * om)) / 0.05
    over = raw_peak > P.wheel_speed_max_radps
    assert over.sum() > 1000
    np.testing.assert_allclose(peak[over], P.wheel_speed_max_radps, rtol=1e-12)
    vs, oms = twist_from_wheels(wr, wl, P)
    # same curvature (v ω' − v' ω = 0) and same direction (a positive common factor)
    np.testing.assert_allclose(v * oms - vs * om, 0.0, atol=1e-10)
    k = np.where(np.abs(v) > np.abs(om), vs / np.where(v == 0, 1, v), oms / np.where(om == 0, 1, om))
    assert np.all(k > 0.0) and np.all(k <= 1.0 + 1e-12)
    np.testing.assert_allclose(k[~over], 1.0)
    # non-finite twist → stopped wheels
    wr, wl = wheels_from_twist(np.array([np.nan, 0.1]), np.array([0.0, np.inf]), P)
    np.testing.assert_array_equal([wr[0], wl[0]], [0.0, 0.0])
    np.testing.assert_allclose([wr[1], wl[1]], [2.0, 2.0])


# =========================================================================== MPC


def ramp_ref(p0: FloatArray, vel: FloatArray, settings: MpcSettings = S) -> FloatArray:
    """(n, Np, 4) reference moving at constant velocity from p0 (n, 2) at time k."""
    t = settings.dt_s * np.arange(1, settings.horizon + 1)
    n = p0.shape[0]
    ref = np.empty((n, settings.horizon, 4))
    ref[:, :, :2] = p0[:, None, :] + vel[:, None, :] * t[None, :, None]
    ref[:, :, 2:] = vel[:, None, :]
    return ref


def random_problem(n: int, seed: int) -> tuple[FloatArray, FloatArray]:
    rng = np.random.default_rng(seed)
    z0 = np.column_stack([rng.uniform(-2.0, 2.0, (n, 2)), rng.uniform(-0.3, 0.3, (n, 2))])
    ref = ramp_ref(rng.uniform(-1.0, 1.0, (n, 2)), rng.uniform(-0.1, 0.1, (n, 2)))
    return z0, ref


def test_settings_validation_names_the_field() -> None:
    bad: dict[str, Any] = {
        "dt_s": 0.0,
        "horizon": 0,
        "control_horizon": 16,
        "q_pos": -1.0,
        "r_acc": 0.0,
        "u_max_mps2": -1.0,
        "v_max_mps": float("nan"),
        "max_iter": 0,
        "check_termination": 0,
        "eps_abs": -1.0,
        "terminal_scale": float("inf"),
    }
    for name, value in bad.items():
        with pytest.raises(ValueError, match=name):
            dataclasses.replace(S, **{name: value})
    with pytest.raises(ValueError, match="q_pos"):
        MpcSettings(q_pos=0.0, q_vel=0.0)
    with pytest.raises(ValueError, match="xi_min_mps"):
        FlSettings(xi_min_mps=0.0)


def test_zoh_model_is_exact() -> None:
    a, b = double_integrator_zoh(0.1)
    # constant acceleration 2 from [p, v] = [1, 3] for 0.1 s: p = 1 + 0.3 + 0.01, v = 3.2
    np.testing.assert_allclose(a @ [1.0, 3.0] + b[:, 0] * 2.0, [1.31, 3.2])


@BOTH
def test_zero_error_gives_zero_input(settings: MpcSettings) -> None:
    mpc = FormationMpc(settings, 3)
    p0 = np.array([[0.0, 0.0], [1.0, -1.0], [-0.5, 2.0]])
    vel = np.array([[0.0, 0.0], [0.1, 0.05], [-0.2, 0.0]])
    z0 = np.column_stack([p0, vel])
    u = mpc.solve(z0, ramp_ref(p0, vel))
    assert mpc.last_info.ok and mpc.last_info.status == "solved"
    np.testing.assert_allclose(u, 0.0, atol=1e-4)


@BOTH
def test_huge_errors_respect_input_and_velocity_bounds(settings: MpcSettings) -> None:
    mpc = FormationMpc(settings, 3)
    z0 = np.array([[100.0, -50.0, 0.0, 0.0], [0.0, 0.0, 0.25, -0.3], [3.0, 0.0, 0.0, 0.0]])
    ref = np.zeros((3, S.horizon, 4))
    ref[1, :, 0] = 1e4
    u = mpc.solve(z0, ref)
    assert mpc.last_info.ok
    assert np.all(np.abs(mpc.last_inputs) <= S.u_max_mps2)
    pred = mpc.predict(z0, mpc.last_inputs)
    assert np.all(np.abs(pred[:, :, 2:]) <= S.v_max_mps + 1e-4)
    # full acceleration toward the reference where the velocity bound allows it
    np.testing.assert_allclose(u[0], [-S.u_max_mps2, S.u_max_mps2], atol=1e-3)
    assert u[2, 0] == pytest.approx(-S.u_max_mps2, abs=1e-3)
    # robot 1 already near v_max in x: it may accelerate only up to the bound (0.05 m/s left)
    assert pred[1, :, 2].max() == pytest.approx(S.v_max_mps, abs=1e-4)


@BOTH
def test_initial_speed_above_the_bound_is_feasible_and_brakes(settings: MpcSettings) -> None:
    mpc = FormationMpc(settings, 1)
    z0 = np.array([[0.0, 0.0, 2.0, -0.1]])  # 2 m/s ≫ v_max: the relaxed bound keeps the QP feasible
    u = mpc.solve(z0, ramp_ref(np.array([[5.0, 0.0]]), np.zeros((1, 2))))
    assert mpc.last_info.ok and not mpc.last_info.braking[0]
    assert u[0, 0] == pytest.approx(-S.u_max_mps2, abs=1e-3)
    assert np.all(np.isfinite(u))


@pytest.mark.parametrize("solver, eps, atol", [("osqp", None, 2e-3), ("osqp", 1e-8, 1e-5), ("active_set", None, 1e-12)])
def test_batched_solve_equals_single_robot_solves(solver: str, eps: float | None, atol: float) -> None:
    base = MpcSettings(solver=solver)
    settings = base if eps is None else dataclasses.replace(base, eps_abs=eps, eps_rel=eps, max_iter=50000)
    n = 6
    z0, ref = random_problem(n, seed=2)
    batched = FormationMpc(settings, n).solve(z0, ref)
    singles = np.vstack([FormationMpc(settings, 1).solve(z0[i : i + 1], ref[i : i + 1]) for i in range(n)])
    np.testing.assert_allclose(batched, singles, atol=atol)
    assert np.abs(batched).max() > 0.1  # not a trivial problem


@pytest.mark.parametrize("eps, atol", [(None, 2e-3), (1e-7, 1e-4)])
def test_rebuild_each_tick_matches_warm_started(eps: float | None, atol: float) -> None:
    # Saturated transients from random starts: the hardest case for the solver tolerances.
    settings = S_OSQP if eps is None else dataclasses.replace(S_OSQP, eps_abs=eps, eps_rel=eps, max_iter=50000)
    n = 4
    warm = FormationMpc(settings, n)
    naive = FormationMpc.build_naive(settings, n)
    assert naive.rebuild_each_tick and warm.setups == 1
    z, _ = random_problem(n, seed=3)
    a1, b1 = double_integrator_zoh(S.dt_s)
    rng = np.random.default_rng(4)
    centre, vel = rng.uniform(-1.0, 1.0, (n, 2)), rng.uniform(-0.1, 0.1, (n, 2))
    iters_warm = []
    for k in range(60):
        ref = ramp_ref(centre + vel * k * S.dt_s, vel)
        u_w = warm.solve(z, ref)
        iters_warm.append(warm.last_info.iterations)
        u_n = naive.solve(z, ref)
        np.testing.assert_allclose(u_w, u_n, atol=atol)
        for axis in range(2):  # the plant is the exact model
            s = z[:, [axis, axis + 2]] @ a1.T + u_w[:, [axis]] @ b1.T
            z[:, axis], z[:, axis + 2] = s[:, 0], s[:, 1]
    assert warm.setups == 1 and naive.setups == 60
    if eps is None:
        assert np.mean(iters_warm[10:]) < 100  # warm start pays off (cold: ≈ 180)


def test_inactive_robots_get_zero_and_are_left_out_of_the_problem() -> None:
    n = 6
    z0, ref = random_problem(n, seed=5)
    active = np.array([True, False, True, False, False, False])
    mpc = FormationMpc(S_OSQP, n)
    u = mpc.solve(z0, ref, active)
    np.testing.assert_array_equal(u[~active], 0.0)
    np.testing.assert_array_equal(mpc.robots_in_problem, [0, 2])
    compact = FormationMpc(S_OSQP, 2).solve(z0[active], ref[active])
    np.testing.assert_allclose(u[active], compact, atol=2e-3)
    setups = mpc.setups
    mpc.solve(z0, ref, active)  # same active set: no new set-up
    assert mpc.setups == setups
    u_all = mpc.solve(z0, ref)  # a robot rejoins: one new set-up, warm-started
    assert mpc.setups == setups + 1 and np.all(u_all[~active] != 0.0)
    # no active robot at all: zeros, no solve
    np.testing.assert_array_equal(mpc.solve(z0, ref, np.zeros(n, bool)), 0.0)
    assert mpc.last_info.status == "no active robot"
    # fewer robots than n_max: the missing ones are inactive
    assert mpc.solve(z0[:2], ref[:2]).shape == (2, 2)


@BOTH
def test_non_finite_estimate_brakes_that_robot_only(settings: MpcSettings) -> None:
    n = 3
    z0, ref = random_problem(n, seed=6)
    z0[1, 0] = np.nan
    mpc = FormationMpc(settings, n)
    u = mpc.solve(z0, ref)
    assert np.all(np.isfinite(u))
    np.testing.assert_array_equal(mpc.last_info.braking, [False, True, False])
    np.testing.assert_allclose(u[1], np.clip(-z0[1, 2:] / S.dt_s, -1.0, 1.0))
    good = FormationMpc(settings, 2).solve(z0[[0, 2]], ref[[0, 2]])
    np.testing.assert_allclose(u[[0, 2]], good, atol=2e-3)


def test_max_iter_returns_clipped_iterate() -> None:
    mpc = FormationMpc(dataclasses.replace(S_OSQP, max_iter=1, check_termination=1), 2)
    z0 = np.array([[50.0, 0.0, 0.0, 0.0], [0.0, -50.0, 0.3, 0.0]])
    u = mpc.solve(z0, np.zeros((2, S.horizon, 4)))
    assert mpc.last_info.status == "maximum iterations reached"
    assert mpc.last_info.ok and not np.any(mpc.last_info.braking)
    assert np.all(np.isfinite(u)) and np.all(np.abs(mpc.last_inputs) <= S.u_max_mps2)


def test_failed_solve_returns_braking_input(monkeypatch: pytest.MonkeyPatch) -> None:
    mpc = FormationMpc(S_OSQP, 2)
    z0 = np.array([[0.0, 0.0, 0.3, -0.01], [1.0, 1.0, 0.0, 0.0]])
    ref = np.zeros((2, S.horizon, 4))
    assert mpc._solver is not None

    def failed(raise_error: bool = False) -> SimpleNamespace:
        nvar = 2 * 2 * S.control_horizon
        info = SimpleNamespace(status="primal infeasible", status_val=3, iter=25, run_time=1e-5)
        return SimpleNamespace(x=np.full(nvar, np.nan), y=np.full(nvar, np.nan), info=info)

    monkeypatch.setattr(mpc._solver, "solve", failed)
    u = mpc.solve(z0, ref)
    assert not mpc.last_info.ok and mpc.last_info.status == "primal infeasible"
    np.testing.assert_array_equal(mpc.last_info.braking, [True, True])
    np.testing.assert_allclose(u, [[-1.0, 0.5], [0.0, 0.0]])
    monkeypatch.undo()
    u = mpc.solve(z0, ref)  # recovers on the next tick (warm start was reset)
    assert mpc.last_info.ok and np.all(np.isfinite(u))


def test_absurd_finite_estimate_and_solver_exception_never_give_nan(monkeypatch: pytest.MonkeyPatch) -> None:
    mpc = FormationMpc(S_OSQP, 2)
    z0 = np.array([[1e300, -1e300, 1e300, 0.0], [0.5, 0.5, 0.1, 0.0]])
    ref = np.zeros((2, S.horizon, 4))
    u = mpc.solve(z0, ref)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= S.u_max_mps2)
    np.testing.assert_array_equal(mpc.last_info.braking, [True, False])
    assert mpc.last_info.ok

    def boom(self: osqp.OSQP, raise_error: bool = False) -> None:
        raise osqp.OSQPException(7)

    monkeypatch.setattr(osqp.OSQP, "solve", boom)
    u = mpc.solve(z0, ref)
    assert not mpc.last_info.ok and mpc.last_info.status.startswith("osqp error")
    np.testing.assert_allclose(u, [[-1.0, 0.0], [-1.0, 0.0]])  # braking (robot 1: −0.1/dt, clipped)
    monkeypatch.undo()
    setups = mpc.setups
    u = mpc.solve(z0, ref)  # set up afresh and solved
    assert mpc.last_info.ok and mpc.setups == setups + 1 and np.all(np.isfinite(u))


def test_osqp_prints_nothing(capfd: pytest.CaptureFixture[str]) -> None:
    FormationMpc(S, 2).solve(*random_problem(2, seed=7))
    mpc = FormationMpc(S_OSQP, 2)
    z0, ref = random_problem(2, seed=7)
    mpc.solve(z0, ref)
    mpc.solve(z0, ref, np.array([True, False]))
    FormationMpc.build_naive(S, 2).solve(z0, ref)
    FormationMpc(dataclasses.replace(S_OSQP, max_iter=1, time_limit_s=1.0), 2).solve(z0, ref)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


# =========================================================================== closed loop


def circle_point(t: FloatArray, radius: float = 1.0, speed: float = 0.1) -> FloatArray:
    """(…, 4) point moving counter-clockwise on a circle about the origin, starting at (radius, 0)."""
    w = speed / radius
    a = w * t
    return np.stack([radius * np.cos(a), radius * np.sin(a), -speed * np.sin(a), speed * np.cos(a)], -1)


def hexagon_slots(t: FloatArray) -> FloatArray:
    """(6, len(t), 4) slots of a hexagon (radius 0.75 m) rotating at 0.02 rad/s about a centre moving
    on a circle of radius 0.3 m at 0.015 m/s."""
    c = 0.3 * np.stack([np.cos(0.05 * t), np.sin(0.05 * t)], -1)
    cd = 0.015 * np.stack([-np.sin(0.05 * t), np.cos(0.05 * t)], -1)
    ang = 0.02 * t[None, :] + (np.arange(6) * math.pi / 3)[:, None]
    pos = c[None] + 0.75 * np.stack([np.cos(ang), np.sin(ang)], -1)
    vel = cd[None] + 0.75 * 0.02 * np.stack([-np.sin(ang), np.cos(ang)], -1)
    return np.concatenate([pos, vel], -1)


def closed_loop(
    pose0: FloatArray,
    reference: object,
    t_end_s: float,
    sim_hz: int,
    gamma: tuple[int, float, float] | None = None,
) -> tuple[FloatArray, float]:
    """Controller at 50 Hz on the true pose and a finite-difference velocity; simulator at sim_hz.

    Returns the position errors at every control tick, shape (ticks, n), and the largest |wheel|
    setpoint seen.
    """
    ref_fn = reference  # callable t (Np,) → (n, Np, 4)
    assert callable(ref_fn)
    n = pose0.shape[0]
    sim = UnicycleBackend(P, pose0)
    if gamma is not None:
        sim.set_loss(*gamma)
    mpc = FormationMpc(S, n)
    st = FlState.zeros(n)
    dt = S.dt_s
    sub = round(dt * sim_hz)
    prev = sim.pose[:, :2].copy()
    vel = np.zeros((n, 2))
    horizon_t = dt * np.arange(1, S.horizon + 1)
    errors = []
    max_wheel = 0.0
    for k in range(round(t_end_s / dt)):
        t = k * dt
        out = ugv_control_step(mpc, st, sim.pose[:, :2], vel, sim.pose[:, 2], ref_fn(t + horizon_t), P)
        assert np.all(np.isfinite(out.wheels_radps))
        st = out.fl_state
        max_wheel = max(max_wheel, float(np.abs(out.wheels_radps).max()))
        sim.set_all_wheels(out.wheels_radps)
        for _ in range(sub):
            sim.step(1.0 / sim_hz)
        vel = (sim.pose[:, :2] - prev) / dt
        prev = sim.pose[:, :2].copy()
        target = ref_fn(np.array([t + dt]))[:, 0, :2]
        errors.append(np.hypot(*(sim.pose[:, :2] - target).T))
    return np.array(errors), max_wheel


def test_closed_loop_single_robot_tracks_circle_point_from_rest() -> None:
    pose0 = np.array([[-1.1, 0.98, math.radians(45.0)]])
    errors, max_wheel = closed_loop(pose0, lambda t: circle_point(t)[None], 20.0, sim_hz=1000)
    assert errors[0, 0] > 2.0  # starts 2.3 m away from the target at (1, 0)
    assert errors[-1, 0] < 0.03
    assert errors[-100:, 0].max() < 0.03  # and stays (last 2 s)
    assert max_wheel <= P.wheel_speed_max_radps


def test_closed_loop_with_38_percent_left_wheel_loss_still_tracks() -> None:
    pose0 = np.array([[-1.1, 0.98, math.radians(45.0)]])
    errors, max_wheel = closed_loop(pose0, lambda t: circle_point(t)[None], 20.0, sim_hz=500, gamma=(0, 0.0, 0.38))
    assert errors[-100:, 0].max() < 0.03
    assert max_wheel <= P.wheel_speed_max_radps


def test_closed_loop_six_robots_converge_to_moving_hexagon() -> None:
    rng = np.random.default_rng(3)
    pose0 = np.column_stack([np.linspace(-1.5, 1.5, 6), np.full(6, -1.6), rng.uniform(-math.pi, math.pi, 6)])
    errors, max_wheel = closed_loop(pose0, hexagon_slots, 25.0, sim_hz=500)
    assert errors[0].max() > 1.0
    assert errors[-1].max() < 0.03
    assert errors[-100:].max() < 0.03
    assert max_wheel <= P.wheel_speed_max_radps


def test_unconstrained_optimum_is_returned_exactly_when_feasible_and_osqp_runs_otherwise() -> None:
    """The shortcut may only answer when no constraint binds, and then it is OSQP's answer, only exact."""
    from dataclasses import replace as dc_replace

    tight = dc_replace(S_OSQP, eps_abs=1e-9, eps_rel=1e-9, max_iter=100000, exact_if_inactive=False)
    p0 = np.array([[0.0, 0.0], [1.0, -1.0]])
    vel = np.array([[0.05, 0.0], [0.0, 0.05]])
    ref = ramp_ref(p0 + 0.02, vel)  # small error: no bound binds
    fast, osqp_only = FormationMpc(S_OSQP, 2), FormationMpc(tight, 2)
    u_fast = fast.solve(np.column_stack([p0, vel]), ref)
    u_ref = osqp_only.solve(np.column_stack([p0, vel]), ref)
    assert fast.last_info.exact and fast.exact_solves == 1 and fast.last_info.iterations == 0
    assert not osqp_only.last_info.exact and osqp_only.last_info.iterations > 0
    np.testing.assert_allclose(u_fast, u_ref, atol=1e-6)
    # a large error saturates the input box: the shortcut must not answer, OSQP does (bounds respected)
    far = ramp_ref(p0 + 5.0, vel)
    u_far = fast.solve(np.column_stack([p0, vel]), far)
    assert not fast.last_info.exact and fast.last_info.iterations > 0 and fast.exact_solves == 1
    assert np.all(np.abs(u_far) <= S.u_max_mps2 + 1e-9)
    np.testing.assert_allclose(np.abs(u_far), S.u_max_mps2, atol=1e-3)  # pushing at the limit
    # back to a small error after OSQP ran: the shortcut answers again and matches a tight OSQP solve
    u2 = fast.solve(np.column_stack([p0, vel]), ref)
    assert fast.last_info.exact
    np.testing.assert_allclose(u2, u_ref, atol=1e-6)


# =========================================================================== active-set solver (default)


def test_active_set_equals_a_tight_osqp_solve_on_saturated_transients() -> None:
    """The exact solver's answer is the QP's optimum: a 1e-10-tolerance OSQP solve agrees to 1e-6 m/s²
    over 40 closed-loop ticks from random starts (boxes and velocity rows binding)."""
    tight = dataclasses.replace(S_OSQP, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, exact_if_inactive=False)
    n = 8
    exact, reference = FormationMpc(S, n), FormationMpc(tight, n)
    z, _ = random_problem(n, seed=11)
    a1, b1 = double_integrator_zoh(S.dt_s)
    rng = np.random.default_rng(12)
    centre, vel = rng.uniform(-3.0, 3.0, (n, 2)), rng.uniform(-0.2, 0.2, (n, 2))
    constrained = 0
    for k in range(40):
        ref = ramp_ref(centre + vel * k * S.dt_s, vel)
        u = exact.solve(z, ref)
        u_ref = reference.solve(z, ref)
        assert exact.last_info.ok and exact.last_info.status == "solved" and not exact.last_info.braking.any()
        np.testing.assert_allclose(exact.last_inputs, reference.last_inputs, atol=1e-6)
        constrained += int(exact.last_info.iterations > 0)
        assert exact.last_info.exact == (exact.last_info.iterations == 0)
        for axis in range(2):
            s = z[:, [axis, axis + 2]] @ a1.T + u[:, [axis]] @ b1.T
            z[:, axis], z[:, axis + 2] = s[:, 0], s[:, 1]
        np.testing.assert_allclose(u, u_ref, atol=1e-6)
    assert constrained >= 30  # the constraints bound in most ticks: not the trivial case
    assert exact.setups == 0  # no OSQP problem was ever set up


def test_active_set_block_that_fails_brakes_that_robot_only() -> None:
    capped = dataclasses.replace(S, active_set_max_iter=1)
    z0 = np.array([[50.0, 0.0, 0.0, 0.0], [0.01, 0.0, 0.0, 0.0]])  # robot 0: many rows bind; robot 1: none
    ref = np.zeros((2, S.horizon, 4))
    mpc = FormationMpc(capped, 2)
    u = mpc.solve(z0, ref)
    np.testing.assert_array_equal(mpc.last_info.braking, [True, False])
    assert mpc.last_info.ok and mpc.last_info.status == "maximum iterations reached (1 of 2 robots braking)"
    np.testing.assert_allclose(u[0], [0.0, 0.0])  # at rest: braking is zero
    np.testing.assert_allclose(u[1], FormationMpc(S, 1).solve(z0[1:], ref[1:])[0], atol=1e-12)


def test_solver_setting_is_validated() -> None:
    with pytest.raises(ValueError, match=r"MpcSettings.solver must be one of active_set, osqp \(got 'qp'\)"):
        MpcSettings(solver="qp")
    with pytest.raises(ValueError, match="active_set_max_iter"):
        MpcSettings(active_set_max_iter=0)
