"""Exact dual active-set solver for small strictly convex QPs: the MPC's blocks and the CBF filter.

One problem is

    min_x ½ xᵀ H x + qᵀ x   s.t.   lo ≤ A x ≤ hi

with ``H`` (n, n) symmetric positive definite, ``lo``/``hi`` per row (±inf for an absent side). The
formation MPC is a batch of such problems sharing H and A: one block per robot and axis, ``n = Nc``
inputs, ``m = Nc + Np`` rows (paper Remark 1: the linearised model is the same for every robot), so
the whole team is solved in one compiled call (:func:`solve_blocks`). The CBF safety filter is one
problem with H = I and sparse rows (a pair row touches the four inputs of two robots).

Method: Goldfarb and Idnani's dual active-set method (Math. Programming 27, 1983), the algorithm of
``quadprog`` and, in its dual form, DAQP. It starts at the unconstrained minimiser x₀ = −H⁻¹q (dual
feasible), adds the most violated constraint, and takes full or partial steps that keep every
multiplier ≥ 0, dropping a constraint whose multiplier would turn negative. Every iterate is the
optimum over its working set, so when no constraint is violated the result is the QP's optimum
(up to rounding), not an approximation to a tolerance like ADMM's. A problem needs about as many
iterations as it has active constraints (none when x₀ is feasible); each costs O(k²) for a working
set of k constraints plus one pass over the rows.

Rows are given padded-sparse (:func:`padded`): ``cols``/``vals`` (m, w) hold each row's nonzeros
(unused slots: value 0), for A and for G = A H⁻¹ (row i of G is (H⁻¹aᵢ)ᵀ; G = A when H = I), so a
dense 5-column block and a 200-variable sparse filter run the same code.

Written for numba (compiled once, cached: see ``ground_station/__init__.py``); with ``NUMBA_DISABLE_JIT=1`` the same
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
SOLVERS: Final = ("active_set", "osqp")
"""The QP solvers the MPC and the CBF filter can be set to: this module's exact method, or OSQP."""

Workspace = tuple[IntArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]

_FEAS_TOL = 1e-9  # a row counts as violated beyond this (relative to max(1, |bound|))
_DEP_TOL = 1e-12  # zᵀn_p below this (relative): the new constraint depends on the working set


@njit(cache=True)
def workspace(n: int, m: int) -> Workspace:  # pragma: no cover - compiled
    """Scratch arrays of :func:`solve_one` for n variables and m rows (allocate once per batch)."""
    k = min(n, m)  # the working set never holds more independent constraints than variables
    return (np.empty(k, dtype=np.int64), np.empty(k), np.empty(k), np.empty(n), np.empty(k), np.empty((k, k)))


@njit(cache=True)
def _dot(  # pragma: no cover - compiled
    cols: IntArray, vals: FloatArray, i: int, gcols: IntArray, gvals: FloatArray, j: int
) -> float:
    """Row i of A · row j of G (both padded-sparse)."""
    s = 0.0
    for a in range(cols.shape[1]):
        va = vals[i, a]
        if va == 0.0:
            continue
        c = cols[i, a]
        for b in range(gcols.shape[1]):
            if gcols[j, b] == c:
                s += va * gvals[j, b]
    return s


@njit(cache=True)
def _row_dot_x(  # pragma: no cover - compiled
    cols: IntArray, vals: FloatArray, i: int, x: FloatArray, dense: bool
) -> float:
    s = 0.0
    if dense:  # the row holds every column in order: no indirection
        for a in range(vals.shape[1]):
            s += vals[i, a] * x[a]
        return s
    for a in range(cols.shape[1]):
        s += vals[i, a] * x[cols[i, a]]
    return s


@njit(cache=True)
def _gram(  # pragma: no cover - compiled
    acols: IntArray, avals: FloatArray, gcols: IntArray, gvals: FloatArray, aga: FloatArray, i: int, j: int
) -> float:
    """aᵢ·gⱼ = (A H⁻¹ Aᵀ)ᵢⱼ: from ``aga`` when it was precomputed (small dense problems), else sparse."""
    if aga.shape[0] > 0:
        return aga[i, j]
    return _dot(acols, avals, i, gcols, gvals, j)


@njit(cache=True)
def _step_dirs(  # pragma: no cover - compiled
    acols: IntArray, avals: FloatArray, gcols: IntArray, gvals: FloatArray, aga: FloatArray, p: int,
    psign: float, wrows: IntArray, wsign: FloatArray, k: int, z: FloatArray, r: FloatArray, mw: FloatArray,
) -> None:
    """Primal direction z = H⁻¹(n_p − N r) and dual direction r = (NᵀH⁻¹N)⁻¹ NᵀH⁻¹ n_p, N = working set.

    The k×k system NᵀH⁻¹N (entries aᵢ·gⱼ) is factorised by Cholesky in ``mw`` (the working set is
    independent, so it is positive definite).
    """
    dense = aga.shape[0] > 0
    if dense:
        for b in range(gvals.shape[1]):
            z[b] = psign * gvals[p, b]
    else:
        z[:] = 0.0
        for b in range(gcols.shape[1]):
            z[gcols[p, b]] += psign * gvals[p, b]
    if k == 0:
        return
    # The dense and sparse cases are spelled out here and in solve_one's scan rather than through the
    # small helpers (_gram, _row_dot_x): numba does not inline those calls, and through them the
    # saturated 1 + 100 MPC tick took 1.7–3.0 ms instead of 0.83 ms (kernels.formation_tick timed by an
    # exploratory script, 2026-12-15).
    for j in range(k):
        if dense:
            r[j] = wsign[j] * psign * aga[wrows[j], p]
            for l in range(j + 1):
                mw[j, l] = wsign[j] * wsign[l] * aga[wrows[j], wrows[l]]
        else:
            r[j] = wsign[j] * psign * _dot(acols, avals, wrows[j], gcols, gvals, p)
            for l in range(j + 1):
                mw[j, l] = wsign[j] * wsign[l] * _dot(acols, avals, wrows[j], gcols, gvals, wrows[l])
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
        if dense:
            for b in range(gvals.shape[1]):
                z[b] -= c * gvals[row, b]
        else:
            for b in range(gcols.shape[1]):
                z[gcols[row, b]] -= c * gvals[row, b]


@njit(cache=True)
def solve_one(  # pragma: no cover - compiled
    acols: IntArray, avals: FloatArray, gcols: IntArray, gvals: FloatArray, aga: FloatArray, x0: FloatArray,
    lo: FloatArray, hi: FloatArray, max_iter: int, x: FloatArray, y: FloatArray, ws: Workspace,
) -> tuple[int, int]:
    """One problem: from the unconstrained minimiser ``x0`` = −H⁻¹q, rows ``acols``/``avals`` of A and
    ``gcols``/``gvals`` of G = A H⁻¹ (padded-sparse), ``aga`` = A H⁻¹ Aᵀ (m, m) if precomputed
    (then the rows must be dense, :func:`padded`), else (0, 0) (computed from the sparse rows as
    needed), bounds ``lo``/``hi`` (m,); ``x`` (n,) and ``y``
    (m,) out. Returns ``(status, iterations)``; ``ws`` from :func:`workspace`."""
    wrows, wsign, lam, z, r, mw = ws
    dense = aga.shape[0] > 0  # precomputed Gram matrix: a small dense problem, rows in column order
    n = x.shape[0]
    m = lo.shape[0]
    kmax = wrows.shape[0]
    x[:] = x0
    k = 0
    iters = 0
    status = SOLVED
    while True:
        # most violated constraint (scaled by the bound's size)
        worst = _FEAS_TOL
        p = -1
        psign = 1.0
        npx = 0.0
        for i in range(m):
            v = 0.0
            if dense:
                for a in range(n):
                    v += avals[i, a] * x[a]
            else:
                for a in range(acols.shape[1]):
                    v += avals[i, a] * x[acols[i, a]]
            if v < lo[i]:
                viol = (lo[i] - v) / max(1.0, abs(lo[i]))
                if viol > worst:
                    worst, p, psign, npx = viol, i, 1.0, v
            elif v > hi[i]:
                viol = (v - hi[i]) / max(1.0, abs(hi[i]))
                if viol > worst:
                    worst, p, psign, npx = viol, i, -1.0, -v
        if p < 0:
            break
        bound = lo[p] if psign > 0.0 else -hi[p]
        nn = _gram(acols, avals, gcols, gvals, aga, p, p)  # n_pᵀ H⁻¹ n_p > 0 unless the row is zero
        lam_p = 0.0
        added = False
        while not added:
            iters += 1
            if iters > max_iter:
                status = MAX_ITER
                break
            _step_dirs(acols, avals, gcols, gvals, aga, p, psign, wrows, wsign, k, z, r, mw)
            # partial step: the largest t keeping every working multiplier >= 0
            t1 = np.inf
            drop = -1
            for j in range(k):
                if r[j] > 0.0:
                    tj = lam[j] / r[j]
                    if tj < t1:
                        t1, drop = tj, j
            zn = psign * _row_dot_x(acols, avals, p, z, dense)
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
                    if k == kmax:  # cannot happen with independent constraints; rounding guard
                        status = INFEASIBLE
                        break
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
def unconstrained(hinv: FloatArray, q: FloatArray, x0: FloatArray) -> None:  # pragma: no cover - compiled
    """The unconstrained minimiser x₀ = −H⁻¹q into ``x0`` (n,)."""
    n = hinv.shape[0]
    for i in range(n):
        e = 0.0
        for j in range(n):
            e -= hinv[i, j] * q[j]
        x0[i] = e


def padded(dense: FloatArray) -> tuple[IntArray, FloatArray]:
    """``(cols, vals)`` of a dense matrix's rows: every column of every row (width n)."""
    m, n = dense.shape
    cols = np.ascontiguousarray(np.broadcast_to(np.arange(n, dtype=np.int64), (m, n)))
    return cols, np.ascontiguousarray(dense, dtype=np.float64)


@njit(cache=True)
def solve_blocks(  # pragma: no cover - compiled
    hinv: FloatArray, acols: IntArray, avals: FloatArray, gcols: IntArray, gvals: FloatArray, aga: FloatArray,
    q: FloatArray, lo: FloatArray, hi: FloatArray, max_iter: int, x: FloatArray, y: FloatArray,
    status: IntArray, iters: IntArray,
) -> None:
    """Solve every block sharing H and A: ``q`` (B, n), ``lo``/``hi`` (B, m) in; ``x`` (B, n), ``y``
    (B, m), ``status`` (B,) (:data:`SOLVED`, :data:`INFEASIBLE`, :data:`MAX_ITER`) and ``iters`` (B,)
    out. ``hinv`` is H⁻¹ (n, n); A and G = A H⁻¹ padded-sparse and A H⁻¹ Aᵀ (:func:`dense_rows`). ``max_iter`` caps one
    block's iterations. On a failed block ``x`` is the last iterate, not feasible."""
    n = hinv.shape[0]
    ws = workspace(n, lo.shape[1])
    x0 = np.empty(n)
    for b in range(q.shape[0]):
        unconstrained(hinv, q[b], x0)
        s, it = solve_one(acols, avals, gcols, gvals, aga, x0, lo[b], hi[b], max_iter, x[b], y[b], ws)
        status[b] = s
        iters[b] = it


def dense_rows(hinv: FloatArray, a: FloatArray) -> tuple[IntArray, FloatArray, IntArray, FloatArray, FloatArray]:
    """``(acols, avals, gcols, gvals, aga)`` of a dense A, G = A H⁻¹ and A H⁻¹ Aᵀ, for :func:`solve_blocks`."""
    aa = np.asarray(a, dtype=np.float64)
    g = aa @ np.asarray(hinv, dtype=np.float64)
    acols, avals = padded(aa)
    gcols, gvals = padded(g)
    return acols, avals, gcols, gvals, np.ascontiguousarray(g @ aa.T)


def solve(
    hinv: FloatArray, a: FloatArray, q: FloatArray, lo: FloatArray, hi: FloatArray, max_iter: int = 200
) -> tuple[FloatArray, FloatArray, IntArray, IntArray]:
    """Blocks with a dense H⁻¹ and A, outputs allocated: ``(x, y, status, iters)``."""
    hinv_c = np.ascontiguousarray(hinv, dtype=np.float64)
    qq = np.ascontiguousarray(q, dtype=np.float64)
    nb = qq.shape[0]
    acols, avals, gcols, gvals, aga = dense_rows(hinv_c, a)
    x = np.empty((nb, hinv_c.shape[0]))
    y = np.empty((nb, avals.shape[0]))
    status = np.empty(nb, dtype=np.int64)
    iters = np.empty(nb, dtype=np.int64)
    solve_blocks(
        hinv_c, acols, avals, gcols, gvals, aga, qq, np.ascontiguousarray(lo, dtype=np.float64),
        np.ascontiguousarray(hi, dtype=np.float64), int(max_iter), x, y, status, iters,
    )  # fmt: skip
    return x, y, status, iters
