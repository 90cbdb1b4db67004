"""Compiled per-tick parts of collision avoidance (:mod:`ground_station.ftcc.collision`).

:func:`cbf_rows` is the only implementation of the CBF pair rows (:meth:`CbfFilter.constraints`);
:func:`cbf_nominal` prepares the nominal input and tells whether it already meets every row (then it
is the QP's optimum and no solver runs); :func:`cbf_qp` solves the filter's QP exactly otherwise;
:func:`cbf_exact` does the rows and the nominal check of one :meth:`CbfFilter.filter` call.
:func:`repulsion` and :func:`impedance_offsets` are the paper's impedance scheme (repulsive forces, the
exact ZOH step of the offsets; :func:`impedance_tick` does both for one control tick); they replaced
numpy code that did the same operations in the same order (bit-identical on 3000 random cases of
1–7 robots, and paper Case 1's log byte-identical). One call per control tick, whatever the team size.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from ..control.dense_qp import solve_one, workspace

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]


@njit(cache=True)
def _finite2(a: FloatArray, i: int) -> bool:  # pragma: no cover - compiled
    return math.isfinite(a[i, 0]) and math.isfinite(a[i, 1])


@njit(cache=True)
def cbf_rows(  # pragma: no cover - compiled
    p: FloatArray, v: FloatArray, active: BoolArray, pi: IntArray, pj: IntArray, braking: float,
    activation: float, d_safe: float, k_in: float, kappa: float,
    ci: FloatArray, cj: FloatArray, b: FloatArray, h: FloatArray,
) -> None:
    """Pair rows ``ciᵀu_i + cjᵀu_j ≤ b`` of every pair (pi[k], pj[k]) and its barrier value ``h``
    (``inf`` for an unconstrained pair); see :meth:`CbfFilter.constraints` for the law."""
    for k in range(pi.shape[0]):
        i, j = pi[k], pj[k]
        valid = _finite2(p, i) and _finite2(v, i) and _finite2(p, j) and _finite2(v, j)
        dp0, dp1 = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1]
        dv0, dv1 = v[i, 0] - v[j, 0], v[i, 1] - v[j, 1]
        dp0 = dp0 if math.isfinite(dp0) else 0.0
        dp1 = dp1 if math.isfinite(dp1) else 0.0
        dv0 = dv0 if math.isfinite(dv0) else 0.0
        dv1 = dv1 if math.isfinite(dv1) else 0.0
        d = math.hypot(dp0, dp1)
        tiny = d < 1e-9
        if tiny:
            n0, n1 = 1.0, 0.0
        else:
            n0, n1 = dp0 / d, dp1 / d
        a = (braking if active[i] else 0.0) + (braking if active[j] else 0.0)
        used = valid and a > 0.0 and d <= activation
        if not used:
            ci[k, 0] = ci[k, 1] = cj[k, 0] = cj[k, 1] = 0.0
            b[k] = h[k] = np.inf
            continue
        g0 = a / (2.0 * k_in**2)  # below this gap the √ is replaced by its tangent (slope k_in)
        gap = d - d_safe
        if gap >= g0:
            root = math.sqrt(2.0 * a * gap)
            phi, slope = root, a / root
        else:
            phi, slope = a / k_in + k_in * (gap - g0), k_in
        ddot = n0 * dv0 + n1 * dv1
        hk = phi + ddot
        tangential_sq = max(dv0 * dv0 + dv1 * dv1 - ddot**2, 0.0)
        bk = kappa * hk + slope * ddot + tangential_sq / (1.0 if tiny else d)
        b[k] = max(bk, -a)  # −a is the least −nᵀΔu can be: never ask for more than braking
        h[k] = hk
        if active[i]:
            ci[k, 0], ci[k, 1] = -n0, -n1
        else:
            ci[k, 0] = ci[k, 1] = 0.0
        if active[j]:
            cj[k, 0], cj[k, 1] = n0, n1
        else:
            cj[k, 0] = cj[k, 1] = 0.0


@njit(cache=True)
def _clean(x: float, inf_as: float) -> float:  # pragma: no cover - compiled
    if math.isnan(x):
        return 0.0
    if math.isinf(x):
        return inf_as if x > 0 else -inf_as
    return x


@njit(cache=True)
def cbf_nominal(  # pragma: no cover - compiled
    u_nom: FloatArray, active: BoolArray, pi: IntArray, pj: IntArray, accel_max: float,
    ci: FloatArray, cj: FloatArray, b: FloatArray, u0: FloatArray, passthrough: FloatArray,
) -> bool:
    """``u0``: the nominal input of the active robots, NaN → 0, clipped to ±``accel_max`` (0 for the
    others); ``passthrough``: the nominal input with every non-finite entry → 0. True when ``u0`` meets
    every pair row."""
    for i in range(u_nom.shape[0]):
        for c in range(2):
            x = u_nom[i, c]
            passthrough[i, c] = _clean(x, 0.0)
            u0[i, c] = min(max(_clean(x, accel_max), -accel_max), accel_max) if active[i] else 0.0
    for k in range(pi.shape[0]):
        i, j = pi[k], pj[k]
        lhs = ci[k, 0] * u0[i, 0] + ci[k, 1] * u0[i, 1] + cj[k, 0] * u0[j, 0] + cj[k, 1] * u0[j, 1]
        if not lhs <= b[k]:
            return False
    return True


@njit(cache=True)
def cbf_exact(  # pragma: no cover - compiled
    p: FloatArray,
    v: FloatArray,
    u_nom: FloatArray,
    active: BoolArray,
    pi: IntArray,
    pj: IntArray,
    braking: float,
    activation: float,
    d_safe: float,
    k_in: float,
    kappa: float,
    accel_max: float,
    act: BoolArray,
    ci: FloatArray,
    cj: FloatArray,
    b: FloatArray,
    h: FloatArray,
    u0: FloatArray,
    passthrough: FloatArray,
    out: FloatArray,
) -> bool:
    """A filter call up to its QP: ``act`` (n,) the robots that are ``active`` and have a finite position
    and velocity, the pair rows of them (:func:`cbf_rows`), the nominal input (:func:`cbf_nominal`).
    True when that input meets every row; then ``out`` (n, 2) is the filter's answer (``u0`` for the
    robots in ``act``, ``passthrough`` for the others)."""
    n = p.shape[0]
    for i in range(n):
        act[i] = active[i] and _finite2(p, i) and _finite2(v, i)
    cbf_rows(p, v, act, pi, pj, braking, activation, d_safe, k_in, kappa, ci, cj, b, h)
    if not cbf_nominal(u_nom, act, pi, pj, accel_max, ci, cj, b, u0, passthrough):
        return False
    for i in range(n):
        src = u0 if act[i] else passthrough
        out[i, 0], out[i, 1] = src[i, 0], src[i, 1]
    return True


@njit(cache=True)
def deadlock_bookkeeping(  # pragma: no cover - compiled
    vel: FloatArray, u: FloatArray, out: FloatArray, u_nom: FloatArray, active: BoolArray,
    detour: BoolArray, stuck: IntArray, detour_held: IntArray, escape_ticks: IntArray, escape_sign: FloatArray,
    limit_ticks: float,
) -> bool:
    """After the CBF filter (``out``): count the ticks each robot was held (almost) still against its
    MPC input ``u`` (reset once it moves, or while it escapes: an active robot with escape ticks
    left), and the ticks each detour was held still against its own input ``u_nom``; a detour held
    for ``limit_ticks`` ends and the next one takes the other side. Every escape then has one tick
    less to go. Updates the int arrays in place; True when, for the next tick, some robot is due to
    start an escape (held for ``limit_ticks``, not escaping) or has escape ticks left."""
    work = False
    for i in range(vel.shape[0]):
        escaping = escape_ticks[i] > 0 and active[i]
        speed = math.hypot(vel[i, 0], vel[i, 1])
        u_abs = math.hypot(u[i, 0], u[i, 1])
        held = math.hypot(out[i, 0] - u[i, 0], out[i, 1] - u[i, 1]) > 0.5 * max(u_abs, 1e-3)
        if active[i] and not escaping and speed < 0.03 and held and u_abs > 0.05:
            stuck[i] += 1
        elif speed > 0.06:
            stuck[i] = 0
        if escaping:
            stuck[i] = 0
        pushed = math.hypot(out[i, 0] - u_nom[i, 0], out[i, 1] - u_nom[i, 1]) > 0.05
        detour_held[i] = detour_held[i] + 1 if (escaping and detour[i] and speed < 0.03 and pushed) else 0
        if detour_held[i] >= limit_ticks:
            escape_ticks[i] = 0
            escape_sign[i] *= -1.0
            detour_held[i] = 0
        escape_ticks[i] = max(escape_ticks[i] - 1, 0)
        if escape_ticks[i] > 0 or stuck[i] >= limit_ticks:
            work = True
    return work


def warm_up() -> None:
    """Call every kernel of collision avoidance once with the argument types the control tick passes
    (numba compiles them, or loads them from its cache, before a run's loop)."""
    p = np.array([[0.0, 0.0], [1.0, 0.0]])
    act = np.ones(2, dtype=np.bool_)
    pi, pj = np.array([0], dtype=np.intp), np.array([1], dtype=np.intp)
    ci, cj, b, h = np.empty((1, 2)), np.empty((1, 2)), np.empty(1), np.empty(1)
    cbf_rows(p, p, act, pi, pj, 1.0, 1.5, 0.5, 2.0, 1.0, ci, cj, b, h)
    cbf_nominal(p, act, pi, pj, 1.0, ci, cj, b, np.empty((2, 2)), np.empty((2, 2)))
    cbf_qp(p, act, pi, pj, ci, cj, b, 1.0, 10, np.empty((2, 2)))
    u0, passthrough, out = np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2))
    cbf_exact(p, p, p, act, pi, pj, 1.0, 1.5, 0.5, 2.0, 1.0, 1.0, act.copy(), ci, cj, b, h, u0, passthrough, out)
    ticks = np.zeros(2, dtype=np.intp)
    deadlock_bookkeeping(p, p, p, p, act, act, ticks, ticks.copy(), ticks.copy(), np.zeros(2), 25.0)
    f = np.empty((2, 2))
    repulsion(p, 1.0, 1.0, 1.0, f)
    frozen = p.copy()
    frozen.setflags(write=False)  # the impedance state's offsets are read-only arrays
    d1, r1 = np.empty((2, 2)), np.empty((2, 2))
    impedance_offsets(frozen, frozen, f, act, np.eye(2), np.zeros(2), 1.0, d1, r1)
    impedance_tick(p, frozen, frozen, act, np.eye(2), np.zeros(2), 1.0, 1.0, 1.0, 1.0, d1, r1)


@njit(cache=True)
def cbf_qp(  # pragma: no cover - compiled
    u0: FloatArray, active: BoolArray, pi: IntArray, pj: IntArray, ci: FloatArray, cj: FloatArray, b: FloatArray,
    accel_max: float, max_iter: int, out: FloatArray,
) -> tuple[int, int]:
    """The CBF filter's QP, exactly: min ½‖u − u0‖² over the active robots' inputs subject to every
    constrained pair row (``b`` finite) and the box ±``accel_max`` (:func:`dense_qp.solve_one` with
    H = I and sparse rows: a pair row touches at most four inputs). ``u0`` (n, 2): the clipped nominal
    input (0 for inactive robots, which stay at 0). Writes the active robots' inputs into ``out``
    (n, 2); returns ``(status, iterations)``."""
    n = u0.shape[0]
    col = np.full(n, -1, dtype=np.int64)  # first input column of each active robot
    nv = 0
    for i in range(n):
        if active[i]:
            col[i] = nv
            nv += 2
    n_rows = nv
    for k in range(b.shape[0]):
        if b[k] < np.inf and (col[pi[k]] >= 0 or col[pj[k]] >= 0):
            n_rows += 1
    acols = np.zeros((n_rows, 4), dtype=np.int64)
    avals = np.zeros((n_rows, 4))
    lo = np.empty(n_rows)
    hi = np.empty(n_rows)
    r = 0
    for k in range(b.shape[0]):
        ki, kj = col[pi[k]], col[pj[k]]
        if not (b[k] < np.inf) or (ki < 0 and kj < 0):
            continue
        slot = 0
        if ki >= 0:
            acols[r, 0], avals[r, 0], acols[r, 1], avals[r, 1] = ki, ci[k, 0], ki + 1, ci[k, 1]
            slot = 2
        if kj >= 0:
            acols[r, slot], avals[r, slot], acols[r, slot + 1], avals[r, slot + 1] = kj, cj[k, 0], kj + 1, cj[k, 1]
        lo[r], hi[r] = -np.inf, b[k]
        r += 1
    for v in range(nv):  # the box, one row per input
        acols[r, 0], avals[r, 0] = v, 1.0
        lo[r], hi[r] = -accel_max, accel_max
        r += 1
    x0 = np.empty(nv)
    for i in range(n):
        if col[i] >= 0:
            x0[col[i]], x0[col[i] + 1] = u0[i, 0], u0[i, 1]
    x = np.empty(nv)
    y = np.empty(n_rows)
    status, iters = solve_one(
        acols, avals, acols, avals, np.empty((0, 0)), x0, lo, hi, max_iter, x, y, workspace(max(nv, 1), n_rows)
    )
    for i in range(n):
        if col[i] >= 0:
            out[i, 0], out[i, 1] = x[col[i]], x[col[i] + 1]
        else:
            out[i, 0] = out[i, 1] = 0.0
    return status, iters


@njit(cache=True)
def repulsion(  # pragma: no cover - compiled
    p: FloatArray, radius: float, gain: float, max_force: float, out: FloatArray
) -> None:
    """Sum of the virtual repulsive forces on each robot from every other one into ``out`` (n, 2) [N].

    ``p`` (n, 2) [m]; a row with a non-finite position neither pushes nor is pushed. Robot j pushes
    robot i (j ≠ i, closer than ``radius``) along the unit vector from j to i with
    ``min(gain · (radius / d − 1), max_force)``; coincident robots (d < 1e-9) along ±x by index order.
    The only implementation (:func:`ground_station.ftcc.collision.repulsive_forces`).
    """
    n = p.shape[0]
    for i in range(n):
        fx = 0.0
        fy = 0.0
        if _finite2(p, i):
            for j in range(n):
                if j == i or not _finite2(p, j):
                    continue
                dx = p[i, 0] - p[j, 0]
                dy = p[i, 1] - p[j, 1]
                d = math.hypot(dx, dy)
                if not d < radius:
                    continue
                if d < 1e-9:
                    ux = 1.0 if i > j else -1.0
                    uy = 0.0
                    m = gain * (math.inf - 1.0)  # NaN for a zero gain, as 0 · inf
                else:
                    ux = dx / d
                    uy = dy / d
                    m = gain * (radius / d - 1.0)
                if m > max_force:  # min(m, max_force); a NaN stays NaN (as np.minimum)
                    m = max_force
                fx += m * ux
                fy += m * uy
        out[i, 0] = fx
        out[i, 1] = fy


@njit(cache=True)
def impedance_tick(  # pragma: no cover - compiled
    p: FloatArray,
    d0: FloatArray,
    r0: FloatArray,
    active: BoolArray,
    ad: FloatArray,
    bd: FloatArray,
    radius: float,
    gain: float,
    max_force: float,
    max_offset: float,
    d1: FloatArray,
    r1: FloatArray,
) -> None:
    """One control tick of the impedance scheme (:func:`ground_station.ftcc.collision.impedance_step`):
    the repulsive forces among the robots at ``p`` (n, 2) [m] (:func:`repulsion`), then one step of the
    offsets (:func:`impedance_offsets`) of the robots that are ``active`` and at a finite position."""
    n = p.shape[0]
    f = np.empty((n, 2))
    repulsion(p, radius, gain, max_force, f)
    act = np.empty(n, dtype=np.bool_)
    for i in range(n):
        act[i] = active[i] and _finite2(p, i)
    impedance_offsets(d0, r0, f, act, ad, bd, max_offset, d1, r1)


@njit(cache=True)
def impedance_offsets(  # pragma: no cover - compiled
    d0: FloatArray,
    r0: FloatArray,
    f: FloatArray,
    active: BoolArray,
    ad: FloatArray,
    bd: FloatArray,
    max_offset: float,
    d1: FloatArray,
    r1: FloatArray,
) -> None:
    """One exact ZOH step of the impedance offsets ``[δ, δ̇]`` (n, 2 each) under the forces ``f``
    (held), ``|δ|`` limited to ``max_offset`` (the outward rate then removed), inactive rows zero;
    into ``d1``, ``r1``. The only implementation (:func:`ground_station.ftcc.collision.impedance_step`)."""
    n = d0.shape[0]
    for i in range(n):
        for k in range(2):
            d1[i, k] = ad[0, 0] * d0[i, k] + ad[0, 1] * r0[i, k] + bd[0] * f[i, k]
            r1[i, k] = ad[1, 0] * d0[i, k] + ad[1, 1] * r0[i, k] + bd[1] * f[i, k]
    for i in range(n):
        norm = math.hypot(d1[i, 0], d1[i, 1])
        if norm > max_offset:
            s = max_offset / norm
            d1[i, 0] *= s
            d1[i, 1] *= s
            u = max(math.hypot(d1[i, 0], d1[i, 1]), 1e-12)
            ux = d1[i, 0] / u
            uy = d1[i, 1] / u
            outward = max(r1[i, 0] * ux + r1[i, 1] * uy, 0.0)
            r1[i, 0] -= outward * ux
            r1[i, 1] -= outward * uy
        if not active[i]:
            d1[i, 0] = d1[i, 1] = 0.0
            r1[i, 0] = r1[i, 1] = 0.0
