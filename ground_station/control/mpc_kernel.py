"""Compiled per-tick parts of the formation MPC (:class:`ground_station.control.ugv.FormationMpc`).

One call per control tick does, for every active robot: the sanity check of its estimate and
reference, the QP vectors q of its two axis blocks, their velocity bounds, and the exact solve of
both blocks (:func:`ground_station.control.dense_qp.solve_one`). The OSQP path of the MPC takes its
bounds from the same :func:`block_bounds` and its q from the same two maps (vectorised over robots),
so both solvers see the same QP.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .dense_qp import SOLVED, FloatArray, IntArray, solve_one, workspace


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
    a: FloatArray,
    ga: FloatArray,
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
) -> None:
    """Solve the MPC of every active robot exactly.

    In: ``z`` (m, 4), ``ref_flat`` (m, 4·Np), ``active`` (m,) bool. Out: ``u_seq`` (≥ m, Nc, 2) input
    sequences (zeros for inactive and braking robots), ``braking`` (m,) (robots whose estimate or
    reference is not finite or beyond ``sane``, or whose block was not solved: the caller gives them
    the braking input), ``status`` (m,) the worse of the two blocks' statuses, ``iters`` (m,) both
    blocks' iterations.
    """
    m = z.shape[0]
    nc = q_from_z.shape[1] // 2
    ncon = a.shape[0]
    ws = workspace(nc, ncon)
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
            st, it = solve_one(hinv, a, ga, aga, q[axis], lo[axis], hi[axis], max_iter, x, y, ws)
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
