"""Optimal slot assignment: paper (distance) vs CAPT (squared distance)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground_station.ftcc.assignment import (
    assign_indices,
    assign_slots,
    cost_matrix,
    transfer_min_separation_m,
)

ROBOT_RADIUS_M = 0.2
CAPT_SEPARATION_M = 2.0 * math.sqrt(2.0) * ROBOT_RADIUS_M


def test_costs_disagree_on_hand_case() -> None:
    # A at (0,0), B at (1,0); slots G0 on B, G1 at (2, 0.5).
    starts = np.array([[0.0, 0.0], [1.0, 0.0]])
    goals = np.array([[1.0, 0.0], [2.0, 0.5]])
    d = assign_slots(["A", "B"], starts, goals, "distance")
    q = assign_slots(["A", "B"], starts, goals, "squared_distance")
    # Sum of distances: B stays put, A travels 2.06 m straight through B's position.
    assert dict(d.slot_of) == {"A": 1, "B": 0}
    assert d.total_cost == pytest.approx(math.hypot(2.0, 0.5))
    # Sum of squares: both move 1 m and 1.12 m, one slot each way.
    assert dict(q.slot_of) == {"A": 0, "B": 1}
    assert q.total_cost == pytest.approx(1.0 + 1.25)
    d_idx = [d.slot_of["A"], d.slot_of["B"]]
    q_idx = [q.slot_of["A"], q.slot_of["B"]]
    assert transfer_min_separation_m(starts, goals[d_idx]) < 2 * ROBOT_RADIUS_M  # grazes B
    assert transfer_min_separation_m(starts, goals[q_idx]) == pytest.approx(1.0)


def test_costs_disagree_second_case() -> None:
    # A sits on slot 2: distance leaves it there and sends C diagonally across (3.83 m in total);
    # squared distance moves all three by moderate amounts (7 m² against 9 m²).
    starts = np.array([[1.0, 1.0], [2.0, 3.0], [0.0, 3.0]])
    goals = np.array([[2.0, 1.0], [2.0, 2.0], [1.0, 1.0]])
    di, dc = assign_indices(starts, goals, "distance")
    qi, qc = assign_indices(starts, goals, "squared_distance")
    assert list(di) == [2, 1, 0]
    assert dc == pytest.approx(1.0 + math.sqrt(8.0))
    assert list(qi) == [0, 1, 2]
    assert qc == pytest.approx(7.0)


def test_rectangular_more_slots_than_robots() -> None:
    starts = np.array([[0.0, 0.0], [5.0, 0.0]])
    goals = np.array([[10.0, 0.0], [5.1, 0.0], [-3.0, 0.0], [0.2, 0.1]])
    a = assign_slots(["r1", "r2"], starts, goals, "squared_distance")
    assert dict(a.slot_of) == {"r1": 3, "r2": 1}
    assert a.total_cost == pytest.approx(0.05 + 0.01)


def test_more_robots_than_slots_rejected() -> None:
    with pytest.raises(ValueError):
        assign_indices(np.zeros((3, 2)), np.ones((2, 2)))


def test_bad_inputs() -> None:
    with pytest.raises(ValueError):
        cost_matrix(np.zeros((2, 2)), np.zeros((2, 2)), "manhattan")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        assign_slots(["a", "a"], np.zeros((2, 2)), np.ones((2, 2)))
    with pytest.raises(ValueError):
        assign_slots(["a"], np.array([[math.nan, 0.0]]), np.ones((1, 2)))
    assert assign_slots([], np.zeros((0, 2)), np.ones((2, 2))).slot_of == {}


def _separated_points(rng: np.random.Generator, k: int, box_m: float) -> np.ndarray:
    pts: list[np.ndarray] = []
    while len(pts) < k:
        c = rng.uniform(0.0, box_m, 2)
        if all(np.hypot(*(c - q)) > CAPT_SEPARATION_M for q in pts):
            pts.append(c)
    return np.array(pts)


def _close_approaches(cost: str, cases: list[tuple[np.ndarray, np.ndarray]]) -> tuple[int, float]:
    count, worst = 0, math.inf
    for starts, goals in cases:
        idx, _ = assign_indices(starts, goals, cost)  # type: ignore[arg-type]
        sep = transfer_min_separation_m(starts, goals[idx])
        worst = min(worst, sep)
        count += sep < 2.0 * ROBOT_RADIUS_M
    return count, worst


@pytest.fixture(scope="module")
def random_cases() -> list[tuple[np.ndarray, np.ndarray]]:
    """500 cases, 2–6 robots, 0–2 spare slots, in a 3 m square; starts and goals each > 2√2·R apart."""
    rng = np.random.default_rng(12345)
    cases = []
    for _ in range(500):
        n = int(rng.integers(2, 7))
        m = n + int(rng.integers(0, 3))
        cases.append((_separated_points(rng, n, 3.0), _separated_points(rng, m, 3.0)))
    return cases


def test_capt_squared_distance_transfers_never_collide(random_cases: list) -> None:
    count, worst = _close_approaches("squared_distance", random_cases)
    assert count == 0
    assert worst >= 2.0 * ROBOT_RADIUS_M


def test_paper_distance_transfers_do_collide(random_cases: list) -> None:
    # Same 500 cases: 23 close approaches (< 2R), the closest at 0.04 m.
    count, worst = _close_approaches("distance", random_cases)
    assert count >= 10
    assert worst < 2.0 * ROBOT_RADIUS_M


def test_transfer_separation_basic() -> None:
    # Two robots swapping along a line meet in the middle.
    s = np.array([[0.0, 0.0], [2.0, 0.0]])
    assert transfer_min_separation_m(s, s[::-1]) == pytest.approx(0.0)
    assert transfer_min_separation_m(s, s + 1.0) == pytest.approx(2.0)
    assert transfer_min_separation_m(s[:1], s[:1]) == math.inf
