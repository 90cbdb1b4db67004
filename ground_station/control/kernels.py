"""Compiled per-tick parts of the ground robots' controller (:mod:`ground_station.control.ugv`).

Formation MPC (:class:`ground_station.control.ugv.FormationMpc`): one call per control tick does,
for every active robot: the sanity check of its estimate and reference, the QP vectors q of its
two axis blocks, their velocity bounds, and the exact solve of both blocks
(:func:`ground_station.control.dense_qp.solve_one`). The OSQP path of the MPC takes its bounds
from the same :func:`block_bounds` and its q from the same two maps (vectorised over robots),
so both solvers see the same QP.

Feedback linearisation and wheels (:func:`ground_station.control.ugv.fl_step`, the wheel scaling
of :func:`ground_station.control.ugv.wheels_from_twist`): :func:`fl_one` and :func:`wheels_one` per
robot, :func:`fl_wheels_step` for the whole team in one call. These are the only implementation of
those laws; the Python functions of :mod:`ground_station.control.ugv` call them.
"""


from __future__ import annotations

import math

import numpy as np
from numba import njit

from .dense_qp import SOLVED, FloatArray, IntArray, solve_one, unconstrained, workspace


@njit(cache=True)
def block_bounds(  # pragma: no cover - compiled
    v0: FloatArray, umax: float, vmax: float, dt: float, nc: int, lo: FloatArray, hi: FloatArray
) -> None:
    """Rows of one block per initial velocity ``v0[b]`` (m/s): ``lo``/``hi`` (B, Nc + Np).

    Input rows |a| ≤ u_max, then velocity rows in units of summed inputs, v_i − v0 = dt · C U, with
    the bound at step i relaxed to what is reachable from v0 at full acceleration:
    v_hi,i = max(v_max, v0 − i·u_max·dt), v_lo,i = min(−v_max, v0 + i·u_max·dt).
    """
    ncon = lo.shape[1]
    for b in range(v0.shape[0]):
        v = v0[b]
        for c in range(nc):
            lo[b, c] = -umax
            hi[b, c] = umax
        for i in range(ncon - nc):
            reach = (i + 1) * (umax * dt)
            lo[b, nc + i] = (min(-vmax, v + reach) - v) / dt
            hi[b, nc + i] = (max(vmax, v - reach) - v) / dt


@njit(cache=True)
def block_q(  # pragma: no cover - compiled
    z: FloatArray, ref_flat: FloatArray, q_from_z: FloatArray, q_from_ref: FloatArray, j: int, q: FloatArray
) -> None:
    """q of robot ``j``'s two blocks into ``q`` (2, Nc): ``z[j] @ M + ref_flat[j] @ N`` split by axis."""
    nc = q.shape[1]
    for c in range(2 * nc):
        e = 0.0
        for i in range(4):
            e += z[j, i] * q_from_z[i, c]
        for i in range(ref_flat.shape[1]):
            e += ref_flat[j, i] * q_from_ref[i, c]
        q[c // nc, c % nc] = e


@njit(cache=True)
def formation_tick(  # pragma: no cover - compiled
    z: FloatArray,
    ref_flat: FloatArray,
    active: np.ndarray,
    q_from_z: FloatArray,
    q_from_ref: FloatArray,
    hinv: FloatArray,
    acols: IntArray,
    avals: FloatArray,
    gcols: IntArray,
    gvals: FloatArray,
    aga: FloatArray,
    umax: float,
    vmax: float,
    dt: float,
    sane: float,
    max_iter: int,
    u_seq: FloatArray,
    braking: np.ndarray,
    status: IntArray,
    iters: IntArray,
) -> tuple[int, int, int, int, int]:
    """Solve the MPC of every active robot exactly; returns ``(iterations, active robots, braking
    robots, robots with an unsolved block, worst status)``.

    In: ``z`` (m, 4), ``ref_flat`` (m, 4·Np), ``active`` (m,) bool. Out: ``u_seq`` (≥ m, Nc, 2) input
    sequences (zeros for inactive and braking robots), ``braking`` (m,) (robots whose estimate or
    reference is not finite or beyond ``sane``, or whose block was not solved: the caller gives them
    the braking input), ``status`` (m,) the worse of the two blocks' statuses, ``iters`` (m,) both
    blocks' iterations. ``hinv`` = H⁻¹; A, G = A H⁻¹ (padded) and A H⁻¹ Aᵀ of a block (:func:`dense_qp.dense_rows`).
    """
    m = z.shape[0]
    nc = q_from_z.shape[1] // 2
    ncon = avals.shape[0]
    ws = workspace(nc, ncon)
    x0 = np.empty(nc)
    q = np.empty((2, nc))
    v0 = np.empty(2)
    lo = np.empty((2, ncon))
    hi = np.empty((2, ncon))
    x = np.empty(nc)
    y = np.empty(ncon)
    u_seq[:] = 0.0
    for j in range(m):
        braking[j] = False
        status[j] = SOLVED
        iters[j] = 0
        if not active[j]:
            continue
        ok = True
        for i in range(4):
            if not abs(z[j, i]) <= sane:  # NaN compares False
                ok = False
        for i in range(ref_flat.shape[1]):
            if not abs(ref_flat[j, i]) <= sane:
                ok = False
        if not ok:
            braking[j] = True
            continue
        block_q(z, ref_flat, q_from_z, q_from_ref, j, q)
        v0[0] = z[j, 2]
        v0[1] = z[j, 3]
        block_bounds(v0, umax, vmax, dt, nc, lo, hi)
        for axis in range(2):
            unconstrained(hinv, q[axis], x0)
            st, it = solve_one(acols, avals, gcols, gvals, aga, x0, lo[axis], hi[axis], max_iter, x, y, ws)
            iters[j] += it
            if st != SOLVED:
                status[j] = max(status[j], st)
                braking[j] = True
            else:
                for c in range(nc):
                    u_seq[j, c, axis] = min(umax, max(-umax, x[c]))
        if braking[j]:
            for c in range(nc):
                u_seq[j, c, 0] = 0.0
                u_seq[j, c, 1] = 0.0
    n_act = n_brake = n_failed = worst = total = 0
    for j in range(m):
        n_act += 1 if active[j] else 0
        n_brake += 1 if braking[j] else 0
        n_failed += 1 if status[j] != SOLVED else 0
        worst = max(worst, status[j])
        total += iters[j]
    return total, n_act, n_brake, n_failed, worst


@njit(cache=True)
def fl_one(  # pragma: no cover - compiled
    xi: float, phi: float, u0: float, u1: float, dt: float, xi_min: float, vmax: float, allow_reverse: bool,
    omega_max: float,
) -> tuple[float, float]:
    """Dynamic compensator (paper Eq. 11) of one robot: ``(v, ω)``; see :func:`ugv.fl_step`.
    ``omega_max`` = inf for no cap."""
    if not (math.isfinite(xi) and math.isfinite(phi) and math.isfinite(u0) and math.isfinite(u1)):
        return 0.0, 0.0
    c, s = math.cos(phi), math.sin(phi)
    a_par = u0 * c + u1 * s
    a_perp = u1 * c - u0 * s
    xn = min(max(xi + a_par * dt, -vmax), vmax)
    if not allow_reverse:
        xn = max(xn, 0.0)
    regular = abs(xn) >= xi_min
    if regular:
        om = a_perp / xn
    elif allow_reverse:  # direction of motion: that of ξ⁺, or of a_∥ when ξ⁺ = 0 exactly
        sign_low = -1.0 if xn < 0.0 else (1.0 if xn > 0.0 else (-1.0 if a_par < 0.0 else 1.0))
        om = a_perp / (sign_low * xi_min)
    elif a_par < 0.0:  # acceleration behind the robot: turn in place at full rate toward it
        full = math.hypot(u0, u1) / xi_min
        om = full if a_perp >= 0.0 else -full
    else:
        om = a_perp / xi_min
    om = min(max(om, -omega_max), omega_max)
    return xn, om


@njit(cache=True)
def wheels_one(  # pragma: no cover - compiled
    v: float, om: float, r: float, h: float, wmax: float, eff_r: float, eff_l: float
) -> tuple[float, float]:
    """Wheel setpoints ``(right, left)`` (rad/s) of one robot (paper Eqs. 6–7), each divided by its
    known effectiveness (1 = healthy), both scaled by one factor so the larger is at most ``wmax``."""
    if not math.isfinite(v):
        v = 0.0
    if not math.isfinite(om):
        om = 0.0
    wr = (v + h * om) / r / eff_r
    wl = (v - h * om) / r / eff_l
    peak = max(abs(wr), abs(wl))
    scale = wmax / peak if peak > wmax else 1.0
    return min(max(wr * scale, -wmax), wmax), min(max(wl * scale, -wmax), wmax)  # clip: rounding only


@njit(cache=True)
def _effectiveness(e: float) -> float:  # pragma: no cover - compiled
    """A wheel's known effectiveness taken within [1e-3, 1] (as ``np.clip``: NaN stays NaN)."""
    if e < 1e-3:
        return 1e-3
    if e > 1.0:
        return 1.0
    return e


@njit(cache=True)
def fl_wheels_step(  # pragma: no cover - compiled
    xi: FloatArray, phi: FloatArray, u: FloatArray, active: np.ndarray, dt: float, xi_min: float,
    vmax: FloatArray, allow_reverse: bool, omega_max: float, r: FloatArray, h: FloatArray, wmax: FloatArray,
    eff: FloatArray, wheels: FloatArray, twist: FloatArray,
) -> None:
    """FL then wheels for every robot: ``wheels`` (n, 2) [right, left] and the ``twist`` (n, 2)
    [v, ω] the wheels achieve (with effectiveness ``eff`` (n, 2), each taken within [1e-3, 1]);
    inactive robots get zeros."""
    for j in range(xi.shape[0]):
        if not active[j]:
            wheels[j, 0] = wheels[j, 1] = twist[j, 0] = twist[j, 1] = 0.0
            continue
        e_r, e_l = _effectiveness(eff[j, 0]), _effectiveness(eff[j, 1])
        v, om = fl_one(xi[j], phi[j], u[j, 0], u[j, 1], dt, xi_min, vmax[j], allow_reverse, omega_max)
        wr, wl = wheels_one(v, om, r[j], h[j], wmax[j], e_r, e_l)
        wheels[j, 0], wheels[j, 1] = wr, wl
        ar, al = wr * e_r, wl * e_l
        twist[j, 0] = r[j] * (ar + al) * 0.5
        twist[j, 1] = r[j] * (ar - al) / (2.0 * h[j])


@njit(cache=True)
def fl_batch(  # pragma: no cover - compiled
    xi: FloatArray, phi: FloatArray, u: FloatArray, dt: float, xi_min: float, vmax: FloatArray,
    allow_reverse: bool, omega_max: float, v: FloatArray, om: FloatArray,
) -> None:
    """:func:`fl_one` for every robot into ``v``, ``om`` (n,)."""
    for j in range(xi.shape[0]):
        v[j], om[j] = fl_one(xi[j], phi[j], u[j, 0], u[j, 1], dt, xi_min, vmax[j], allow_reverse, omega_max)


@njit(cache=True)
def wheels_batch(  # pragma: no cover - compiled
    v: FloatArray, om: FloatArray, r: FloatArray, h: FloatArray, wmax: FloatArray, eff: FloatArray,
    wr: FloatArray, wl: FloatArray,
) -> None:
    """:func:`wheels_one` for every robot into ``wr``, ``wl`` (n,)."""
    for j in range(v.shape[0]):
        wr[j], wl[j] = wheels_one(v[j], om[j], r[j], h[j], wmax[j], eff[j, 0], eff[j, 1])


@njit(cache=True)
def formation_reference(  # pragma: no cover - compiled
    leader_xy: FloatArray, leader_vxy: FloatArray, yaw: float, yaw_rate: float, slots: FloatArray,
    d_off: FloatArray, d_rate: FloatArray, dt: float, slot_pos: FloatArray, z_ref: FloatArray,
) -> None:
    """Each follower's slot and MPC reference from the leader's ground-projected pose (leader–follower
    formation, paper Eq. 10): ``slots`` (n, 2) [distance_m, angle_rad from the leader's heading],
    impedance offsets ``d_off`` (n, 2) m and ``d_rate`` (n, 2) m/s. Out: ``slot_pos`` (n, 2) and
    ``z_ref`` (n, Np, 4), the reference moving on at the slot's velocity, [x, y, ẋ, ẏ] at k+1 … k+Np."""
    for j in range(slots.shape[0]):
        ang = yaw + slots[j, 1]
        ox, oy = slots[j, 0] * math.cos(ang), slots[j, 0] * math.sin(ang)
        slot_pos[j, 0], slot_pos[j, 1] = leader_xy[0] + ox, leader_xy[1] + oy
        px, py = slot_pos[j, 0] + d_off[j, 0], slot_pos[j, 1] + d_off[j, 1]
        vx = leader_vxy[0] + yaw_rate * -oy + d_rate[j, 0]
        vy = leader_vxy[1] + yaw_rate * ox + d_rate[j, 1]
        for i in range(z_ref.shape[1]):
            t = (i + 1) * dt
            z_ref[j, i, 0], z_ref[j, i, 1] = px + vx * t, py + vy * t
            z_ref[j, i, 2], z_ref[j, i, 3] = vx, vy


@njit(cache=True)
def hold_in_box(  # pragma: no cover - compiled
    z_ref: FloatArray, x_lo: float, x_hi: float, y_lo: float, y_hi: float, moved: np.ndarray
) -> None:
    """Hold MPC references ``z_ref`` (n, Np, 4: x, y, ẋ, ẏ) in the box, in place: a position beyond
    it moved onto its edge and its velocity along that axis set to 0; ``moved`` (n,) bool out: whose
    were (:meth:`ground_station.geofence.Geofence.hold_inside`)."""
    for j in range(z_ref.shape[0]):
        m = False
        for i in range(z_ref.shape[1]):
            for axis, lo, hi in ((0, x_lo, x_hi), (1, y_lo, y_hi)):
                p = z_ref[j, i, axis]
                if p < lo or p > hi:
                    z_ref[j, i, axis] = lo if p < lo else hi
                    z_ref[j, i, axis + 2] = 0.0
                    m = True
        moved[j] = m


@njit(cache=True)
def outside_box(  # pragma: no cover - compiled
    xy: FloatArray, x_lo: float, x_hi: float, y_lo: float, y_hi: float, out: np.ndarray
) -> None:
    """``out`` (n,) bool: which rows of ``xy`` (n, 2) lie outside the box (NaN rows: inside)."""
    for j in range(xy.shape[0]):
        x, y = xy[j, 0], xy[j, 1]
        out[j] = x < x_lo or x > x_hi or y < y_lo or y > y_hi


def warm_up() -> None:
    """Call every kernel the control tick uses once, with the argument types the tick passes, so that
    numba compiles them (or loads them from its cache) before a run's loop, never inside it."""
    f1, f2 = np.zeros(1), np.zeros((1, 2))
    on = np.ones(1, dtype=np.bool_)
    formation_reference(np.zeros(2), np.zeros(2), 0.0, 0.0, f2, f2, f2, 0.02, np.empty((1, 2)), np.empty((1, 2, 4)))
    hold_in_box(np.zeros((1, 2, 4)), -1.0, 1.0, -1.0, 1.0, np.empty(1, dtype=np.bool_))
    outside_box(np.zeros((1, 2)), -1.0, 1.0, -1.0, 1.0, np.empty(1, dtype=np.bool_))
    fl_wheels_step(
        f1, f1, f2, on, 0.02, 0.05, np.ones(1), True, math.inf, np.ones(1), np.ones(1), np.ones(1), np.ones((1, 2)),
        np.empty((1, 2)), np.empty((1, 2)),
    )  # fmt: skip
    fl_batch(f1, f1, f2, 0.02, 0.05, np.ones(1), True, math.inf, np.empty(1), np.empty(1))
    wheels_batch(f1, f1, np.ones(1), np.ones(1), np.ones(1), np.ones((1, 2)), np.empty(1), np.empty(1))
    block_bounds(np.zeros(2), 1.0, 0.3, 0.02, 1, np.empty((2, 3)), np.empty((2, 3)))
