"""Formation shape library (paper §3.1.1, Fig. 5).

A *shape* for ``n`` followers is a tuple of ``n`` :class:`Slot`\\ s, each a distance and an angle
relative to the leader's ground projection. The angle ``angle_deg`` is measured counter-clockwise
from the leader's heading to the leader→follower vector, so a slot's world position is::

    p = p_leader + distance_m · [cos(ψ + φ), sin(ψ + φ)]          ψ = leader heading, φ = angle

Defaults (:data:`DEFAULT_SHAPES`): the paper's two shapes exactly — two followers in a triangle
at (0.75 m, 120°) and (0.75 m, 240°), one survivor at (0.75 m, 90°) — and, for 3–6 followers,
shapes in the spirit of Fig. 5 (a T, a square, a pentagon open ahead, a hexagon around the leader).
Any other ``n`` uses :func:`generic_shape`: ``n`` slots evenly spread on a circle with the gap
ahead of the leader, the radius grown so that neighbouring slots keep ``min_spacing_m``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Slot:
    """One formation slot relative to the leader: distance (m) and angle (deg, CCW from heading)."""

    distance_m: float
    angle_deg: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.distance_m) and self.distance_m > 0.0):
            raise ValueError(f"Slot distance_m must be finite and > 0, got {self.distance_m!r}")
        if not math.isfinite(self.angle_deg):
            raise ValueError(f"Slot angle_deg must be finite, got {self.angle_deg!r}")
        # Normalise to [0, 360) so that equal slots compare equal.
        object.__setattr__(self, "distance_m", float(self.distance_m))
        object.__setattr__(self, "angle_deg", float(self.angle_deg) % 360.0)

    @property
    def angle_rad(self) -> float:
        return math.radians(self.angle_deg)


Shape = tuple[Slot, ...]


def _shape(pairs: Sequence[tuple[float, float]]) -> Shape:
    return tuple(Slot(d, a) for d, a in pairs)


DEFAULT_SHAPES: Mapping[int, Shape] = MappingProxyType(
    {
        1: _shape([(0.75, 90.0)]),
        2: _shape([(0.75, 120.0), (0.75, 240.0)]),
        3: _shape([(0.75, 90.0), (0.75, 180.0), (0.75, 270.0)]),
        4: _shape([(0.75, 45.0), (0.75, 135.0), (0.75, 225.0), (0.75, 315.0)]),
        5: _shape([(0.9, 60.0), (0.9, 120.0), (0.9, 180.0), (0.9, 240.0), (0.9, 300.0)]),
        6: _shape([(1.0, a) for a in (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)]),
    }
)
"""The built-in shapes for 1–6 followers (distances in m, angles in deg)."""


def generic_shape(n: int, base_distance_m: float = 1.0, min_spacing_m: float = 0.75) -> Shape:
    """``n`` slots evenly spread on a circle around the leader, leaving the gap ahead of it.

    Angles are ``360·k/(n+1)`` for ``k = 1..n`` (deg), which for ``n = 2`` is the paper's
    triangle. The radius is ``max(base_distance_m, min_spacing_m / (2 sin(π/(n+1))))`` so that
    neighbouring slots are at least ``min_spacing_m`` apart.
    """
    if n < 1:
        raise ValueError(f"a shape needs n >= 1 followers, got {n}")
    if base_distance_m <= 0 or min_spacing_m < 0:
        raise ValueError("base_distance_m must be > 0 and min_spacing_m >= 0")
    step_deg = 360.0 / (n + 1)
    radius_m = max(base_distance_m, min_spacing_m / (2.0 * math.sin(math.pi / (n + 1))))
    return tuple(Slot(radius_m, step_deg * k) for k in range(1, n + 1))


def shape_offsets(shape: Shape, leader_heading_rad: float = 0.0) -> FloatArray:
    """Leader→slot vectors in the world frame, shape (n, 2), metres."""
    d = np.array([s.distance_m for s in shape], dtype=np.float64)
    th = leader_heading_rad + np.radians(np.array([s.angle_deg for s in shape], dtype=np.float64))
    return np.stack([d * np.cos(th), d * np.sin(th)], axis=-1).reshape(len(shape), 2)


def min_slot_spacing_m(shape: Shape) -> float:
    """Smallest distance between two slots of ``shape`` (m); ``inf`` for a single slot."""
    if len(shape) < 2:
        return math.inf
    off = shape_offsets(shape)
    diff = off[:, None, :] - off[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    iu = np.triu_indices(len(shape), k=1)
    return float(dist[iu].min())


def rotated(shape: Shape, angle_deg: float) -> Shape:
    """``shape`` turned by ``angle_deg`` about the leader (every slot's angle + ``angle_deg``)."""
    return tuple(Slot(s.distance_m, s.angle_deg + angle_deg) for s in shape)


def path_clearances_m(
    shape: Shape, leader_path_xy_m: ArrayLike, leader_heading_rad: float, obstacles_xy_m: ArrayLike
) -> FloatArray:
    """(k,) for each point of ``leader_path_xy_m`` (k, 2) with the leader there, the smallest distance
    (m) from any slot of ``shape`` to any obstacle of ``obstacles_xy_m`` (m, 2); ``inf`` without any."""
    obs = np.asarray(obstacles_xy_m, dtype=np.float64).reshape(-1, 2)
    path = np.asarray(leader_path_xy_m, dtype=np.float64).reshape(-1, 2)
    if obs.shape[0] == 0 or not shape:
        return np.full(path.shape[0], np.inf)
    slots = path[:, None, :] + shape_offsets(shape, leader_heading_rad)[None, :, :]  # (k, n, 2)
    diff = slots[:, :, None, :] - obs[None, None, :, :]
    out: FloatArray = np.hypot(diff[..., 0], diff[..., 1]).min(axis=(1, 2))
    return out


def slot_positions(shape: Shape, leader_xy: ArrayLike, leader_heading_rad: float) -> FloatArray:
    """World positions of the slots, shape (n, 2), metres.

    ``leader_xy``: the leader's ground projection (2,) in m; ``leader_heading_rad``: its yaw ψ.
    """
    lxy = np.asarray(leader_xy, dtype=np.float64).reshape(-1)[:2]
    return lxy[None, :] + shape_offsets(shape, leader_heading_rad)


def slot_velocities(
    shape: Shape,
    leader_vel_xy: ArrayLike,
    leader_heading_rad: float,
    leader_yaw_rate_radps: float,
) -> FloatArray:
    """Reference velocities of the slots, shape (n, 2), m/s.

    ``ṗ_slot = v_leader + ψ̇ · l · [−sin(ψ+φ), cos(ψ+φ)]`` — the slot is rigidly attached to the
    leader's heading frame.
    """
    vxy = np.asarray(leader_vel_xy, dtype=np.float64).reshape(-1)[:2]
    off = shape_offsets(shape, leader_heading_rad)
    perp = np.stack([-off[:, 1], off[:, 0]], axis=-1)
    return vxy[None, :] + leader_yaw_rate_radps * perp


def slot_accelerations(
    shape: Shape,
    leader_acc_xy: ArrayLike,
    leader_heading_rad: float,
    leader_yaw_rate_radps: float,
    leader_yaw_acc_radps2: float = 0.0,
) -> FloatArray:
    """Reference accelerations of the slots, shape (n, 2), m/s².

    ``p̈_slot = a_leader − ψ̇² · r + ψ̈ · r⊥`` with ``r`` the leader→slot vector.
    """
    axy = np.asarray(leader_acc_xy, dtype=np.float64).reshape(-1)[:2]
    off = shape_offsets(shape, leader_heading_rad)
    perp = np.stack([-off[:, 1], off[:, 0]], axis=-1)
    return axy[None, :] - leader_yaw_rate_radps**2 * off + leader_yaw_acc_radps2 * perp


@dataclass(frozen=True, slots=True)
class ShapeLibrary:
    """Shapes by follower count: configured overrides, then :data:`DEFAULT_SHAPES`, then generic.

    ``overrides``: ``{n: shape}``; every shape has exactly ``n`` slots whose pairwise spacing is
    at least ``min_slot_spacing_m`` (m). ``generic_distance_m`` and ``generic_spacing_m`` (m)
    parametrise :func:`generic_shape` for counts not otherwise covered.
    """

    overrides: Mapping[int, Shape] = field(default_factory=lambda: MappingProxyType({}))
    min_slot_spacing_m: float = 0.4
    generic_distance_m: float = 1.0
    generic_spacing_m: float = 0.75

    def __post_init__(self) -> None:
        if not (self.min_slot_spacing_m >= 0 and math.isfinite(self.min_slot_spacing_m)):
            raise ValueError("min_slot_spacing_m must be finite and >= 0")
        if not self.generic_distance_m > 0:
            raise ValueError("generic_distance_m must be > 0")
        if self.generic_spacing_m < self.min_slot_spacing_m:
            raise ValueError("generic_spacing_m must be >= min_slot_spacing_m")
        checked: dict[int, Shape] = {}
        for n, shape in self.overrides.items():
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ValueError(f"shape key must be an int follower count >= 1, got {n!r}")
            shape_t = tuple(shape)
            if len(shape_t) != n:
                raise ValueError(f"shape for {n} followers has {len(shape_t)} slots")
            if not all(isinstance(s, Slot) for s in shape_t):
                raise TypeError(f"shape for {n} followers must contain Slot objects")
            spacing = min_slot_spacing_m(shape_t)
            if spacing < self.min_slot_spacing_m:
                raise ValueError(
                    f"shape for {n} followers has slots {spacing:.3f} m apart "
                    f"(< min_slot_spacing_m = {self.min_slot_spacing_m} m)"
                )
            checked[n] = shape_t
        object.__setattr__(self, "overrides", MappingProxyType(checked))

    @classmethod
    def from_config(
        cls,
        config: Mapping[int | str, Sequence[Sequence[float]]] | None = None,
        *,
        min_slot_spacing_m: float = 0.4,
    ) -> ShapeLibrary:
        """Build from a YAML-like dict ``{n: [[l_d_m, phi_d_deg], ...]}`` (keys may be strings)."""
        overrides: dict[int, Shape] = {}
        for key, pairs in (config or {}).items():
            try:
                n = int(key)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"shape key must be a follower count, got {key!r}") from exc
            if isinstance(key, float) or str(n) != str(key).strip():
                raise ValueError(f"shape key must be an integer follower count, got {key!r}")
            if n in overrides:
                raise ValueError(f"shape for {n} followers given twice")
            slots: list[Slot] = []
            for pair in pairs:
                if len(pair) != 2:
                    raise ValueError(f"shape {n}: each slot is [distance_m, angle_deg], got {pair!r}")
                slots.append(Slot(float(pair[0]), float(pair[1])))
            overrides[n] = tuple(slots)
        return cls(overrides=MappingProxyType(overrides), min_slot_spacing_m=min_slot_spacing_m)

    def shape(self, n: int) -> Shape:
        """The shape for ``n`` followers (``n >= 1``)."""
        if n < 1:
            raise ValueError(f"no shape for {n} followers")
        if n in self.overrides:
            return self.overrides[n]
        if n in DEFAULT_SHAPES:
            return DEFAULT_SHAPES[n]
        return generic_shape(n, self.generic_distance_m, self.generic_spacing_m)

    def __call__(self, n: int) -> Shape:
        return self.shape(n)
