"""Exact dual active-set solver for many small dense QPs sharing one Hessian and one constraint matrix.

Each block ``b`` is the strictly convex QP

    min_x ½ xᵀ H x + q_bᵀ x   s.t.   lo_b ≤ A x ≤ hi_b

with ``H`` (n, n) symmetric positive definite and ``A`` (m, n) the same for every block, ``q``, ``lo``
and ``hi`` per block (±inf for an absent side). The formation MPC is exactly this: one block per
robot and axis, ``n = Nc`` inputs, ``m = Nc + Np`` rows (paper Remark 1: the linearised model is the
same for every robot), so the whole team is solved in one compiled call.

Method: Goldfarb and Idnani's dual active-set method (Math. Programming 27, 1983), the algorithm of
``quadprog`` and, in its dual form, DAQP. It starts at the unconstrained minimiser −H⁻¹q (dual
feasible), adds the most violated constraint, and takes full or partial steps that keep every
multiplier ≥ 0, dropping a constraint whose multiplier would turn negative. Every iterate is the
optimum over its working set, so when no constraint is violated the result is the QP's optimum
(up to rounding), not an approximation to a tolerance like ADMM's. With n = 5 the working set holds
at most five constraints; each iteration is a few dozen flops, and a block needs about as many
iterations as it has active constraints (none when the unconstrained optimum is feasible).

Written for numba (compiled once, cached next to this file); with ``NUMBA_DISABLE_JIT=1`` the same
code runs as plain Python.

Multipliers follow OSQP's convention: ``H x + q + Aᵀ y = 0``, ``y_i ≥ 0`` where the upper bound is
active, ``y_i ≤ 0`` where the lower bound is, 0 elsewhere.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt
from numba import njit

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SOLVED: Final = 0
INFEASIBLE: Final = 1
MAX_ITER: Final = 2
STATUS_TEXT: Final = {SOLVED: "solved", INFEASIBLE: "primal infeasible", MAX_ITER: "maximum iterations reached"}

Workspace = tuple[FloatArray, IntArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]

_FEAS_TOL = 1e-9  # a row counts as violated beyond this (relative to max(1, |bound|))
_DEP_TOL = 1e-12  # ‖z‖² below this (relative): the new constraint depends on the working set


@njit(cache=True)
def _step_dirs(  # pragma: no cover - compiled
    ga: FloatArray, aga: FloatArray, p: int, psign: float, wrows: IntArray, wsign: FloatArray, k: int,
    z: FloatArray, r: FloatArray, mw: FloatArray,
) -> None:
    """Primal direction z = H⁻¹(n_p − N r) and dual direction r = (NᵀH⁻¹N)⁻¹ NᵀH⁻¹ n_p, N = working set.

    ``ga`` (m, n) holds H⁻¹aᵢ per row, ``aga`` (m, m) = A H⁻¹ Aᵀ; ``mw`` is (n, n) scratch. The k×k
    system is solved by a Cholesky factorisation in place (k ≤ n, the working set is independent).
    """
    n = z.shape[0]
    for i in range(n):
        z[i] = psign * ga[p, i]
    if k == 0:
        return
    for j in range(k):
        r[j] = wsign[j] * psign * aga[wrows[j], p]
        for l in range(j + 1):
            mw[j, l] = wsign[j] * wsign[l] * aga[wrows[j], wrows[l]]
    # Cholesky M = L Lᵀ (lower triangle of mw), then L Lᵀ r = rhs
    for j in range(k):
        d = mw[j, j]
        for l in range(j):
            d -= mw[j, l] * mw[j, l]
        d = np.sqrt(max(d, 1e-300))
        mw[j, j] = d
        for i in range(j + 1, k):
            e = mw[i, j]
            for l in range(j):
                e -= mw[i, l] * mw[j, l]
            mw[i, j] = e / d
    for j in range(k):
        e = r[j]
        for l in range(j):
            e -= mw[j, l] * r[l]
        r[j] = e / mw[j, j]
    for j in range(k - 1, -1, -1):
        e = r[j]
        for l in range(j + 1, k):
            e -= mw[l, j] * r[l]
        r[j] = e / mw[j, j]
    for j in range(k):
        c = r[j] * wsign[j]
        row = wrows[j]
        for i in range(n):
            z[i] -= c * ga[row, i]


@njit(cache=True)
def workspace(n: int, m: int) -> Workspace:  # pragma: no cover - compiled
    """Scratch arrays of :func:`solve_one` for n variables and m rows (allocate once per batch)."""
    return (np.empty(m), np.empty(n, dtype=np.int64), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
            np.empty((n, n)))


@njit(cache=True)
def solve_one(  # pragma: no cover - compiled
    hinv: FloatArray, a: FloatArray, ga: FloatArray, aga: FloatArray, q: FloatArray, lo: FloatArray,
    hi: FloatArray, max_iter: int, x: FloatArray, y: FloatArray,
    ws: Workspace,
) -> tuple[int, int]:
    """One block: ``x`` (n,) and ``y`` (m,) out; ``(status, iterations)``. ``ga``/``aga`` from
    :func:`products`, ``ws`` from :func:`workspace`."""
    ax, wrows, wsign, lam, z, r, mw = ws
    n = hinv.shape[0]
    m = a.shape[0]
    for i in range(n):
        e = 0.0
        for j in range(n):
            e -= hinv[i, j] * q[j]
        x[i] = e
    k = 0
    iters = 0
    status = SOLVED
    while True:
        # most violated constraint (scaled by the bound's size)
        worst = _FEAS_TOL
        p = -1
        psign = 1.0
        for i in range(m):
            v = 0.0
            for j in range(n):
                v += a[i, j] * x[j]
            ax[i] = v
            if v < lo[i]:
                viol = (lo[i] - v) / max(1.0, abs(lo[i]))
                if viol > worst:
                    worst, p, psign = viol, i, 1.0
            elif v > hi[i]:
                viol = (v - hi[i]) / max(1.0, abs(hi[i]))
                if viol > worst:
                    worst, p, psign = viol, i, -1.0
        if p < 0:
            break
        bound = lo[p] if psign > 0.0 else -hi[p]
        npx = psign * ax[p]
        nn = aga[p, p]  # n_pᵀ H⁻¹ n_p > 0 unless the row is zero
        lam_p = 0.0
        added = False
        while not added:
            iters += 1
            if iters > max_iter:
                status = MAX_ITER
                break
            _step_dirs(ga, aga, p, psign, wrows, wsign, k, z, r, mw)
            # partial step: the largest t keeping every working multiplier >= 0
            t1 = np.inf
            drop = -1
            for j in range(k):
                if r[j] > 0.0:
                    tj = lam[j] / r[j]
                    if tj < t1:
                        t1, drop = tj, j
            zn = 0.0
            for i in range(n):
                zn += z[i] * psign * a[p, i]
            if zn <= _DEP_TOL * max(1.0, nn):
                if drop < 0:
                    status = INFEASIBLE
                    break
                t = t1  # dual step only
            else:
                t2 = (bound - npx) / zn
                t = min(t1, t2)
                for i in range(n):
                    x[i] += t * z[i]
                npx += t * zn
                if t2 <= t1:
                    for j in range(k):
                        lam[j] -= t * r[j]
                    wrows[k], wsign[k], lam[k] = p, psign, lam_p + t
                    k += 1
                    added = True
                    continue
            for j in range(k):
                lam[j] -= t * r[j]
            lam_p += t
            # drop constraint `drop` from the working set
            for j in range(drop, k - 1):
                wrows[j], wsign[j], lam[j] = wrows[j + 1], wsign[j + 1], lam[j + 1]
            k -= 1
        if status != SOLVED:
            break
    for i in range(m):
        y[i] = 0.0
    for j in range(k):
        y[wrows[j]] = -wsign[j] * lam[j]
    return status, iters


@njit(cache=True)
def solve_blocks(  # pragma: no cover - compiled
    hinv: FloatArray, a: FloatArray, q: FloatArray, lo: FloatArray, hi: FloatArray, max_iter: int,
    x: FloatArray, y: FloatArray, status: IntArray, iters: IntArray,
) -> None:
    """Solve every block: ``q`` (B, n), ``lo``/``hi`` (B, m) in; ``x`` (B, n), ``y`` (B, m),
    ``status`` (B,) (:data:`SOLVED`, :data:`INFEASIBLE`, :data:`MAX_ITER`) and ``iters`` (B,) out.

    ``hinv`` is H⁻¹ (n, n). ``max_iter`` caps the iterations of one block. On a failed block ``x``
    is the last iterate (the optimum over the constraints added so far), not feasible.
    """
    ga, aga = products(hinv, a)
    ws = workspace(hinv.shape[0], a.shape[0])
    for b in range(q.shape[0]):
        s, it = solve_one(hinv, a, ga, aga, q[b], lo[b], hi[b], max_iter, x[b], y[b], ws)
        status[b] = s
        iters[b] = it


@njit(cache=True)
def products(hinv: FloatArray, a: FloatArray) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled
    """``(G, A H⁻¹ Aᵀ)``, row i of G = (H⁻¹ aᵢ)ᵀ (H symmetric): what :func:`solve_one` needs of H and A."""
    ga = a @ hinv
    return ga, ga @ a.T


def solve(
    hinv: FloatArray, a: FloatArray, q: FloatArray, lo: FloatArray, hi: FloatArray, max_iter: int = 200
) -> tuple[FloatArray, FloatArray, IntArray, IntArray]:
    """Convenience wrapper around :func:`solve_blocks` allocating the outputs: ``(x, y, status, iters)``."""
    qq = np.ascontiguousarray(q, dtype=np.float64)
    nb = qq.shape[0]
    x = np.empty((nb, hinv.shape[0]))
    y = np.empty((nb, a.shape[0]))
    status = np.empty(nb, dtype=np.int64)
    iters = np.empty(nb, dtype=np.int64)
    solve_blocks(
        np.ascontiguousarray(hinv, dtype=np.float64),
        np.ascontiguousarray(a, dtype=np.float64),
        qq,
        np.ascontiguousarray(lo, dtype=np.float64),
        np.ascontiguousarray(hi, dtype=np.float64),
        int(max_iter),
        x,
        y,
        status,
        iters,
    )
    return x, y, status, iters
