"""Motion re-coordination: Eq. 18 (paper) and time-scaling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground_station.ftcc.replanner import (
    ReplannerSettings,
    ReplannerState,
    reference,
    step,
    worst_gamma,
)

RADIUS_M, OMEGA_RADPS, CENTER = 1.0, 0.3, np.array([0.5, -0.2])
HEIGHT_M = 1.0


def circle(s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A circle of 1 m radius at 0.3 m/s, 1 m up, centred off the origin."""
    c, sn = math.cos(OMEGA_RADPS * s), math.sin(OMEGA_RADPS * s)
    pos = np.array([CENTER[0] + RADIUS_M * c, CENTER[1] + RADIUS_M * sn, HEIGHT_M])
    vel = np.array([-RADIUS_M * OMEGA_RADPS * sn, RADIUS_M * OMEGA_RADPS * c, 0.0])
    acc = np.array([-RADIUS_M * OMEGA_RADPS**2 * c, -RADIUS_M * OMEGA_RADPS**2 * sn, 0.0])
    return pos, vel, acc


def climb(s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Straight line with a climb: x = 0.2 s, z = 0.1 s."""
    return np.array([1.0 + 0.2 * s, 0.5, 0.1 * s]), np.array([0.2, 0.0, 0.1]), np.zeros(3)


TIMESCALE = ReplannerSettings(mode="timescale")
PAPER = ReplannerSettings(mode="paper")
DT_S = 0.02


def run(settings: ReplannerSettings, gammas: list[float]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    st = ReplannerState()
    out = []
    for g in gammas:
        st = step(st, g, DT_S, settings)
        out.append(reference(st, circle, settings))
    return out


def test_nominal_reference_is_the_path() -> None:
    st = ReplannerState()
    for _ in range(100):
        st = step(st, 0.0, DT_S)
    assert st.s_path_s == pytest.approx(2.0)
    pos, vel, acc = reference(st, circle)
    want = circle(2.0)
    assert np.allclose(pos, want[0]) and np.allclose(vel, want[1]) and np.allclose(acc, want[2])


def test_timescale_scales_speed_and_acceleration() -> None:
    st = ReplannerState(s_path_s=3.0, gamma=0.38)
    pos, vel, acc = reference(st, circle, TIMESCALE)
    nominal = circle(3.0)
    assert np.allclose(pos, nominal[0])  # same path
    assert np.linalg.norm(vel) == pytest.approx(0.62 * RADIUS_M * OMEGA_RADPS)
    assert np.allclose(acc, 0.62**2 * nominal[2])
    st2 = step(st, 0.38, 1.0, TIMESCALE)
    assert st2.s_path_s == pytest.approx(3.62)  # ṡ = 1 − γ


def test_timescale_position_is_continuous_when_gamma_jumps() -> None:
    gammas = [0.0] * 50 + [0.38] * 50 + [0.6] * 50 + [0.0] * 50
    refs = run(TIMESCALE, gammas)
    pos = np.array([r[0] for r in refs])
    jumps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    # Every step moves at most the nominal speed × dt.
    assert jumps.max() <= RADIUS_M * OMEGA_RADPS * DT_S * (1 + 1e-6)
    # The position integrates the scaled velocity: after the γ change, speeds are 62 % and 40 %.
    speeds = np.array([np.linalg.norm(r[1]) for r in refs])
    assert speeds[60] == pytest.approx(0.62 * 0.3)
    assert speeds[120] == pytest.approx(0.40 * 0.3)


def test_timescale_velocity_continuous_with_slew_limit() -> None:
    settings = ReplannerSettings(mode="timescale", gamma_rate_max_per_s=1.0)
    st = ReplannerState()
    speeds = []
    for _ in range(100):
        st = step(st, 0.38, DT_S, settings)
        speeds.append(np.linalg.norm(reference(st, circle, settings)[1]))
    assert np.abs(np.diff(speeds)).max() <= 0.3 * 1.0 * DT_S + 1e-9
    assert st.gamma == pytest.approx(0.38)


def test_paper_mode_is_eq18() -> None:
    st = ReplannerState(s_path_s=4.0, gamma=0.38)
    pos, vel, _ = reference(st, climb, PAPER)
    p0, v0, _ = climb(4.0)
    assert np.allclose(pos[:2], 0.62 * p0[:2]) and pos[2] == pytest.approx(p0[2])
    assert np.allclose(vel[:2], 0.62 * v0[:2]) and vel[2] == pytest.approx(v0[2])
    assert step(st, 0.38, 1.0, PAPER).s_path_s == pytest.approx(5.0)  # path time = clock time


def test_paper_mode_position_jumps_toward_origin() -> None:
    refs = run(PAPER, [0.0] * 50 + [0.38] * 50)
    pos = np.array([r[0] for r in refs])
    jumps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert jumps.max() > 0.1  # the Eq. 18 shrink toward the world origin
    assert np.linalg.norm(pos[60, :2]) < np.linalg.norm(pos[40, :2])


def test_worst_gamma_governs() -> None:
    assert worst_gamma([0.1, 0.38, 0.2]) == pytest.approx(0.38)
    assert worst_gamma([]) == 0.0
    assert worst_gamma([math.nan, 0.2]) == pytest.approx(0.2)
    assert worst_gamma([1.5]) == 1.0
    st = step(ReplannerState(), worst_gamma([0.1, 0.3]), DT_S)
    assert st.gamma == pytest.approx(0.3)


def test_gamma_inputs_clipped_and_nan_held() -> None:
    st = step(ReplannerState(gamma=0.2), math.nan, DT_S)
    assert st.gamma == pytest.approx(0.2)
    assert step(st, -1.0, DT_S).gamma == 0.0
    full = step(st, 2.0, DT_S)
    assert full.gamma == 1.0
    assert step(full, 1.0, 1.0).s_path_s == pytest.approx(full.s_path_s)  # γ = 1 stops the path


def test_validation() -> None:
    with pytest.raises(ValueError):
        ReplannerSettings(mode="shrink")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ReplannerSettings(gamma_rate_max_per_s=0.0)
    with pytest.raises(ValueError):
        ReplannerState(gamma=1.2)
    with pytest.raises(ValueError):
        step(ReplannerState(), 0.0, -0.01)
