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

STATE_COLUMNS = 13
"""Columns of the tracker's state row: position and Euler angles (0–5) [m, rad], their rates (6–11)
[m/s, rad/s], capture time of the last accepted measurement (12) [s]."""

MEAS_COLUMNS = 8
"""Columns of one measurement row: the body's state row (an integer, as a float), position (1–3) [m],
quaternion x, y, z, w (4–7)."""


@njit(cache=True)
def track(  # pragma: no cover - compiled
    state: np.ndarray,
    seen: np.ndarray,
    meas: np.ndarray,
    m: int,
    t: float,
    alpha: float,
    beta: float,
    reset_gap_s: float,
    gate_m: float,
    gate_rad: float,
    rejected: np.ndarray,
) -> int:
    """Correct the bodies of the first ``m`` rows of ``meas`` (:data:`MEAS_COLUMNS`: state row, x, y, z
    [m], quaternion x, y, z, w) captured at ``t`` [s]; ``state`` (n, :data:`STATE_COLUMNS`) and ``seen``
    (n,) are the tracker's state, updated in place.

    Innovation gate: a measurement farther than ``gate_m`` from the body's prediction, or turned by
    more than ``gate_rad`` about any axis, is an outlier (a swapped or ghost marker): it changes
    nothing, counts in ``rejected`` (n,), and the body ages as if unseen — unless the reset applies
    (a first sighting, or ``reset_gap_s`` without an accepted one: then the body really is there).
    ``inf`` turns the gate off. A measurement with a value that is not finite (NaN from a broken
    stream or log) is refused the same way, also at a first sighting or a reset, so that the state
    never takes it. Returns the number of measurements rejected."""
    pi = math.pi
    two_pi = 2.0 * math.pi
    n_rejected = 0
    for k in range(m):
        i = int(meas[k, 0])
        px, py, pz = meas[k, 1], meas[k, 2], meas[k, 3]
        qx, qy, qz, qw = meas[k, 4], meas[k, 5], meas[k, 6], meas[k, 7]
        if not math.isfinite(px + py + pz + qx + qy + qz + qw):  # any NaN or infinity
            rejected[i] += 1
            n_rejected += 1
            continue
        sp = 2 * (qw * qy - qz * qx)
        roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
        pitch = math.asin(-1.0 if sp < -1.0 else 1.0 if sp > 1.0 else sp)
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        x = state[i]  # x = x[0:6], v = x[6:12], t_meas = x[12]
        first = not seen[i]
        dt = 1.0 if first else max(t - x[12], 1e-6)
        if first or dt > reset_gap_s:  # seen for the first time, or after a long gap: reset
            x[0], x[1], x[2] = px, py, pz
            x[3] = (roll + pi) % two_pi - pi
            x[4] = (pitch + pi) % two_pi - pi
            x[5] = (yaw + pi) % two_pi - pi
            for c in range(6, 12):
                x[c] = 0.0
        else:
            kk = beta / dt
            p0 = x[0] + x[6] * dt
            p1 = x[1] + x[7] * dt
            p2 = x[2] + x[8] * dt
            p3 = x[3] + x[9] * dt
            p4 = x[4] + x[10] * dt
            p5 = x[5] + x[11] * dt
            r0, r1, r2 = px - p0, py - p1, pz - p2
            r3 = (roll - p3 + pi) % two_pi - pi
            r4 = (pitch - p4 + pi) % two_pi - pi
            r5 = (yaw - p5 + pi) % two_pi - pi
            if r0 * r0 + r1 * r1 + r2 * r2 > gate_m * gate_m or max(abs(r3), abs(r4), abs(r5)) > gate_rad:
                rejected[i] += 1
                n_rejected += 1
                continue
            x[0] = p0 + alpha * r0
            x[1] = p1 + alpha * r1
            x[2] = p2 + alpha * r2
            x[3] = (p3 + alpha * r3 + pi) % two_pi - pi
            x[4] = (p4 + alpha * r4 + pi) % two_pi - pi
            x[5] = (p5 + alpha * r5 + pi) % two_pi - pi
            x[6] += kk * r0
            x[7] += kk * r1
            x[8] += kk * r2
            x[9] += kk * r3
            x[10] += kk * r4
            x[11] += kk * r5
        x[12] = t
        seen[i] = True
    return n_rejected


def warm_up() -> None:
    """Call :func:`track` once with the argument types the tracker passes (numba compiles it, or loads it
    from its cache, before a run's loop)."""
    state = np.zeros((1, STATE_COLUMNS))
    meas = np.zeros((1, MEAS_COLUMNS))
    meas[0, 7] = 1.0
    track(state, np.zeros(1, dtype=np.bool_), meas, 1, 0.0, 0.5, 0.1, 0.25, 0.3, 0.5, np.zeros(1, dtype=np.int64))
