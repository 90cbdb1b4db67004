"""Compiled alpha–beta update of :class:`ground_station.estimation.PoseTracker` (numba).

:func:`track` is the tracker's per-body arithmetic written once (quaternion → ZYX Euler,
constant-velocity prediction, wrapped residuals, the innovation gate, the reset after a first
sighting or a long gap), the plain-float update it replaced operation for operation (numba keeps
IEEE double semantics without ``fastmath``; ``%`` is Python's), so estimates are the same bits; one
call updates every measured body (≈ 1 µs against ≈ 3.4 µs a body interpreted). Large teams may take
the numpy path of the tracker instead (the same update to rounding).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def track(  # pragma: no cover - compiled
    x: np.ndarray,
    v: np.ndarray,
    t_meas: np.ndarray,
    seen: np.ndarray,
    rows: np.ndarray,
    meas: np.ndarray,
    t: float,
    alpha: float,
    beta: float,
    reset_gap_s: float,
    gate_m: float,
    gate_rad: float,
    rejected: np.ndarray,
) -> int:
    """Correct bodies ``rows`` (m,) with measurements ``meas`` (m, 7: x, y, z [m], quaternion x, y, z, w)
    captured at ``t`` [s]; ``x``/``v`` (n, 6) [m, rad; m/s, rad/s], ``t_meas`` (n,) [s] and ``seen``
    (n,) are the tracker's state, updated in place.

    Innovation gate: a measurement farther than ``gate_m`` from the body's prediction, or turned by
    more than ``gate_rad`` about any axis, is an outlier (a swapped or ghost marker): it changes
    nothing, counts in ``rejected`` (n,), and the body ages as if unseen — unless the reset applies
    (a first sighting, or ``reset_gap_s`` without an accepted one: then the body really is there).
    ``inf`` turns the gate off. Returns the number of measurements rejected."""
    pi = math.pi
    two_pi = 2.0 * math.pi
    n_rejected = 0
    for k in range(rows.shape[0]):
        i = rows[k]
        px, py, pz = meas[k, 0], meas[k, 1], meas[k, 2]
        qx, qy, qz, qw = meas[k, 3], meas[k, 4], meas[k, 5], meas[k, 6]
        sp = 2 * (qw * qy - qz * qx)
        roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
        pitch = math.asin(-1.0 if sp < -1.0 else 1.0 if sp > 1.0 else sp)
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        first = not seen[i]
        dt = 1.0 if first else max(t - t_meas[i], 1e-6)
        if first or dt > reset_gap_s:  # seen for the first time, or after a long gap: reset
            x[i, 0], x[i, 1], x[i, 2] = px, py, pz
            x[i, 3] = (roll + pi) % two_pi - pi
            x[i, 4] = (pitch + pi) % two_pi - pi
            x[i, 5] = (yaw + pi) % two_pi - pi
            for c in range(6):
                v[i, c] = 0.0
        else:
            kk = beta / dt
            p0 = x[i, 0] + v[i, 0] * dt
            p1 = x[i, 1] + v[i, 1] * dt
            p2 = x[i, 2] + v[i, 2] * dt
            p3 = x[i, 3] + v[i, 3] * dt
            p4 = x[i, 4] + v[i, 4] * dt
            p5 = x[i, 5] + v[i, 5] * dt
            r0, r1, r2 = px - p0, py - p1, pz - p2
            r3 = (roll - p3 + pi) % two_pi - pi
            r4 = (pitch - p4 + pi) % two_pi - pi
            r5 = (yaw - p5 + pi) % two_pi - pi
            if r0 * r0 + r1 * r1 + r2 * r2 > gate_m * gate_m or max(abs(r3), abs(r4), abs(r5)) > gate_rad:
                rejected[i] += 1
                n_rejected += 1
                continue
            x[i, 0] = p0 + alpha * r0
            x[i, 1] = p1 + alpha * r1
            x[i, 2] = p2 + alpha * r2
            x[i, 3] = (p3 + alpha * r3 + pi) % two_pi - pi
            x[i, 4] = (p4 + alpha * r4 + pi) % two_pi - pi
            x[i, 5] = (p5 + alpha * r5 + pi) % two_pi - pi
            v[i, 0] += kk * r0
            v[i, 1] += kk * r1
            v[i, 2] += kk * r2
            v[i, 3] += kk * r3
            v[i, 4] += kk * r4
            v[i, 5] += kk * r5
        t_meas[i] = t
        seen[i] = True
    return n_rejected


def warm_up() -> None:
    """Call :func:`track` once with the argument types the tracker passes (numba compiles it, or loads it
    from its cache, before a run's loop)."""
    x, v = np.zeros((1, 6)), np.zeros((1, 6))
    track(x, v, np.full(1, -np.inf), np.zeros(1, dtype=np.bool_), np.zeros(1, dtype=np.intp),
          np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]), 0.0, 0.5, 0.1, 0.25, 0.3, 0.5,
          np.zeros(1, dtype=np.int64))  # fmt: skip
