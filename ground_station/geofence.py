"""The lab's geofence: the box every vehicle's tracked position must stay in.

Two layers, as an autopilot's fence (PX4's geofence, ArduPilot's fence and its margin):

* **hard**: the box ``x ∈ [x_min, x_max]``, ``y ∈ [y_min, y_max]``, ``z ≤ z_max``. A vehicle whose
  tracked position leaves it is acted on at once: a ground robot is stopped and removed from the
  formation (the supervisor re-assigns the slots, cause ``geofence``), the leader lands where it is
  (then everything stops). Set it inside the walls by at least a robot's braking distance.
* **soft**: the followers' MPC references are held ``margin_m`` inside the box (a slot that falls
  outside, for example after a re-assignment turned the shape, is followed up to the edge and no
  further), so a robot that obeys its commands never reaches the hard box. A config whose leader
  path or formation slots leave the soft box is refused before anything starts
  (:func:`ground_station.config.load_config`).

Pure functions on plain numbers and arrays; the runner calls them once a control tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, slots=True)
class Geofence:
    """Axis-aligned box in the mocap's world frame [m], with a ceiling and a soft margin."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    z_max_m: float
    margin_m: float = 0.2

    def __post_init__(self) -> None:
        vals = (self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m, self.z_max_m, self.margin_m)
        if not all(np.isfinite(vals)):
            raise ValueError("geofence bounds must be finite")
        if self.margin_m < 0:
            raise ValueError(f"geofence margin_m must be >= 0, got {self.margin_m!r}")
        for axis, lo, hi in (("x", self.x_min_m, self.x_max_m), ("y", self.y_min_m, self.y_max_m)):
            if not hi - lo > 2 * self.margin_m:
                raise ValueError(
                    f"geofence {axis}_m [{lo:g}, {hi:g}] must be wider than twice margin_m ({self.margin_m:g} m)"
                )
        if not self.z_max_m > self.margin_m:
            raise ValueError(f"geofence z_max_m ({self.z_max_m:g}) must be above margin_m ({self.margin_m:g})")

    @classmethod
    def from_config(cls, c: Any) -> Geofence:
        """From a :class:`ground_station.config.GeofenceConfig`."""
        return cls(c.x_m[0], c.x_m[1], c.y_m[0], c.y_m[1], c.z_max_m, c.margin_m)

    def describe(self) -> str:
        return (
            f"x ∈ [{self.x_min_m:g}, {self.x_max_m:g}] m, y ∈ [{self.y_min_m:g}, {self.y_max_m:g}] m, "
            f"z ≤ {self.z_max_m:g} m"
        )

    def breach(self, x_m: float, y_m: float, z_m: float | None = None, inset_m: float = 0.0) -> str | None:
        """Which bound ``(x, y[, z])`` is beyond (the first one, e.g. ``"x = 2.134 m > 2 m"``), or None
        inside. ``inset_m``: test against the box shrunk by this much (the soft box: ``margin_m``)."""
        checks = (
            ("x", x_m, self.x_min_m + inset_m, self.x_max_m - inset_m),
            ("y", y_m, self.y_min_m + inset_m, self.y_max_m - inset_m),
        )
        for axis, v, lo, hi in checks:
            if not v >= lo:  # NaN counts as outside
                return f"{axis} = {v:.3f} m < {lo:g} m"
            if not v <= hi:
                return f"{axis} = {v:.3f} m > {hi:g} m"
        if z_m is not None and not z_m <= self.z_max_m - inset_m:
            return f"z = {z_m:.3f} m > {self.z_max_m - inset_m:g} m"
        return None

    def outside(self, xy_m: np.ndarray) -> np.ndarray:
        """(n,) bool: which rows of ``xy_m`` (n, 2) are outside the hard box (NaN rows count as inside:
        a position never tracked is the mocap's business, not the fence's)."""
        from .control.kernels import outside_box  # compiled; imported when used (config checks need none)

        out = np.empty(xy_m.shape[0], dtype=bool)
        outside_box(
            np.ascontiguousarray(xy_m, dtype=np.float64), self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m, out
        )
        return out

    def hold_inside(self, z_ref: np.ndarray) -> np.ndarray:
        """Hold MPC references ``z_ref`` (n, Np, 4: x, y, ẋ, ẏ) inside the soft box, in place: a
        position beyond it is moved onto its edge and the velocity along that axis set to 0 (the
        reference stands at the edge instead of pulling on). Returns (n,) bool: whose were moved."""
        from .control.kernels import hold_in_box

        m = self.margin_m
        moved = np.empty(z_ref.shape[0], dtype=bool)
        hold_in_box(z_ref, self.x_min_m + m, self.x_max_m - m, self.y_min_m + m, self.y_max_m - m, moved)
        return moved
