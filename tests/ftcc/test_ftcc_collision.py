"""Impedance collision avoidance (paper §3.2) and the CBF safety filter."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from ground_station.ftcc.collision import (
    CbfFilter,
    CbfSettings,
    ImpedanceSettings,
    ImpedanceState,
    impedance_step,
    repulsive_forces,
)

DT_S = 0.02  # 50 Hz
SAFETY_DISTANCE_M = 0.4
U_MAX = 0.5
KP, KD = 2.0, 2.5


# --------------------------------------------------------------------------- impedance


def test_force_zero_outside_radius_and_grows_inside() -> None:
    s = ImpedanceSettings()
    mags = []
    for d in (1.0, 0.71, 0.6, 0.5, 0.4, 0.3):
        f = repulsive_forces(np.array([[0.0, 0.0], [d, 0.0]]), s)
        assert np.allclose(f[0], -f[1])  # equal and opposite
        assert f[0, 0] <= 0.0 and f[0, 1] == 0.0  # robot 0 pushed away from robot 1 (−x)
        mags.append(abs(f[0, 0]))
    assert mags[0] == 0.0 and mags[1] == 0.0
    assert all(b > a for a, b in itertools.pairwise(mags[1:]))
    f = repulsive_forces(np.array([[0.0, 0.0], [1e-4, 0.0]]), s)
    assert abs(f[0, 0]) == pytest.approx(s.max_force_n)


def test_force_ignores_unknown_and_handles_coincident() -> None:
    f = repulsive_forces(np.array([[0.0, 0.0], [math.nan, 0.0], [0.0, 0.0]]))
    assert np.all(np.isfinite(f))
    assert np.allclose(f[1], 0.0)
    assert np.allclose(f[0], -f[2]) and abs(f[0, 0]) > 0


def test_stopped_robot_pushes_but_gets_no_offset() -> None:
    st = ImpedanceState.zeros(2)
    pos = np.array([[0.0, 0.0], [0.3, 0.0]])
    active = np.array([True, False])
    for _ in range(50):
        st = impedance_step(st, pos, active, DT_S)
    assert st.offset_m[0, 0] < -0.05  # the active follower's reference moves away
    assert np.allclose(st.offset_m[1], 0.0) and np.allclose(st.offset_rate_mps[1], 0.0)
    assert np.linalg.norm(st.offset_m[0]) <= ImpedanceSettings().max_offset_m + 1e-12


def test_offset_relaxes_to_zero_and_is_stable_for_large_steps() -> None:
    st = ImpedanceState(np.array([[0.3, -0.2]]), np.array([[0.0, 0.5]]))
    for _ in range(20):
        st = impedance_step(st, np.zeros((1, 2)), None, 0.5)  # exact ZOH: stable at any dt
    assert np.linalg.norm(st.offset_m) < 1e-3
    with pytest.raises(ValueError):
        st.offset_m[0, 0] = 1.0  # read-only state


def test_impedance_validation() -> None:
    with pytest.raises(ValueError):
        ImpedanceSettings(mass_kg=0.0)
    with pytest.raises(ValueError):
        ImpedanceSettings(damping_nspm=-1.0)
    with pytest.raises(ValueError):
        impedance_step(ImpedanceState.zeros(2), np.zeros((3, 2)), None, DT_S)


# --------------------------------------------------------------------------- head-on simulation


def head_on(mode: str, lateral_offset_m: float = 0.05, duration_s: float = 14.0) -> tuple[float, np.ndarray, int]:
    """Two double integrators whose references cross head-on at 0.3 m/s each.

    The nominal input is a saturated PD on the reference (plus the impedance offset in mode
    ``impedance``); ``cbf`` filters it. Returns the minimum separation (m), final positions, and
    the filter's fallback count.
    """
    p = np.array([[-1.5, 0.0], [1.5, lateral_offset_m]])
    v = np.array([[0.3, 0.0], [-0.3, 0.0]])
    p_ref0, v_ref = p.copy(), v.copy()
    imp = ImpedanceState.zeros(2)
    cbf = CbfFilter(2, CbfSettings(safety_distance_m=SAFETY_DISTANCE_M, accel_max_mps2=U_MAX))
    d_min = math.inf
    for k in range(int(duration_s / DT_S)):
        ref, ref_v = p_ref0 + v_ref * k * DT_S, v_ref
        if mode == "impedance":
            imp = impedance_step(imp, p, None, DT_S)
            ref, ref_v = ref + imp.offset_m, ref_v + imp.offset_rate_mps
        u = np.clip(KP * (ref - p) + KD * (ref_v - v), -U_MAX, U_MAX)
        if mode == "cbf":
            u = cbf.filter(p, v, u)
            assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= U_MAX + 1e-9)
        p = p + v * DT_S + 0.5 * u * DT_S**2
        v = v + u * DT_S
        d_min = min(d_min, float(np.linalg.norm(p[0] - p[1])))
    return d_min, p, cbf.fallback_count


def test_head_on_no_avoidance_collides() -> None:
    d_min, _, _ = head_on("none")
    assert d_min < 0.1  # they meet nose to nose (0.05 m)


def test_head_on_impedance_increases_separation() -> None:
    d_none, _, _ = head_on("none")
    d_imp, _, _ = head_on("impedance")
    assert d_imp > d_none + 0.1  # 0.25 m against 0.05 m; still inside the safety distance


def test_head_on_cbf_keeps_safety_distance() -> None:
    d_min, p, fallbacks = head_on("cbf")
    assert d_min >= SAFETY_DISTANCE_M
    assert fallbacks == 0
    assert p[0, 0] > 1.0 and p[1, 0] < -1.0  # they got past each other


def test_exact_head_on_cbf_stops_short() -> None:
    d_min, _, fallbacks = head_on("cbf", lateral_offset_m=0.0, duration_s=8.0)
    assert d_min >= SAFETY_DISTANCE_M
    assert fallbacks == 0


def test_cbf_around_a_stopped_robot() -> None:
    # Robot 1 is stopped (faulty, not controlled) right on robot 0's path.
    cbf = CbfFilter(2)
    p = np.array([[-1.5, 0.02], [0.0, 0.0]])
    v = np.array([[0.3, 0.0], [0.0, 0.0]])
    active = np.array([True, False])
    d_min = math.inf
    for k in range(int(12.0 / DT_S)):
        ref = np.array([-1.5 + 0.3 * k * DT_S, 0.02])
        u = np.zeros((2, 2))
        u[0] = np.clip(KP * (ref - p[0]) + KD * (np.array([0.3, 0.0]) - v[0]), -U_MAX, U_MAX)
        u = cbf.filter(p, v, u, active)
        assert np.allclose(u[1], 0.0)
        p, v = p + v * DT_S + 0.5 * u * DT_S**2, v + u * DT_S
        d_min = min(d_min, float(np.linalg.norm(p[0] - p[1])))
    assert d_min >= CbfSettings().safety_distance_m
    assert cbf.fallback_count == 0


@pytest.mark.parametrize("solver", ["active_set", "osqp"])
def test_cbf_six_robot_swap(solver: str) -> None:
    rng = np.random.default_rng(7)
    n, worst = 6, math.inf
    for case in range(3):
        th = np.linspace(0.0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 2 * np.pi)
        p = 1.2 * np.stack([np.cos(th), np.sin(th)], axis=1) + rng.normal(0.0, 0.02, (n, 2))
        goal, v = -p.copy(), np.zeros((n, 2))
        cbf = CbfFilter(n, CbfSettings(solver=solver))
        for _ in range(600):
            u = cbf.filter(p, v, np.clip(1.0 * (goal - p) - 1.5 * v, -U_MAX, U_MAX))
            p, v = p + v * DT_S + 0.5 * u * DT_S**2, v + u * DT_S
            dist = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(n, 1)]
            worst = min(worst, float(dist.min()))
        assert cbf.fallback_count == 0, case
    assert worst >= CbfSettings().safety_distance_m


def test_cbf_is_passive_when_far() -> None:
    cbf = CbfFilter(3)
    p = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    u_nom = np.array([[0.1, -0.2], [0.0, 0.3], [-0.4, 0.1]])
    u = cbf.filter(p, np.zeros((3, 2)), u_nom)
    assert np.array_equal(u, u_nom)  # exactly: no pair row binds, so no QP solve is needed
    assert cbf.last_status == "solved" and cbf.exact_count == 1


def test_cbf_shortcut_only_when_no_pair_row_binds() -> None:
    """The nominal input clipped to the box is returned as it is only when it meets every pair row;
    otherwise the QP is solved and the result differs from the nominal input where a row binds."""
    cbf = CbfFilter(2)
    p = np.array([[0.0, 0.0], [0.5, 0.0]])  # 0.5 m apart: inside the barrier's reach
    v = np.array([[0.3, 0.0], [-0.3, 0.0]])  # closing at 0.6 m/s
    u_nom = np.array([[0.9, 0.0], [-0.2, 0.1]])  # robot 0 beyond the 0.5 m/s² box, both closing
    u = cbf.filter(p, v, u_nom)
    assert cbf.exact_count == 0 and cbf.active_set_count == 1  # the closing pair binds: solved
    ci, cj, b, _ = cbf.constraints(p, v, np.ones(2, bool))
    assert float(ci[0] @ u[0] + cj[0] @ u[1]) <= b[0] + 1e-5
    assert u[0, 0] < u_nom[0, 0] and u[1, 0] > u_nom[1, 0]  # both pushed apart
    far = np.array([[0.0, 0.0], [2.5, 0.0]])
    u = cbf.filter(far, np.zeros((2, 2)), u_nom)
    assert cbf.exact_count == 1
    assert np.array_equal(u, np.clip(u_nom, -0.5, 0.5))  # the box projection, exactly


def test_cbf_never_nan_and_brakes_when_infeasible() -> None:
    cbf = CbfFilter(3)
    # Robots 0 and 1 already inside the safety distance and closing fast; robot 2 has no state.
    p = np.array([[0.0, 0.0], [0.3, 0.0], [math.nan, 0.0]])
    v = np.array([[2.0, 0.0], [-2.0, 0.0], [0.0, 0.0]])
    u_nom = np.array([[0.5, 0.0], [-0.5, 0.0], [math.nan, math.nan]])
    u = cbf.filter(p, v, u_nom)
    assert np.all(np.isfinite(u))
    assert np.all(np.abs(u[:2]) <= CbfSettings().accel_max_mps2 + 1e-9)
    assert u[0, 0] < 0 and u[1, 0] > 0  # pushing apart at full braking
    assert np.allclose(u[2], 0.0)
    assert np.allclose(cbf.brake(v[:2]), [[-0.5, 0.0], [0.5, 0.0]])


def test_cbf_validation() -> None:
    with pytest.raises(ValueError):
        CbfSettings(braking_accel_mps2=1.0, accel_max_mps2=0.5)
    with pytest.raises(ValueError):
        CbfSettings(margin_m=-0.1)
    with pytest.raises(ValueError):
        CbfFilter(0)
    with pytest.raises(ValueError):
        CbfFilter(2).filter(np.zeros((3, 2)), np.zeros((2, 2)), np.zeros((2, 2)))


def test_barrier_is_smooth_at_the_margin_and_pushes_back_from_inside() -> None:
    s = CbfSettings()
    cbf = CbfFilter(2, s)
    active = np.array([True, False])
    d_safe = s.safety_distance_m + s.margin_m
    # b (the bound on the pair row) is continuous through the margin, for an approaching pair
    gaps = np.array([-0.02, -1e-3, 0.0, 1e-3, 0.004, 0.005, 0.006, 0.02])
    bs = [float(cbf.constraints(np.array([[0.0, 0.0], [d_safe + g, 0.0]]), np.array([[0.01, 0], [0, 0]]),
                                active)[2][0]) for g in gaps]  # fmt: skip
    assert np.all(np.abs(np.diff(bs)) < 0.1), bs
    # a robot 3 cm inside the margin of a stopped one, pushed toward it, with ±5 mm/s of velocity noise
    # (seed 1045: clipped at zero, the barrier flipped between "push away" and "free" with that noise)
    rng = np.random.default_rng(3)
    p = np.array([[0.0, 0.0], [d_safe - 0.03, 0.0]])
    v = np.zeros((2, 2))
    seen = []
    for _ in range(int(5.0 / DT_S)):
        u = cbf.filter(p, v + rng.normal(0, 0.005, (2, 2)), np.array([[0.5, 0.1], [0.0, 0.0]]), active)
        seen.append((float(np.linalg.norm(p[0] - p[1])), float(u[0, 0])))
        p, v = p + v * DT_S + 0.5 * u * DT_S**2, v + u * DT_S
        v[1] = 0.0
    assert min(d for d, _ in seen) >= d_safe - 0.03 - 1e-6  # no closer than it started
    flips = sum(1 for (_, a), (_, b) in itertools.pairwise(seen) if a * b < 0 and abs(a - b) > 0.3)
    assert flips <= 4  # no banging between "push away" and "free"
    assert seen[-1][0] >= d_safe - 0.005  # back out to the margin


def test_cbf_active_set_is_the_qp_optimum() -> None:
    """Where pair rows bind, the exact active-set answer meets every row and the box, and a tight OSQP
    solve of the same QP agrees with it (six robots swapping places, 60 states from the run)."""
    rng = np.random.default_rng(11)
    n = 6
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    p = 1.2 * np.stack([np.cos(th), np.sin(th)], axis=1) + rng.normal(0.0, 0.02, (n, 2))
    goal, v = -p.copy(), np.zeros((n, 2))
    exact = CbfFilter(n)
    tight = CbfFilter(n, CbfSettings(solver="osqp", eps_abs=1e-10, eps_rel=1e-10, max_iter=200000))
    compared = 0
    for step in range(600):
        u_nom = np.clip(1.0 * (goal - p) - 1.5 * v, -U_MAX, U_MAX)
        before = exact.active_set_count
        u = exact.filter(p, v, u_nom)
        if exact.active_set_count > before and step % 5 == 0:
            ci, cj, b, _ = exact.constraints(p, v, np.ones(n, bool))
            lhs = np.einsum("ij,ij->i", ci, u[exact._pi]) + np.einsum("ij,ij->i", cj, u[exact._pj])
            assert np.all(lhs <= b + 1e-9) and np.all(np.abs(u) <= CbfSettings().accel_max_mps2 + 1e-12)
            np.testing.assert_allclose(u, tight.filter(p, v, u_nom), atol=2e-5)
            compared += 1
        p, v = p + v * DT_S + 0.5 * u * DT_S**2, v + u * DT_S
    assert compared >= 20 and exact.fallback_count == 0
    assert exact.active_set_iterations > 0


def test_cbf_solver_setting_is_validated() -> None:
    with pytest.raises(ValueError, match=r"CbfSettings\.solver"):
        CbfSettings(solver="qp")
