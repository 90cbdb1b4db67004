"""State estimates from motion capture: an alpha–beta tracker per rigid body, vectorised.

Each body's measurement is ``[x, y, z, roll, pitch, yaw]`` (metres, radians; ZYX Euler from the
quaternion). The tracker predicts with constant velocity, corrects with gains ``alpha`` (position)
and ``beta`` (velocity), and wraps angle residuals. It is updated with the *capture* time of each
frame (arrival time minus the reported latency), so estimates are valid at capture time; the
controllers then use them as the current state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .messages import MocapFrame


def quat_to_euler_zyx(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternions (n,4) x,y,z,w → Euler (n,3) roll, pitch, yaw in radians (ZYX convention)."""
    x, y, z, w = q_xyzw[:, 0], q_xyzw[:, 1], q_xyzw[:, 2], q_xyzw[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def wrap_pi(a: np.ndarray) -> np.ndarray:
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
    the only mutable object in the tick and owns nothing else."""

    def __init__(self, body_ids: list[int], alpha: float, beta: float) -> None:
        self.body_ids = list(body_ids)
        self.index = {b: i for i, b in enumerate(self.body_ids)}
        n = len(body_ids)
        self.alpha, self.beta = alpha, beta
        self.x = np.zeros((n, 6))
        self.v = np.zeros((n, 6))
        self.t_meas = np.full(n, -np.inf)
        self.seen = np.zeros(n, dtype=bool)

    def update(self, frame: MocapFrame) -> None:
        t = frame.capture_t_s
        rows, pos, quat = [], [], []
        for b in frame.bodies:
            i = self.index.get(b.body_id)
            if i is None or not b.tracking_valid:
                continue
            rows.append(i)
            pos.append(b.pos_m)
            quat.append(b.quat_xyzw)
        if not rows:
            return
        idx = np.asarray(rows)
        z = np.concatenate([np.asarray(pos, dtype=float), quat_to_euler_zyx(np.asarray(quat, dtype=float))], axis=1)
        first = ~self.seen[idx]
        dt = np.where(first, 1.0, np.maximum(t - self.t_meas[idx], 1e-6))[:, None]
        pred = self.x[idx] + self.v[idx] * dt
        r = z - pred
        r[:, 3:] = wrap_pi(r[:, 3:])
        # A body seen for the first time (or after a long gap) is reset to the measurement.
        reset = first | (dt[:, 0] > 0.25)
        x_new = pred + self.alpha * r
        v_new = self.v[idx] + (self.beta / dt) * r
        x_new[reset] = z[reset]
        v_new[reset] = 0.0
        x_new[:, 3:] = wrap_pi(x_new[:, 3:])
        self.x[idx] = x_new
        self.v[idx] = v_new
        self.t_meas[idx] = t
        self.seen[idx] = True

    def estimate(self, body_id: int, now_s: float) -> BodyEstimate:
        i = self.index[body_id]
        x, v = self.x[i], self.v[i]
        return BodyEstimate(
            (float(x[0]), float(x[1]), float(x[2])),
            (float(v[0]), float(v[1]), float(v[2])),
            (float(x[3]), float(x[4]), float(x[5])),
            (float(v[3]), float(v[4]), float(v[5])),
            float(now_s - self.t_meas[i]),
            bool(self.seen[i]),
        )

    def ages(self, now_s: float) -> np.ndarray:
        """Seconds since each body's last valid measurement (inf if never seen), shape (n,)."""
        return now_s - self.t_meas
