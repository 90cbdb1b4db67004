"""Optimal assignment of surviving followers to formation slots (paper §3.1.1, Eqs. 15–17).

Two costs:

* ``distance`` — the paper: minimise the sum of Euclidean distances (Hungarian algorithm);
* ``squared_distance`` — CAPT (Turpin, Michael, Kumar 2014): minimise the sum of squared
  distances. If all starts are pairwise more than 2√2·R apart and so are all goals, the
  synchronised straight-line transfers ``p_i(τ) = (1 − τ) s_i + τ g_i`` (same τ ∈ [0, 1] for every
  robot) never bring two robots of radius R closer than 2R. The safe default.

Rectangular problems (more slots than robots) are solved as they are by
:func:`scipy.optimize.linear_sum_assignment`; unused slots stay empty.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

FloatArray = NDArray[np.float64]

AssignmentCost = Literal["distance", "squared_distance"]
ASSIGNMENT_COSTS: tuple[str, ...] = get_args(AssignmentCost)
DEFAULT_ASSIGNMENT_COST: AssignmentCost = "squared_distance"


@dataclass(frozen=True, slots=True)
class Assignment:
    """Result of :func:`assign_slots`.

    ``slot_of``: robot name → slot index (into the goals array); ``total_cost`` in m
    (``distance``) or m² (``squared_distance``).
    """

    slot_of: Mapping[str, int]
    total_cost: float
    cost: AssignmentCost


def _as_xy(points: ArrayLike, what: str) -> FloatArray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{what} must have shape (n, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite")
    return arr


def cost_matrix(starts_xy_m: ArrayLike, goals_xy_m: ArrayLike, cost: AssignmentCost) -> FloatArray:
    """Cost of sending robot i (row) to slot j (column), shape (n, m); m or m²."""
    if cost not in ASSIGNMENT_COSTS:
        raise ValueError(f"unknown assignment cost {cost!r}; choose one of {ASSIGNMENT_COSTS}")
    s = _as_xy(starts_xy_m, "starts_xy_m")
    g = _as_xy(goals_xy_m, "goals_xy_m")
    diff = s[:, None, :] - g[None, :, :]
    sq = np.einsum("ijk,ijk->ij", diff, diff)
    return np.sqrt(sq) if cost == "distance" else sq


def assign_indices(
    starts_xy_m: ArrayLike, goals_xy_m: ArrayLike, cost: AssignmentCost = DEFAULT_ASSIGNMENT_COST
) -> tuple[NDArray[np.intp], float]:
    """Slot index for each start (shape (n,)) and the total cost. Requires n ≤ m."""
    c = cost_matrix(starts_xy_m, goals_xy_m, cost)
    n, m = c.shape
    if n > m:
        raise ValueError(f"{n} robots but only {m} slots: every robot needs a slot")
    if n == 0:
        return np.zeros(0, dtype=np.intp), 0.0
    rows, cols = linear_sum_assignment(c)
    out = np.empty(n, dtype=np.intp)
    out[rows] = cols
    return out, float(c[rows, cols].sum())


def assign_slots(
    names: Sequence[str],
    starts_xy_m: ArrayLike,
    goals_xy_m: ArrayLike,
    cost: AssignmentCost = DEFAULT_ASSIGNMENT_COST,
) -> Assignment:
    """Optimal one-robot-per-slot assignment.

    ``names``: the n robots; ``starts_xy_m``: their positions (n, 2) in m; ``goals_xy_m``: the
    slot positions (m, 2) in m, m ≥ n. Returns the robot → slot-index map and the total cost.
    """
    if len(set(names)) != len(names):
        raise ValueError("robot names must be unique")
    s = _as_xy(starts_xy_m, "starts_xy_m")
    if s.shape[0] != len(names):
        raise ValueError(f"{len(names)} names but {s.shape[0]} start positions")
    idx, total = assign_indices(s, goals_xy_m, cost)
    return Assignment(
        slot_of=MappingProxyType({name: int(j) for name, j in zip(names, idx, strict=True)}),
        total_cost=total,
        cost=cost,
    )


def transfer_min_separation_m(starts_xy_m: ArrayLike, ends_xy_m: ArrayLike) -> float:
    """Closest approach (m) of any two robots moving on synchronised straight lines.

    Robot i moves ``p_i(τ) = (1 − τ) s_i + τ e_i``, τ ∈ [0, 1], the same τ for all. Both arrays
    (n, 2), row i of ``ends_xy_m`` being robot i's goal. ``inf`` for fewer than two robots.
    """
    s = _as_xy(starts_xy_m, "starts_xy_m")
    e = _as_xy(ends_xy_m, "ends_xy_m")
    if s.shape != e.shape:
        raise ValueError("starts and ends must have the same shape")
    n = s.shape[0]
    if n < 2:
        return float("inf")
    iu, ju = np.triu_indices(n, k=1)
    d0 = s[iu] - s[ju]  # relative position at τ = 0
    dd = (e[iu] - e[ju]) - d0  # its change over the transfer
    a = np.einsum("ij,ij->i", dd, dd)
    b = np.einsum("ij,ij->i", d0, dd)
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(a > 0, np.clip(-b / np.where(a > 0, a, 1.0), 0.0, 1.0), 0.0)
    closest = d0 + tau[:, None] * dd
    return float(np.hypot(closest[:, 0], closest[:, 1]).min())
