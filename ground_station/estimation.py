"""State estimates from motion capture: an alpha–beta tracker per rigid body.

Each body's measurement is ``[x, y, z, roll, pitch, yaw]`` (metres, radians; ZYX Euler from the
quaternion). The tracker predicts with constant velocity, corrects with gains ``alpha`` (position)
and ``beta`` (velocity), and wraps angle residuals. It is updated with the *capture* time of each
frame (arrival time minus the reported latency), so estimates are valid at capture time; the
controllers then use them as the current state.

Two code paths compute the same update (to rounding): a compiled per-body loop
(:mod:`ground_station.tracker_kernel`; every team up to :attr:`PoseTracker.scalar_max_n` bodies, i.e. in
practice all), and numpy across bodies (the reference the tests compare against).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .messages import MocapFrame
from .tracker_kernel import MEAS_COLUMNS, STATE_COLUMNS, track

_RESET_GAP_S = 0.25  # a body unseen for longer than this is reset to its measurement
_MEAS_ROW = struct.Struct(f"={MEAS_COLUMNS}d")  # one row of PoseTracker._meas (native doubles)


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
    (capture time of the last valid measurement, −inf before), ``seen`` ``(n,)`` bool: numpy arrays,
    which the properties return themselves (read only; the first three are views of one ``(n, 13)``
    array, the compiled kernel's :data:`~ground_station.tracker_kernel.STATE_COLUMNS`). Only
    :meth:`update` changes them.
    """

    scalar_max_n: ClassVar[int] = 1_000_000
    """Largest number of bodies updated by the compiled kernel (:func:`ground_station.tracker_kernel.track`):
    in practice every team, since it beats the numpy path at every size measured (21 / 51 / 101 / 201
    bodies: 17 / 32 / 57 / 112 µs a frame against 158 / 197 / 244 / 373 µs; 2026-12-15). The numpy path is
    the reference the tests and the benchmarks' naive mode compare against. Read at construction; 0
    forces the numpy path."""

    def __init__(
        self, body_ids: list[int], alpha: float, beta: float, gate_m: float = math.inf, gate_rad: float = math.inf
    ) -> None:
        self.body_ids = list(body_ids)
        self.index = {b: i for i, b in enumerate(self.body_ids)}
        n = len(body_ids)
        self.n = n
        self.alpha, self.beta = alpha, beta
        self.gate_m, self.gate_rad = gate_m, gate_rad
        self.rejected = np.zeros(n, dtype=np.int64)
        """Per body, measurements refused by the innovation gate (outliers) so far."""
        self.last_rejected = 0
        """How many measurements the last :meth:`update` refused."""
        self._compiled = n <= self.scalar_max_n
        self._state = np.zeros((n, STATE_COLUMNS))
        self._x = self._state[:, 0:6]
        self._v = self._state[:, 6:12]
        self._t = self._state[:, 12]
        self._t[:] = -np.inf
        self._seen = np.zeros(n, dtype=bool)
        self._meas = np.empty((n, MEAS_COLUMNS))
        """The compiled update's input: one row per measured body, packed in place (no array built per frame)."""
        self._all_seen = n == 0  # once True, stays True (a body is never unseen again)

    @property
    def x(self) -> np.ndarray:
        """Positions and Euler angles ``(n, 6)`` [m, rad] (the state itself: do not write)."""
        return self._x

    @property
    def v(self) -> np.ndarray:
        """Velocities and Euler-angle rates ``(n, 6)`` [m/s, rad/s] (the state itself: do not write)."""
        return self._v

    @property
    def t_meas(self) -> np.ndarray:
        """Capture time of each body's last valid measurement ``(n,)`` [s], −inf before the first."""
        return self._t

    @property
    def seen(self) -> np.ndarray:
        """``(n,)`` True once a body has had a valid measurement."""
        return self._seen

    def update(self, frame: MocapFrame) -> None:
        """Correct every tracked body that ``frame`` holds a valid pose of, at the frame's capture time."""
        if self._compiled:
            self._update_compiled(frame)
        else:
            self._update_vectorised(frame)

    def _update_compiled(self, frame: MocapFrame) -> None:
        """:meth:`update` by the compiled kernel, the measurements packed as the rows of ``_meas``."""
        if len(frame.bodies) > len(self._meas):  # more bodies than tracked (untracked ones, or repeated)
            self._meas = np.empty((len(frame.bodies), MEAS_COLUMNS))
        buf, pack, size, index = self._meas.data, _MEAS_ROW.pack_into, _MEAS_ROW.size, self.index
        m = 0
        for b in frame.bodies:
            i = index.get(b.body_id)
            if i is not None and b.tracking_valid:
                p, q = b.pos_m, b.quat_xyzw
                pack(buf, m * size, i, p[0], p[1], p[2], q[0], q[1], q[2], q[3])
                m += 1
        if not m:
            return
        self.last_rejected = track(
            self._state,
            self._seen,
            self._meas,
            m,
            frame.capture_t_s,
            self.alpha,
            self.beta,
            _RESET_GAP_S,
            self.gate_m,
            self.gate_rad,
            self.rejected,
        )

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
        finite = np.isfinite(m).all(axis=1)  # a NaN or infinity is refused and counted (tracker_kernel.track)
        if not finite.all():
            np.add.at(self.rejected, idx[~finite], 1)
            idx, m = idx[finite], m[finite]
            if not len(idx):
                self.last_rejected = int((~finite).sum())
                return
        z = np.concatenate([m[:, 0:3], quat_to_euler_zyx(m[:, 3:7])], axis=1)
        first = ~self._seen[idx]
        dt = np.where(first, 1.0, np.maximum(t - self._t[idx], 1e-6))[:, None]
        pred = self._x[idx] + self._v[idx] * dt
        r = z - pred
        r[:, 3:] = wrap_pi(r[:, 3:])
        # A body seen for the first time (or after a long gap) is reset to the measurement.
        reset = first | (dt[:, 0] > _RESET_GAP_S)
        # the innovation gate (see tracker_kernel.track): outliers change nothing but their count
        outlier = ~reset & (
            (np.sum(r[:, 0:3] ** 2, axis=1) > self.gate_m**2) | (np.abs(r[:, 3:]).max(axis=1) > self.gate_rad)
        )
        np.add.at(self.rejected, idx[outlier], 1)
        self.last_rejected = int(outlier.sum()) + int((~finite).sum())
        x_new = pred + self.alpha * r
        v_new = self._v[idx] + (self.beta / dt) * r
        x_new[reset] = z[reset]
        v_new[reset] = 0.0
        x_new[:, 3:] = wrap_pi(x_new[:, 3:])
        keep = ~outlier
        idx = idx[keep]
        self._x[idx] = x_new[keep]
        self._v[idx] = v_new[keep]
        self._t[idx] = t
        self._seen[idx] = True

    def all_seen(self) -> bool:
        """True once every body has had a valid measurement."""
        if not self._all_seen:
            self._all_seen = bool(self._seen.all())
        return self._all_seen

    def estimate(self, body_id: int, now_s: float) -> BodyEstimate:
        """The estimate of body ``body_id`` for use at clock time ``now_s`` [s] (``age_s`` = now − capture)."""
        i = self.index[body_id]
        s = self._state[i].tolist()  # x, v, t_meas
        return BodyEstimate(
            (s[0], s[1], s[2]),
            (s[6], s[7], s[8]),
            (s[3], s[4], s[5]),
            (s[9], s[10], s[11]),
            float(now_s - s[12]),
            self._all_seen or bool(self._seen[i]),
        )

    def planar(self, body_ids: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ground-plane state of several bodies at once, in the order of ``body_ids``.

        Returns positions ``(m, 2)`` [m] (x, y), velocities ``(m, 2)`` [m/s] and yaw angles ``(m,)``
        [rad]: what :meth:`estimate` gives per body, without building one :class:`BodyEstimate` each.
        """
        idx = np.array([self.index[b] for b in body_ids], dtype=np.intp)
        return self._x[idx, 0:2], self._v[idx, 0:2], self._x[idx, 5]

    def ages(self, now_s: float) -> np.ndarray:
        """Seconds since each body's last valid measurement (inf if never seen), shape (n,)."""
        return now_s - self.t_meas
