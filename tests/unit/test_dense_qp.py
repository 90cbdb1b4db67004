"""The compiled dual active-set solver (ground_station.control.dense_qp): optimality on random QPs."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import osqp
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from ground_station.control import dense_qp

FloatArray = npt.NDArray[np.float64]


def random_qp(seed: int, nb: int, n: int, m: int) -> tuple[FloatArray, ...]:
    rng = np.random.default_rng(seed)
    l_mat = rng.normal(size=(n, n))
    h = l_mat @ l_mat.T + 0.1 * np.eye(n)
    a = rng.normal(size=(m, n))
    q = rng.normal(scale=5.0, size=(nb, n))
    # bounds around a point that is feasible for every block, some one-sided
    x0 = rng.normal(size=(nb, n))
    ax0 = x0 @ a.T
    lo = ax0 - rng.uniform(0.0, 1.0, (nb, m))
    hi = ax0 + rng.uniform(0.0, 1.0, (nb, m))
    lo[rng.random((nb, m)) < 0.3] = -np.inf
    hi[rng.random((nb, m)) < 0.3] = np.inf
    return h, a, q, lo, hi


def assert_kkt(
    h: FloatArray, a: FloatArray, q: FloatArray, lo: FloatArray, hi: FloatArray, x: FloatArray, y: FloatArray
) -> None:
    """Optimality conditions, OSQP's sign convention: H x + q + Aᵀy = 0, y ≥ 0 only at an active upper
    bound, y ≤ 0 only at an active lower bound, lo ≤ A x ≤ hi."""
    ax = x @ a.T
    scale = 1.0 + np.abs(q).max()
    np.testing.assert_allclose(x @ h + q + y @ a, 0.0, atol=1e-9 * scale)
    assert np.all(ax >= lo - 1e-8) and np.all(ax <= hi + 1e-8)
    assert np.all(y[ax < hi - 1e-7] <= 1e-9)
    assert np.all(y[ax > lo + 1e-7] >= -1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_random_qps_meet_the_optimality_conditions_and_match_osqp(seed: int) -> None:
    h, a, q, lo, hi = random_qp(seed, nb=30, n=5, m=12)
    x, y, status, iters = dense_qp.solve(np.linalg.inv(h), a, q, lo, hi)
    assert np.all(status == dense_qp.SOLVED)
    assert iters.max() > 0  # some constraints bind
    assert_kkt(h, a, q, lo, hi, x, y)
    for b in range(3):  # and the same optimum as a tight OSQP solve
        solver = osqp.OSQP()
        solver.setup(
            sp.csc_matrix(np.triu(h)), q[b], sp.csc_matrix(a), lo[b], hi[b],
            verbose=False, eps_abs=1e-11, eps_rel=1e-11, max_iter=500000, polishing=True,
        )
        res = solver.solve(raise_error=False)
        np.testing.assert_allclose(x[b], res.x, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), m=st.integers(1, 14))
def test_property_kkt_holds(seed: int, n: int, m: int) -> None:
    h, a, q, lo, hi = random_qp(seed, nb=4, n=n, m=m)
    x, y, status, _ = dense_qp.solve(np.linalg.inv(h), a, q, lo, hi)
    assert np.all(status == dense_qp.SOLVED)
    assert_kkt(h, a, q, lo, hi, x, y)


def test_unconstrained_optimum_needs_no_iteration() -> None:
    h = np.diag([2.0, 4.0])
    a = np.eye(2)
    q = np.array([[-2.0, -4.0]])  # optimum (1, 1), inside the box
    x, y, status, iters = dense_qp.solve(np.linalg.inv(h), a, q, np.full((1, 2), -5.0), np.full((1, 2), 5.0))
    np.testing.assert_allclose(x, [[1.0, 1.0]])
    assert status[0] == dense_qp.SOLVED and iters[0] == 0 and np.all(y == 0.0)


def test_infeasible_block_is_reported_and_others_still_solved() -> None:
    h = np.eye(2)
    a = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    q = np.zeros((2, 2))
    lo = np.array([[1.0, -np.inf, 1.0], [-1.0, -np.inf, -1.0]])
    hi = np.array([[np.inf, 1.0, np.inf], [1.0, 1.0, 1.0]])  # block 0: x1 ≥ 1, x2 ≥ 1, x1 + x2 ≤ 1
    x, _, status, _ = dense_qp.solve(h, a, q, lo, hi)
    assert status[0] == dense_qp.INFEASIBLE and status[1] == dense_qp.SOLVED
    np.testing.assert_allclose(x[1], 0.0)


def test_iteration_cap_is_reported() -> None:
    h, a, q, lo, hi = random_qp(3, nb=10, n=5, m=12)
    _, _, status, iters = dense_qp.solve(np.linalg.inv(h), a, q, lo, hi, max_iter=1)
    assert np.any(status == dense_qp.MAX_ITER)
    assert np.all(iters[status == dense_qp.MAX_ITER] == 2)  # stopped at the first iteration over the cap
