"""State estimates from motion capture: an alpha–beta tracker per rigid body.

Each body's measurement is ``[x, y, z, roll, pitch, yaw]`` (metres, radians; ZYX Euler from the
quaternion). The tracker predicts with constant velocity, corrects with gains ``alpha`` (position)
and ``beta`` (velocity), and wraps angle residuals. It is updated with the *capture* time of each
frame (arrival time minus the reported latency), so estimates are valid at capture time; the
controllers then use them as the current state.

Two code paths compute the same update (to rounding): plain floats (``math``) for up to
:attr:`PoseTracker.scalar_max_n` bodies, where a numpy call (≈ 1 µs each, whatever the size) would
dominate, and numpy across bodies for larger teams.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .messages import MocapFrame

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_RESET_GAP_S = 0.25  # a body unseen for longer than this is reset to its measurement


def quat_to_euler_zyx(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternions (n,4) x,y,z,w → Euler (n,3) roll, pitch, yaw in radians (ZYX convention)."""
    x, y, z, w = q_xyzw[:, 0], q_xyzw[:, 1], q_xyzw[:, 2], q_xyzw[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def wrap_pi(a: np.ndarray) -> np.ndarray:
    """Wrap angles [rad] (any shape) to [−π, π)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True, slots=True)
class BodyEstimate:
    """Estimated state of one rigid body (world frame, z up)."""

    pos_m: tuple[float, float, float]
    vel_mps: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    euler_rate_radps: tuple[float, float, float]
    age_s: float  # time since the last valid measurement (clock time − capture time)
    valid: bool  # False until the first measurement


class PoseTracker:
    """Alpha–beta tracker for n bodies. Mutable by design (it *is* the estimator state), but it is
    the only mutable object in the tick and owns nothing else.

    State (one row per body in ``body_ids`` order), read through properties: ``x`` ``(n, 6)`` [m, rad]
    and ``v`` ``(n, 6)`` [m/s, rad/s] (position, Euler angles and their rates), ``t_meas`` ``(n,)`` [s]
    (capture time of the last valid measurement, −inf before), ``seen`` ``(n,)`` bool. Up to
    :attr:`scalar_max_n` bodies the state is kept as Python floats and the properties return copies;
    beyond, it is kept in numpy arrays and the properties return them. Only :meth:`update` changes it.
    """

    scalar_max_n: ClassVar[int] = 60
    """Largest number of bodies kept and updated as plain floats (measured on the 2-core bench machine:
    ≈ 3.4 µs per body against ≈ 130 µs + 1 µs per body for the numpy path, crossover ≈ 60 bodies).
    Read at construction; 0 forces the numpy path."""

    def __init__(self, body_ids: list[int], alpha: float, beta: float) -> None:
        self.body_ids = list(body_ids)
        self.index = {b: i for i, b in enumerate(self.body_ids)}
        n = len(body_ids)
        self.n = n
        self.alpha, self.beta = alpha, beta
        self._scalar = n <= self.scalar_max_n
        # scalar mode: lists of floats
        self._xl: list[list[float]] = [[0.0] * 6 for _ in range(n)]
        self._vl: list[list[float]] = [[0.0] * 6 for _ in range(n)]
        self._tl: list[float] = [-math.inf] * n
        self._seenl: list[bool] = [False] * n
        # numpy mode: arrays
        self._x = np.zeros((n, 6))
        self._v = np.zeros((n, 6))
        self._t = np.full(n, -np.inf)
        self._seen = np.zeros(n, dtype=bool)

    @property
    def x(self) -> np.ndarray:
        """Positions and Euler angles ``(n, 6)`` [m, rad] (do not write: a copy in scalar mode)."""
        return np.array(self._xl, dtype=float).reshape(self.n, 6) if self._scalar else self._x

    @property
    def v(self) -> np.ndarray:
        """Velocities and Euler-angle rates ``(n, 6)`` [m/s, rad/s] (do not write: a copy in scalar mode)."""
        return np.array(self._vl, dtype=float).reshape(self.n, 6) if self._scalar else self._v

    @property
    def t_meas(self) -> np.ndarray:
        """Capture time of each body's last valid measurement ``(n,)`` [s], −inf before the first."""
        return np.array(self._tl, dtype=float) if self._scalar else self._t

    @property
    def seen(self) -> np.ndarray:
        """``(n,)`` True once a body has had a valid measurement."""
        return np.array(self._seenl, dtype=bool) if self._scalar else self._seen

    def update(self, frame: MocapFrame) -> None:
        """Correct every tracked body that ``frame`` holds a valid pose of, at the frame's capture time."""
        if self._scalar:
            self._update_scalar(frame)
        else:
            self._update_vectorised(frame)

    def _update_scalar(self, frame: MocapFrame) -> None:
        """:meth:`update` with plain floats, one body at a time."""
        t = frame.capture_t_s
        index = self.index
        meas = []
        for b in frame.bodies:
            i = index.get(b.body_id)
            if i is not None and b.tracking_valid:
                meas.append((i, b.pos_m, b.quat_xyzw))
        if not meas:
            return
        atan2, asin = math.atan2, math.asin
        alpha, beta = self.alpha, self.beta
        xs, vs, ts, seen = self._xl, self._vl, self._tl, self._seenl
        for i, (px, py, pz), (qx, qy, qz, qw) in meas:
            sp = 2 * (qw * qy - qz * qx)
            roll = atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
            pitch = asin(-1.0 if sp < -1.0 else 1.0 if sp > 1.0 else sp)
            yaw = atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            first = not seen[i]
            dt = 1.0 if first else max(t - ts[i], 1e-6)
            if first or dt > _RESET_GAP_S:  # seen for the first time, or after a long gap: reset
                xs[i] = [
                    px,
                    py,
                    pz,
                    (roll + _PI) % _TWO_PI - _PI,
                    (pitch + _PI) % _TWO_PI - _PI,
                    (yaw + _PI) % _TWO_PI - _PI,
                ]
                vs[i] = [0.0] * 6
            else:
                x0, x1, x2, x3, x4, x5 = xs[i]
                v0, v1, v2, v3, v4, v5 = vs[i]
                k = beta / dt
                p0, p1, p2, p3, p4, p5 = (
                    x0 + v0 * dt,
                    x1 + v1 * dt,
                    x2 + v2 * dt,
                    x3 + v3 * dt,
                    x4 + v4 * dt,
                    x5 + v5 * dt,
                )
                r0, r1, r2 = px - p0, py - p1, pz - p2
                r3 = (roll - p3 + _PI) % _TWO_PI - _PI
                r4 = (pitch - p4 + _PI) % _TWO_PI - _PI
                r5 = (yaw - p5 + _PI) % _TWO_PI - _PI
                xs[i] = [
                    p0 + alpha * r0,
                    p1 + alpha * r1,
                    p2 + alpha * r2,
                    (p3 + alpha * r3 + _PI) % _TWO_PI - _PI,
                    (p4 + alpha * r4 + _PI) % _TWO_PI - _PI,
                    (p5 + alpha * r5 + _PI) % _TWO_PI - _PI,
                ]
                vs[i] = [v0 + k * r0, v1 + k * r1, v2 + k * r2, v3 + k * r3, v4 + k * r4, v5 + k * r5]
            ts[i] = t
            seen[i] = True

    def _update_vectorised(self, frame: MocapFrame) -> None:
        """:meth:`update` with numpy across bodies."""
        t = frame.capture_t_s
        rows, meas = [], []
        for b in frame.bodies:
            i = self.index.get(b.body_id)
            if i is None or not b.tracking_valid:
                continue
            rows.append(i)
            meas.append(b.pos_m + b.quat_xyzw)
        if not rows:
            return
        idx = np.asarray(rows)
        m = np.asarray(meas, dtype=float)
        z = np.concatenate([m[:, 0:3], quat_to_euler_zyx(m[:, 3:7])], axis=1)
        first = ~self._seen[idx]
        dt = np.where(first, 1.0, np.maximum(t - self._t[idx], 1e-6))[:, None]
        pred = self._x[idx] + self._v[idx] * dt
        r = z - pred
        r[:, 3:] = wrap_pi(r[:, 3:])
        # A body seen for the first time (or after a long gap) is reset to the measurement.
        reset = first | (dt[:, 0] > _RESET_GAP_S)
        x_new = pred + self.alpha * r
        v_new = self._v[idx] + (self.beta / dt) * r
        x_new[reset] = z[reset]
        v_new[reset] = 0.0
        x_new[:, 3:] = wrap_pi(x_new[:, 3:])
        self._x[idx] = x_new
        self._v[idx] = v_new
        self._t[idx] = t
        self._seen[idx] = True

    def all_seen(self) -> bool:
        """True once every body has had a valid measurement."""
        return all(self._seenl) if self._scalar else bool(self._seen.all())

    def estimate(self, body_id: int, now_s: float) -> BodyEstimate:
        """The estimate of body ``body_id`` for use at clock time ``now_s`` [s] (``age_s`` = now − capture)."""
        i = self.index[body_id]
        if self._scalar:
            x, v, t, seen = self._xl[i], self._vl[i], self._tl[i], self._seenl[i]
        else:
            x, v = self._x[i].tolist(), self._v[i].tolist()
            t, seen = float(self._t[i]), bool(self._seen[i])
        return BodyEstimate(
            (x[0], x[1], x[2]),
            (v[0], v[1], v[2]),
            (x[3], x[4], x[5]),
            (v[3], v[4], v[5]),
            float(now_s - t),
            seen,
        )

    def planar(self, body_ids: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ground-plane state of several bodies at once, in the order of ``body_ids``.

        Returns positions ``(m, 2)`` [m] (x, y), velocities ``(m, 2)`` [m/s] and yaw angles ``(m,)``
        [rad]: what :meth:`estimate` gives per body, without building one :class:`BodyEstimate` each.
        """
        rows = [self.index[b] for b in body_ids]
        m = len(rows)
        if self._scalar:
            xs, vs = self._xl, self._vl
            pos = np.array([(xs[i][0], xs[i][1]) for i in rows], dtype=float).reshape(m, 2)
            vel = np.array([(vs[i][0], vs[i][1]) for i in rows], dtype=float).reshape(m, 2)
            yaw = np.array([xs[i][5] for i in rows], dtype=float).reshape(m)
            return pos, vel, yaw
        idx = np.asarray(rows, dtype=np.intp)
        return self._x[idx, 0:2], self._v[idx, 0:2], self._x[idx, 5]

    def ages(self, now_s: float) -> np.ndarray:
        """Seconds since each body's last valid measurement (inf if never seen), shape (n,)."""
        return now_s - self.t_meas
