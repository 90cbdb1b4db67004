"""Motion re-coordination after a non-severe fault (paper §3.1.2, Eq. 18).

The leader's nominal reference is a function of *path time* ``s`` (seconds)::

    ref(s) -> (pos_m (3,), vel_mps (3,), acc_mps2 (3,))      world frame, z up

Two re-planning modes, both driven by the team's worst loss of effectiveness γ:

* ``timescale`` (default): the path is the same, it is travelled slower. Path time advances as
  ``ṡ = 1 − γ``; the reference is ``pos = ref(s)``, ``vel = (1 − γ)·ref'(s)``,
  ``acc = (1 − γ)²·ref''(s)`` (the ``s̈`` term of a changing γ is neglected). A change of γ never
  makes the position jump.
* ``paper``: Eq. 18 as written — ``x_r, y_r, ẋ_r, ẏ_r`` (and, for consistency, ``ẍ_r, ÿ_r``)
  multiplied by ``(1 − γ)``, ``z`` untouched, path time = clock time. This shrinks the path toward
  the world origin, so the reference position jumps when γ changes; kept to reproduce the paper.

An optional slew limit ``gamma_rate_max_per_s`` makes the applied γ approach the requested one at
a bounded rate (so the timescale velocity is continuous too); the default applies γ at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
RefFn = Callable[[float], tuple[Sequence[float], Sequence[float], Sequence[float]]]
"""``ref(s) -> (pos_m (3,), vel_mps (3,), acc_mps2 (3,))``, derivatives taken w.r.t. s."""

ReplanMode = Literal["paper", "timescale"]
REPLAN_MODES: tuple[str, ...] = get_args(ReplanMode)


@dataclass(frozen=True, slots=True)
class ReplannerSettings:
    """``mode``: ``timescale`` (default) or ``paper``; ``gamma_rate_max_per_s``: slew limit on the
    applied γ (1/s, ``inf`` = apply at once)."""

    mode: ReplanMode = "timescale"
    gamma_rate_max_per_s: float = math.inf

    def __post_init__(self) -> None:
        if self.mode not in REPLAN_MODES:
            raise ValueError(f"unknown re-planning mode {self.mode!r}; choose one of {REPLAN_MODES}")
        if not self.gamma_rate_max_per_s > 0:
            raise ValueError("gamma_rate_max_per_s must be > 0")


@dataclass(frozen=True, slots=True)
class ReplannerState:
    """``s_path_s``: path time (s) at which the nominal reference is evaluated; ``gamma``: the γ
    currently applied (dimensionless, [0, 1])."""

    s_path_s: float = 0.0
    gamma: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.s_path_s):
            raise ValueError("s_path_s must be finite")
        if not (0.0 <= self.gamma <= 1.0):
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")


DEFAULT_REPLANNER_SETTINGS = ReplannerSettings()


def worst_gamma(gammas: Iterable[float]) -> float:
    """The γ that governs: the largest finite value, clipped to [0, 1]; 0 for none."""
    vals = [float(g) for g in gammas if math.isfinite(g)]
    return min(max(max(vals), 0.0), 1.0) if vals else 0.0  # plain floats: np.clip costs µs per scalar


def step(
    state: ReplannerState,
    gamma_worst: float,
    dt_s: float,
    settings: ReplannerSettings = DEFAULT_REPLANNER_SETTINGS,
) -> ReplannerState:
    """Advance by ``dt_s`` seconds of clock time with the team's worst γ ``gamma_worst``.

    The applied γ moves to ``gamma_worst`` (clipped to [0, 1]; non-finite → keep the current γ),
    at most ``gamma_rate_max_per_s·dt_s`` per step. In ``timescale`` mode path time advances by
    ``(1 − γ)·dt_s`` (trapezoidal in γ), in ``paper`` mode by ``dt_s``.
    """
    if not (math.isfinite(dt_s) and dt_s >= 0.0):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
    target = min(max(float(gamma_worst), 0.0), 1.0) if math.isfinite(gamma_worst) else state.gamma
    max_change = settings.gamma_rate_max_per_s * dt_s
    gamma = state.gamma + min(max(target - state.gamma, -max_change), max_change)
    # timescale: ṡ = 1 − γ (trapezoidal over the step); paper: path time is clock time.
    ds = (1.0 - 0.5 * (state.gamma + gamma)) * dt_s if settings.mode == "timescale" else dt_s
    return ReplannerState(s_path_s=state.s_path_s + ds, gamma=gamma)


Vec3 = tuple[float, float, float]


def reference(
    state: ReplannerState,
    ref_fn: RefFn,
    settings: ReplannerSettings = DEFAULT_REPLANNER_SETTINGS,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The re-planned reference ``(pos_m (3,), vel_mps (3,), acc_mps2 (3,))`` at ``state``."""
    pos, vel, acc = reference_values(state, ref_fn, settings)
    return np.array(pos), np.array(vel), np.array(acc)


def reference_values(
    state: ReplannerState,
    ref_fn: RefFn,
    settings: ReplannerSettings = DEFAULT_REPLANNER_SETTINGS,
) -> tuple[Vec3, Vec3, Vec3]:
    """:func:`reference` as three tuples of floats (m, m/s, m/s²), for a caller that wants plain
    floats: 3-vectors, whose numpy arrays cost more than the arithmetic."""
    pos, vel, acc = ([float(x) for x in a] for a in ref_fn(state.s_path_s))
    if not len(pos) == len(vel) == len(acc) == 3:
        raise ValueError(f"ref_fn must give three 3-vectors, got lengths {len(pos)}, {len(vel)}, {len(acc)}")
    k = 1.0 - state.gamma
    if settings.mode == "timescale":
        kp, kv, ka = (1.0, 1.0, 1.0), (k, k, k), (k * k, k * k, k * k)
    else:
        kp = kv = ka = (k, k, 1.0)
    return (
        (pos[0] * kp[0], pos[1] * kp[1], pos[2] * kp[2]),
        (vel[0] * kv[0], vel[1] * kv[1], vel[2] * kv[2]),
        (acc[0] * ka[0], acc[1] * ka[1], acc[2] * ka[2]),
    )
