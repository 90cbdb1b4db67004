"""Differential-drive (unicycle) robots, vectorised over ``n`` robots (paper Eqs. 5–7).

Kinematics (paper Eq. 5): ẋ = v cos φ, ẏ = v sin φ, φ̇ = ω, with the body twist obtained from the
*actual* wheel angular velocities (inverse of Eqs. 6–7):

    v = r (ω_R + ω_L) / 2,        ω = r (ω_R − ω_L) / (2 h).

An actuator fault is a per-wheel loss of effectiveness γ ∈ [0, 1] (paper Eq. 14): the actual wheel
speed is (1 − γ) × the commanded (already clamped) one.

Each :meth:`UnicycleBackend.step` holds the wheel speeds constant over ``dt_s`` and integrates the
arc exactly (no discretisation error for constant v, ω), so the result does not depend on the step
size except through the zero-order hold of the commands. :meth:`UnicycleBackend.step_n` therefore
integrates ``n`` steps with the commands held as one arc of ``n·dt_s`` (equal to ``n`` single steps
up to rounding). Teams of at most :attr:`UnicycleBackend.scalar_max_n` robots (in practice all) are
integrated per robot by a compiled kernel (:func:`sim_backends.kernels.unicycle_arcs`), otherwise with
numpy across robots (the reference the tests compare against). Arrays are public for cheap reads;
write through the setters.

Conventions: wheel index 0 is the right wheel, 1 the left one (as in :class:`FaultReport`); poses
are ``[x_m, y_m, heading_rad]`` in the world frame, heading wrapped to [−π, π).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar, cast

import numpy as np
import numpy.typing as npt

from ground_station.params import UnicycleParams

from .kernels import unicycle_arcs

FloatArray = npt.NDArray[np.float64]

__all__ = ["UnicycleBackend", "wrap_angle"]


def wrap_angle(a: npt.ArrayLike) -> FloatArray:
    """Wrap angles (rad, any shape) to [−π, π)."""
    arr = np.asarray(a, dtype=np.float64)
    out: FloatArray = (arr + np.pi) % (2.0 * np.pi) - np.pi
    return out


class UnicycleBackend:
    """``n`` simulated differential-drive robots integrated together (no per-robot Python loop for large ``n``).

    Parameters
    ----------
    params:
        One :class:`UnicycleParams` for all robots, or a sequence of ``n`` of them.
    pose0:
        Initial poses, shape ``(n, 3)``: ``[x_m, y_m, heading_rad]``.

    Public state (read-only by convention):

    - ``pose`` ``(n, 3)`` — ``[x_m, y_m, heading_rad]``.
    - ``v_mps`` ``(n,)``, ``omega_radps`` ``(n,)`` — body twist applied during the last :meth:`step`.
    - ``wheel_cmd`` ``(n, 2)`` — clamped commanded wheel speeds ``[right, left]`` (rad/s).
    - ``gamma`` ``(n, 2)`` — loss of effectiveness ``[right, left]`` ∈ [0, 1].
    - ``t_s`` — simulated time (s) accumulated by :meth:`step`.
    - ``wheel_radius_m``, ``half_track_m``, ``wheel_speed_max_radps`` — ``(n,)`` parameter arrays.
    """

    scalar_max_n: ClassVar[int] = 1_000_000
    """Largest team integrated per robot by the compiled kernel: in practice every team, since it beats
    numpy at every size measured (5 steps of 20 / 50 / 100 / 200 robots: 3.8 / 5.1 / 7.3 / 11.9 µs against
    50 / 52 / 56 / 65 µs; 2026-12-15). The numpy path is the reference the tests and the benchmarks'
    naive mode compare against. Read at construction; 0 forces the numpy path."""

    def __init__(self, params: Sequence[UnicycleParams] | UnicycleParams, pose0: npt.ArrayLike) -> None:
        pose = np.array(pose0, dtype=np.float64, copy=True)
        if pose.ndim == 1:
            pose = pose.reshape(1, -1)
        if pose.ndim != 2 or pose.shape[1] != 3:
            raise ValueError(f"pose0 must have shape (n, 3), got {pose.shape}")
        if not np.all(np.isfinite(pose)):
            raise ValueError("pose0 must be finite")
        n = pose.shape[0]
        plist = [params] * n if isinstance(params, UnicycleParams) else list(params)
        if len(plist) != n:
            raise ValueError(f"got {len(plist)} parameter sets for {n} robots")
        self.n: int = n
        self.params: tuple[UnicycleParams, ...] = tuple(plist)
        self.wheel_radius_m: FloatArray = np.array([p.wheel_radius_m for p in plist], dtype=np.float64)
        self.half_track_m: FloatArray = np.array([p.half_track_m for p in plist], dtype=np.float64)
        self.wheel_speed_max_radps: FloatArray = np.array([p.wheel_speed_max_radps for p in plist], dtype=np.float64)
        if np.any(self.wheel_radius_m <= 0) or np.any(self.half_track_m <= 0):
            raise ValueError("wheel_radius_m and half_track_m must be > 0")
        if np.any(self.wheel_speed_max_radps < 0):
            raise ValueError("wheel_speed_max_radps must be >= 0")
        pose[:, 2] = wrap_angle(pose[:, 2])
        self.pose: FloatArray = pose
        self.v_mps: FloatArray = np.zeros(n)
        self.omega_radps: FloatArray = np.zeros(n)
        self.wheel_cmd: FloatArray = np.zeros((n, 2))
        self.gamma: FloatArray = np.zeros((n, 2))
        self.t_s: float = 0.0
        self._use_scalar = n <= self.scalar_max_n  # the code path, chosen once
        # the buffers of wheel_cmd (flat: robot i at 2 i) and wheel_speed_max_radps, for set_wheels: plain
        # indexing, ≈ 3× cheaper than numpy's (the arrays are never replaced, only written in place)
        self._cmd_flat = cast("memoryview[float]", self.wheel_cmd.reshape(-1).data)
        self._wmax = cast("memoryview[float]", self.wheel_speed_max_radps.data)
        # per robot (r/2 [m], r/(2h) [1]) for the compiled path
        self._geom: FloatArray = np.array(
            [(0.5 * p.wheel_radius_m, p.wheel_radius_m / (2.0 * p.half_track_m)) for p in plist], dtype=np.float64
        ).reshape(n, 2)

    # ------------------------------------------------------------------ commands

    def _clamp(self, w: FloatArray, wmax: FloatArray) -> FloatArray:
        w = np.where(np.isfinite(w), w, 0.0)  # NaN → 0; ±inf → 0 too (never trust a non-finite command)
        out: FloatArray = np.clip(w, -wmax, wmax)
        return out

    def set_wheels(self, i: int, right_radps: float, left_radps: float) -> None:
        """Command robot ``i``'s wheel speeds (rad/s); each is clamped to ±wheel_speed_max, NaN → 0."""
        wmax = self._wmax[i]
        out = []
        for value in (right_radps, left_radps):
            w = float(value)
            if not math.isfinite(w):  # NaN → 0; ±inf → 0 too (never trust a non-finite command)
                w = 0.0
            out.append(-wmax if w < -wmax else wmax if w > wmax else w)
        cmd, k = self._cmd_flat, 2 * i  # i < 0 counts from the end, as in self.wheel_cmd[i]
        cmd[k], cmd[k + 1] = out

    def set_all_wheels(self, wheels_radps: npt.ArrayLike) -> None:
        """Command all robots at once: ``wheels_radps`` ``(n, 2)`` ``[right, left]`` (rad/s), clamped."""
        w = np.asarray(wheels_radps, dtype=np.float64)
        if w.shape != (self.n, 2):
            raise ValueError(f"wheels_radps must have shape ({self.n}, 2), got {w.shape}")
        self.wheel_cmd[:] = self._clamp(w, self.wheel_speed_max_radps[:, None])

    def set_loss(self, i: int, gamma_right: float, gamma_left: float) -> None:
        """Set robot ``i``'s per-wheel loss of effectiveness γ (clipped to [0, 1]; NaN → 0)."""
        g = np.array([gamma_right, gamma_left], dtype=np.float64)
        g = np.where(np.isfinite(g), g, 0.0)
        self.gamma[i] = np.clip(g, 0.0, 1.0)

    def stop(self, i: int) -> None:
        """Zero robot ``i``'s wheel commands (the robot stops at the next :meth:`step`)."""
        self.wheel_cmd[i] = 0.0

    # ------------------------------------------------------------------ physics

    @property
    def wheel_actual_radps(self) -> FloatArray:
        """Wheel speeds actually achieved, ``(n, 2)`` ``[right, left]`` (rad/s): (1 − γ) × commanded."""
        out: FloatArray = (1.0 - self.gamma) * self.wheel_cmd
        return out

    def step(self, dt_s: float) -> None:
        """Advance all robots by ``dt_s`` seconds with the wheel commands held constant.

        Exact arc integration: with a = ω dt / 2 the displacement is the chord
        v dt · sinc(a) along the mean heading φ + a, which is exact for constant (v, ω) and
        smooth as ω → 0 (straight line).
        """
        self.step_n(dt_s, 1)

    def step_n(self, dt_s: float, n_steps: int) -> None:
        """Advance all robots by ``n_steps`` steps of ``dt_s`` seconds, the wheel commands held throughout.

        The arc is exact for constant (v, ω), so this is one arc of ``n_steps · dt_s`` seconds (equal to
        ``n_steps`` calls of :meth:`step` up to rounding); ``t_s`` advances by ``dt_s`` ``n_steps`` times.
        """
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        if n_steps < 0:
            raise ValueError(f"n_steps must be >= 0, got {n_steps}")
        if n_steps == 0:
            return
        span = dt_s * n_steps
        if self._use_scalar:
            self._arc_scalar(span)
        else:
            self._arc_vectorised(span)
        for _ in range(n_steps):
            self.t_s += dt_s

    def _arc_scalar(self, span_s: float) -> None:
        """Exact arcs of ``span_s`` [s] for every robot, one robot at a time with plain floats."""
        v, om = np.empty(self.n), np.empty(self.n)
        unicycle_arcs(self.pose, self.wheel_cmd, self.gamma, self._geom, span_s, v, om)
        self.v_mps = v
        self.omega_radps = om

    def _arc_vectorised(self, span_s: float) -> None:
        """Exact arcs of ``span_s`` [s] for every robot at once (numpy across robots)."""
        w = self.wheel_actual_radps
        r = self.wheel_radius_m
        v = r * (w[:, 0] + w[:, 1]) * 0.5
        om = r * (w[:, 0] - w[:, 1]) / (2.0 * self.half_track_m)
        half = 0.5 * om * span_s
        sinc = np.divide(np.sin(half), half, out=np.ones_like(half), where=half != 0.0)  # sin(a)/a, 1 at 0
        chord = v * span_s * sinc
        mid = self.pose[:, 2] + half
        self.pose[:, 0] += chord * np.cos(mid)
        self.pose[:, 1] += chord * np.sin(mid)
        self.pose[:, 2] = wrap_angle(self.pose[:, 2] + om * span_s)
        self.v_mps = v
        self.omega_radps = om

    # ------------------------------------------------------------------ outputs

    def poses(self) -> tuple[FloatArray, FloatArray]:
        """Current poses as mocap would see them.

        Returns ``(pos_m (n, 3) with z = 0, quat_xyzw (n, 4))``; the quaternion is a pure yaw
        rotation body → world, scalar last.
        """
        pos = np.zeros((self.n, 3))
        pos[:, :2] = self.pose[:, :2]
        half = 0.5 * self.pose[:, 2]
        quat = np.zeros((self.n, 4))
        quat[:, 2] = np.sin(half)
        quat[:, 3] = np.cos(half)
        return pos, quat
