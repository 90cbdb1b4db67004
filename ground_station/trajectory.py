"""The leader's reference trajectory: take-off, then a planar path at constant speed.

:class:`LeaderTrajectory` maps *mission time* ``s`` (seconds; equal to clock time unless the
re-planner slows it down) to position, velocity and acceleration, world frame, z up:

* ``s < takeoff_start_s``: on the ground at the initial position;
* take-off: a quintic (minimum-jerk) climb to ``takeoff_height_m`` over ``takeoff_duration_s``;
* hover until ``path_start_s``; then the path, a chain of line and arc segments travelled with a
  trapezoidal speed profile (``accel_mps2``, cruise ``speed_mps``), ending at rest.

Paths: ``line`` (straight to ``end_m``), ``waypoints`` (polyline, optionally closed), ``circle``
(straight to the nearest point of the circle, then ``laps`` turns), ``hover``.
"""

from __future__ import annotations

import bisect
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from .config import CirclePath, HoverPath, LinePath, TrajectoryConfig, WaypointPath

Vec = np.ndarray
Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class _Line:
    p0: tuple[float, float]
    p1: tuple[float, float]
    length: float = field(init=False, repr=False, compare=False)
    tangent: tuple[float, float] = field(init=False, repr=False, compare=False)  # unit; (1, 0) if length 0

    def __post_init__(self) -> None:
        L = math.hypot(self.p1[0] - self.p0[0], self.p1[1] - self.p0[1])
        t = (1.0, 0.0) if L <= 0 else ((self.p1[0] - self.p0[0]) / L, (self.p1[1] - self.p0[1]) / L)
        object.__setattr__(self, "length", L)
        object.__setattr__(self, "tangent", t)

    def at(self, d: float) -> tuple[tuple[float, float], tuple[float, float], float]:
        """Point at arc length d, unit tangent, signed curvature."""
        if self.length <= 0:
            return self.p0, (1.0, 0.0), 0.0
        tx, ty = self.tangent
        return (self.p0[0] + tx * d, self.p0[1] + ty * d), (tx, ty), 0.0


@dataclass(frozen=True, slots=True)
class _Arc:
    center: tuple[float, float]
    radius: float
    theta0: float
    sweep: float  # signed, radians (positive = counter-clockwise)

    @property
    def length(self) -> float:
        return abs(self.sweep) * self.radius

    def at(self, d: float) -> tuple[tuple[float, float], tuple[float, float], float]:
        sgn = 1.0 if self.sweep >= 0 else -1.0
        th = self.theta0 + sgn * d / self.radius
        p = (self.center[0] + self.radius * math.cos(th), self.center[1] + self.radius * math.sin(th))
        t = (-sgn * math.sin(th), sgn * math.cos(th))
        return p, t, sgn / self.radius


def _segments(start: tuple[float, float], path: LinePath | CirclePath | WaypointPath | HoverPath) -> list[_Line | _Arc]:
    segs: list[_Line | _Arc] = []
    if isinstance(path, HoverPath):
        return segs
    if isinstance(path, LinePath):
        segs.append(_Line(start, (path.end_m[0], path.end_m[1])))
    elif isinstance(path, WaypointPath):
        pts = [start, *[(p[0], p[1]) for p in path.points_m]]
        if path.loop:
            pts.append(pts[1])
        segs += [_Line(a, b) for a, b in itertools.pairwise(pts)]
    else:
        cx, cy = path.center_m
        dx, dy = start[0] - cx, start[1] - cy
        r0 = math.hypot(dx, dy)
        th0 = math.atan2(dy, dx) if r0 > 1e-9 else 0.0
        entry = (cx + path.radius_m * math.cos(th0), cy + path.radius_m * math.sin(th0))
        if math.hypot(entry[0] - start[0], entry[1] - start[1]) > 1e-6:
            segs.append(_Line(start, entry))
        sweep = 2 * math.pi * path.laps * (1.0 if path.direction == "ccw" else -1.0)
        segs.append(_Arc((cx, cy), path.radius_m, th0, sweep))
    return [s for s in segs if s.length > 1e-9]


@dataclass(frozen=True, slots=True)
class ReferenceSample:
    """Leader reference at one mission time (world frame, z up)."""

    pos_m: tuple[float, float, float]
    vel_mps: tuple[float, float, float]
    acc_mps2: tuple[float, float, float]
    yaw_rad: float


class LeaderTrajectory:
    """Immutable after construction; :meth:`at` is a pure function of mission time."""

    def __init__(self, cfg: TrajectoryConfig, start_xy: tuple[float, float]) -> None:
        self.cfg = cfg
        self.start_xy = start_xy
        self.segments = _segments(start_xy, cfg.path)
        self._cum = np.cumsum([0.0] + [s.length for s in self.segments])
        self._cum_list: list[float] = self._cum.tolist()  # bisect on floats: np.searchsorted costs µs a call
        self.length_m = float(self._cum[-1])
        self.speed_mps = 0.0 if isinstance(cfg.path, HoverPath) else float(cfg.path.speed_mps)
        a = cfg.accel_mps2
        v = self.speed_mps
        if self.length_m <= 0 or v <= 0:
            self._ta = self._tc = 0.0
            self._vpk = 0.0
        else:
            # trapezoid, or triangle if the path is too short to reach cruise speed
            d_acc = v * v / (2 * a)
            if 2 * d_acc > self.length_m:
                v = math.sqrt(self.length_m * a)
                d_acc = self.length_m / 2
            self._vpk = v
            self._ta = v / a
            self._tc = (self.length_m - 2 * d_acc) / v
        self.path_duration_s = 2 * self._ta + self._tc
        self.yaw_rad = math.radians(cfg.yaw_deg)

    @property
    def end_s(self) -> float:
        """Mission time at which the path ends (the leader then hovers at its end point)."""
        return self.cfg.path_start_s + self.path_duration_s

    def _profile(self, tau: float) -> tuple[float, float, float]:
        """Arc length, speed, tangential acceleration at path time tau ≥ 0."""
        a, v, ta, tc = self.cfg.accel_mps2, self._vpk, self._ta, self._tc
        if v <= 0 or tau <= 0:
            return 0.0, 0.0, 0.0
        if tau < ta:
            return 0.5 * a * tau * tau, a * tau, a
        d_acc = 0.5 * a * ta * ta
        if tau < ta + tc:
            return d_acc + v * (tau - ta), v, 0.0
        t3 = tau - ta - tc
        if t3 < ta:
            return d_acc + v * tc + v * t3 - 0.5 * a * t3 * t3, v - a * t3, -a
        return self.length_m, 0.0, 0.0

    def _planar(self, d: float) -> tuple[tuple[float, float], tuple[float, float], float]:
        if not self.segments:
            return self.start_xy, (1.0, 0.0), 0.0
        d = min(max(d, 0.0), self.length_m)
        i = bisect.bisect_right(self._cum_list, d) - 1  # = np.searchsorted(side="right") - 1
        i = min(max(i, 0), len(self.segments) - 1)
        return self.segments[i].at(d - self._cum_list[i])

    def _altitude(self, s: float) -> tuple[float, float, float]:
        c = self.cfg
        if s <= c.takeoff_start_s:
            return 0.0, 0.0, 0.0
        T = c.takeoff_duration_s
        x = min((s - c.takeoff_start_s) / T, 1.0)
        if x >= 1.0:
            return c.takeoff_height_m, 0.0, 0.0
        h = c.takeoff_height_m
        pos = h * (10 * x**3 - 15 * x**4 + 6 * x**5)
        vel = h * (30 * x**2 - 60 * x**3 + 30 * x**4) / T
        acc = h * (60 * x - 180 * x**2 + 120 * x**3) / (T * T)
        return pos, vel, acc

    def distance_at(self, s: float) -> float:
        """How far along the path [m] the reference is at mission time ``s`` (0 before ``path_start_s``)."""
        return self._profile(s - self.cfg.path_start_s)[0]

    def at_distance(self, d: float) -> tuple[float, float]:
        """The path's ground point ``d`` m along it (clamped to [0, length])."""
        return self._planar(d)[0]

    def at(self, s: float) -> ReferenceSample:
        return ReferenceSample(*self.vectors(s), self.yaw_rad)

    def vectors(self, s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position (m), velocity (m/s), acceleration (m/s²) at mission time ``s`` (:meth:`at` without
        the yaw)."""
        z, vz, az = self._altitude(s)
        d, sp, at = self._profile(s - self.cfg.path_start_s)
        (x, y), (tx, ty), kappa = self._planar(d)
        # acceleration = tangential + centripetal (normal = tangent rotated +90°, scaled by signed curvature)
        an = sp * sp * kappa
        ax = at * tx - an * ty
        ay = at * ty + an * tx
        return (x, y, z), (sp * tx, sp * ty, vz), (ax, ay, az)
