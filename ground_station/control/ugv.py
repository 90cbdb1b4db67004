"""UGV formation controller: feedback linearisation (paper Eq. 11) + linear MPC (Eqs. 12–13) with OSQP.

Data flow for one tick, for all ``n`` robots at once (see :func:`ugv_control_step`)::

    estimate (x, y, ẋ, ẏ, φ) + reference trajectory z_ref ──► FormationMpc ──► u = (ẍ, ÿ) (m/s²)
        ──► fl_step (dynamic extension ξ) ──► (v, ω) ──► wheels_from_twist (Eqs. 6–7 + scaling) ──► (ω_R, ω_L)

Linearised model (Eq. 10, Remark 1: the same for every robot): z = [x, y, ẋ, ẏ], ẍ = u1, ÿ = u2,
discretised exactly with a zero-order hold at ``dt_s``. The x and y axes are identical, independent
double integrators (Q and R diagonal, box constraints), so the batched QP is block diagonal with
``2 n`` identical 1-D blocks.

Formulation (measured, see :class:`FormationMpc`): **condensed** — only the ``Nc`` free inputs per
robot and axis are decision variables, the predicted states are eliminated. ``P`` and ``A`` are
set up once; each tick only ``q``, ``l`` and ``u`` change.

Arrays: ``n`` robots, ``Np`` = ``MpcSettings.horizon``, ``Nc`` = ``MpcSettings.control_horizon``.
Units are SI (m, s, rad) and given in the names.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import osqp
import scipy.linalg
import scipy.sparse as sp

from ground_station.control import dense_qp, kernels
from ground_station.params import UnicycleParams

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

__all__ = [
    "FlSettings",
    "FlState",
    "FormationMpc",
    "MpcSettings",
    "MpcSolveInfo",
    "UgvControlOutput",
    "double_integrator_zoh",
    "fl_step",
    "twist_from_wheels",
    "ugv_control_step",
    "wheels_from_twist",
]

# Estimates/references beyond this magnitude (m, m/s) are treated like non-finite ones: they can only
# come from a broken estimator, and they would overflow OSQP's arithmetic.
_SANE_LIMIT = 1e6

# OSQP statuses after which the iterate is usable (clipped to the input box).
_USABLE = {
    int(osqp.SolverStatus.OSQP_SOLVED),
    int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
    int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED),
    int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED),
}


# =========================================================================== MPC

SOLVERS = dense_qp.SOLVERS
_SOLVED_VAL = int(osqp.SolverStatus.OSQP_SOLVED)


@dataclass(frozen=True, slots=True)
class MpcSettings:
    """Settings of the formation MPC (paper Eqs. 12–13). Weights apply per prediction step.

    - ``dt_s``: model step (s); also the period at which :meth:`FormationMpc.solve` is called.
    - ``horizon``: prediction horizon Np (steps); the cost covers z(k+1|k) … z(k+Np|k).
    - ``control_horizon``: Nc ≤ Np free inputs u(k|k) … u(k+Nc−1|k); u is held constant after.
    - ``q_pos`` (1/m²), ``q_vel`` (s²/m²): state-error weights Q = diag(q_pos, q_pos, q_vel, q_vel).
    - ``r_acc`` (s⁴/m²): input weight R = r_acc I (> 0), on the Nc free inputs.
    - ``terminal_lqr``: terminal weight on z(k+Np|k) is the unconstrained infinite-horizon LQR
      cost-to-go (discrete Riccati solution) if True, else Q; either is multiplied by ``terminal_scale``.
    - ``u_max_mps2``: box |u1|, |u2| ≤ u_max (m/s²).
    - ``v_max_mps``: box |ẋ|, |ẏ| ≤ v_max on the predicted velocities (m/s).
    - ``eps_abs``, ``eps_rel``, ``max_iter``, ``check_termination``, ``time_limit_s`` (0 = none):
      OSQP settings; ``adaptive_rho`` likewise. The tolerances are essentially absolute on
      purpose: OSQP's relative criterion scales with ‖q‖, which grows with the tracking error, and
      eps_rel = 1e-4 let u drift up to 2e-2 m/s² from the optimum in saturated transients; with the
      defaults the returned u was within 1e-3 m/s² of a 1e-9-tolerance solve in those tests.
    - ``solver``: ``"active_set"`` (default) solves every block exactly with the compiled dual
      active-set method of :mod:`ground_station.control.dense_qp` (the blocks are independent and
      share H and the constraint matrix); ``"osqp"`` solves the batched problem with OSQP (ADMM,
      to the tolerances below), warm-started. ``active_set_max_iter`` caps one block's iterations
      (a block needs about one per active constraint; a block that hits it brakes).
    - ``exact_if_inactive`` (``"osqp"`` only): before calling OSQP, compute the unconstrained minimiser U = −H⁻¹q of
      every block (a few matrix products); if it satisfies every constraint of every block it *is*
      the QP's optimum (strictly convex QP), so it is returned exactly and OSQP is not called.
      OSQP runs, warm-started, whenever a constraint would bind (or an active robot's data is not
      finite). False: OSQP every tick.
    """

    dt_s: float = 0.02
    horizon: int = 15
    control_horizon: int = 5
    q_pos: float = 10.0
    q_vel: float = 1.0
    r_acc: float = 0.1
    terminal_lqr: bool = True
    terminal_scale: float = 1.0
    """Factor on the terminal weight (LQR cost-to-go or Q)."""
    u_max_mps2: float = 1.0
    v_max_mps: float = 0.3
    eps_abs: float = 1e-4
    eps_rel: float = 1e-6
    max_iter: int = 4000
    check_termination: int = 5
    time_limit_s: float = 0.0
    adaptive_rho: bool = True
    """OSQP's adaptive step size (``solver: osqp``)."""
    exact_if_inactive: bool = True
    solver: str = "active_set"
    active_set_max_iter: int = 100
    """Iterations at most of one block's active-set solve (a block that hits it brakes)."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"MpcSettings.{name} {why} (got {getattr(self, name)!r})")

        if not (math.isfinite(self.dt_s) and self.dt_s > 0.0):
            raise bad("dt_s", "must be finite and > 0")
        if self.solver not in SOLVERS:
            raise bad("solver", f"must be one of {', '.join(SOLVERS)}")
        for name in ("horizon", "control_horizon", "max_iter", "active_set_max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise bad(name, "must be an int >= 1")
        if self.control_horizon > self.horizon:
            raise bad("control_horizon", f"must be <= horizon = {self.horizon}")
        if isinstance(self.check_termination, bool) or not isinstance(self.check_termination, int):
            raise bad("check_termination", "must be an int")
        if self.check_termination < 1:
            raise bad("check_termination", "must be >= 1")
        for name in ("q_pos", "q_vel", "terminal_scale", "time_limit_s", "eps_abs", "eps_rel"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise bad(name, "must be finite and >= 0")
        if self.q_pos == 0.0 and self.q_vel == 0.0:
            raise bad("q_pos", "and q_vel must not both be 0")
        for name in ("r_acc", "u_max_mps2", "v_max_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise bad(name, "must be finite and > 0")
        if self.eps_abs == 0.0 and self.eps_rel == 0.0:
            raise bad("eps_abs", "and eps_rel must not both be 0")


@dataclass(frozen=True, slots=True, eq=False)
class MpcSolveInfo:
    """Outcome of the last :meth:`FormationMpc.solve`.

    ``status`` is OSQP's status string (``"solved"``, ``"maximum iterations reached"``, …), or
    ``"no active robot"``; ``ok`` is False when the QP result was unusable and every active robot got
    the braking input. ``braking`` ``(n,)`` marks robots whose returned input is the braking input
    (failed solve, non-finite iterate, or non-finite estimate/reference). ``solve_time_s`` is OSQP's
    run time (set-up included when the problem was rebuilt), ``iterations`` its ADMM iteration count.
    """

    status: str
    status_val: int
    ok: bool
    iterations: int
    solve_time_s: float
    braking: BoolArray = field(repr=False)
    exact: bool = False  # the unconstrained optimum was feasible: returned exactly, OSQP not called


def double_integrator_zoh(dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretisation of one axis p̈ = u: ``(A (2, 2), B (2, 1))`` for state [p, ṗ]."""
    a = np.array([[1.0, dt_s], [0.0, 1.0]])
    b = np.array([[0.5 * dt_s * dt_s], [dt_s]])
    return a, b


class FormationMpc:
    """Batched condensed MPC for up to ``n_max`` robots: one solve for all of them per tick.

    Solvers (``settings.solver``): ``"active_set"`` (default) solves the 2n independent blocks
    below exactly, in one compiled call (:func:`ground_station.control.kernels.formation_tick`, the
    dual active-set method of :mod:`ground_station.control.dense_qp`); ``"osqp"`` solves the batched
    problem with OSQP, warm-started (what the rest of this docstring's OSQP notes are about).

    Per robot and axis (state s = [p, ṗ], input a = p̈), the prediction over the horizon is
    S = Φ s0 + Γ U with U the Nc free inputs (held after Nc). The QP per 1-D block is

        min_U ½ Uᵀ H U + qᵀ U,   H = Γᵀ Q̄ Γ + R̄,   q = Γᵀ Q̄ (Φ s0 − S_ref)
        s.t. −u_max ≤ U ≤ u_max,  v_lo − ṗ0 ≤ dt · C U ≤ v_hi − ṗ0   (C counts applied inputs)

    and the batched problem is ``kron(I_2n, ·)`` of it: ``P`` and ``A`` are built once, each tick
    updates ``q``, ``l``, ``u`` and solves warm-started from the previous solution.

    Velocity bounds: the bound at step i is relaxed to what is reachable from ṗ0 with |a| ≤ u_max,
    i.e. v_hi,i = max(v_max, ṗ0 − i·u_max·dt) and v_lo,i = min(−v_max, ṗ0 + i·u_max·dt), so a robot that
    is already faster than v_max (e.g. pushed, or v_max lowered) gets a feasible QP that brakes it
    at full deceleration instead of an infeasible one.

    Formulation choice — condensed, measured with OSQP 1.1.3 (2-vCPU VM, loaded; defaults Np = 15,
    Nc = 5; 300 warm-started ticks of a double-integrator plant tracking circles from random
    starts; median time per ``solve`` call, Python included):

        n robots             2         6        100
        condensed          0.42 ms   0.52 ms    3.6 ms   (36–57 ADMM iterations per tick)
        sparse (x, u vars) 1.2 ms    3.0 ms     173 ms   (175–620 iterations)
        rebuilt each tick  1.4 ms    1.8 ms     32 ms
        n separate solvers 0.77 ms   2.3 ms     42 ms

    The condensed QP has 2·Nc variables and Nc + Np constraints per robot and axis, and warm starts
    well; the sparse one was also slower with eps_rel = 1e-4 (n = 100: 39 ms vs 3.5 ms).

    Inactive robots are left out of the QP (a new OSQP problem is set up, warm-started, only when
    the active set changes), so they cost nothing per tick.

    ``rebuild_each_tick=True`` (or :meth:`build_naive`) sets up a new OSQP problem at every solve,
    without warm start — the naive baseline for benchmarks.
    """

    def __init__(self, settings: MpcSettings, n_max: int, *, rebuild_each_tick: bool = False) -> None:
        if isinstance(n_max, bool) or not isinstance(n_max, int) or n_max < 1:
            raise ValueError(f"n_max must be an int >= 1 (got {n_max!r})")
        self.settings: MpcSettings = settings
        self.n_max: int = n_max
        self.rebuild_each_tick: bool = rebuild_each_tick
        s = settings
        np_, nc, dt = s.horizon, s.control_horizon, s.dt_s
        a1, b1 = double_integrator_zoh(dt)

        # Free response Φ (2Np, 2) and forced response Γ (2Np, Nc), state order [p1, v1, p2, v2, …].
        phi = np.zeros((2 * np_, 2))
        gam_full = np.zeros((2 * np_, np_))
        ak = np.eye(2)
        for i in range(np_):
            ak = a1 @ ak  # A^(i+1)
            phi[2 * i : 2 * i + 2] = ak
            for j in range(i + 1):  # u_j acts on s_{i+1} through A^(i−j) B
                k = i - j
                gam_full[2 * i, j] = (k + 0.5) * dt * dt
                gam_full[2 * i + 1, j] = dt
        hold = np.zeros((np_, nc))  # maps the Nc free inputs onto Np applied inputs
        hold[np.arange(np_), np.minimum(np.arange(np_), nc - 1)] = 1.0
        gam = gam_full @ hold

        q1 = np.diag([s.q_pos, s.q_vel])
        r1 = np.array([[s.r_acc]])
        qn = scipy.linalg.solve_discrete_are(a1, b1, q1, r1) if s.terminal_lqr else q1.copy()
        qn = s.terminal_scale * qn
        qbar = np.kron(np.eye(np_), q1)
        qbar[-2:, -2:] = qn
        h = gam.T @ qbar @ gam + s.r_acc * np.eye(nc)
        h = 0.5 * (h + h.T)

        self._phi: FloatArray = phi
        self._gam: FloatArray = gam
        self._qbar_gam: FloatArray = qbar @ gam  # (2Np, Nc): q = (Φ s0 − S_ref) @ (Q̄ Γ)
        self._hess: FloatArray = h
        # Velocity rows in units of "summed inputs" (integers) for conditioning: v_i − v0 = dt · C U.
        self._count: FloatArray = hold.cumsum(axis=0)  # (Np, Nc)

        self._ncon_block = nc + np_  # Nc input rows, Np velocity rows
        a_dense = np.ascontiguousarray(np.vstack([np.eye(nc), self._count]))
        self._a_block = sp.csc_matrix(a_dense)
        hinv = np.linalg.inv(h)
        self._hinv: FloatArray = np.ascontiguousarray(0.5 * (hinv + hinv.T))
        self._rows = dense_qp.dense_rows(self._hinv, a_dense)  # A, A H⁻¹ (padded-sparse) and A H⁻¹ Aᵀ
        # U_free = q @ (−H⁻¹) (H symmetric)
        self._neg_hinv: FloatArray = -self._hinv
        # q of both axes of a robot straight from its z0 (4,) and flattened reference (4·Np,):
        # q = z0 @ M + ref @ N, (2·Nc,) = [x block, y block]; the same numbers as the block layout below.
        qg = self._qbar_gam  # (2Np, Nc): rows p1, v1, p2, v2, …
        phi_qg = phi.T @ qg  # (2, Nc): rows for p0 and v0
        m_map = np.zeros((4, 2 * nc))
        n_map = np.zeros((4 * np_, 2 * nc))
        for axis in range(2):
            cols = slice(axis * nc, (axis + 1) * nc)
            m_map[axis, cols] = phi_qg[0]
            m_map[axis + 2, cols] = phi_qg[1]
            n_map[axis::4, cols] = -qg[0::2]
            n_map[axis + 2 :: 4, cols] = -qg[1::2]
        self._q_from_z: FloatArray = m_map
        self._q_from_ref: FloatArray = n_map
        self._count_t: FloatArray = np.ascontiguousarray(self._count.T)  # (Nc, Np)
        self._osqp_iterate_stale = False  # True after ticks answered without OSQP: re-warm-start it
        self.exact_solves: int = 0  # ticks whose optimum was the unconstrained one (no OSQP call)
        self._h_triu = sp.csc_matrix(np.triu(h))
        self._mats: dict[int, tuple[sp.csc_matrix, sp.csc_matrix]] = {}
        self._osqp_settings: dict[str, Any] = {
            "verbose": False,
            "warm_starting": not rebuild_each_tick,
            "polishing": False,
            "eps_abs": s.eps_abs,
            "eps_rel": s.eps_rel,
            "max_iter": s.max_iter,
            "check_termination": s.check_termination,
            "adaptive_rho": s.adaptive_rho,
        }
        if s.time_limit_s > 0.0:  # OSQP rejects 0; its default is "no limit"
            self._osqp_settings["time_limit"] = s.time_limit_s
        # Last primal/dual iterate per robot, to warm-start a problem rebuilt for a new active set.
        self._x_store: FloatArray = np.zeros((n_max, 2 * nc))
        self._y_store: FloatArray = np.zeros((n_max, 2 * self._ncon_block))
        self._solver: osqp.OSQP | None = None
        self._robots: IntArray = np.arange(n_max)  # robots in the current OSQP problem
        self._all_robots: IntArray = np.arange(n_max)
        self._use_active_set = s.solver == "active_set" and not rebuild_each_tick
        # kernels.formation_tick's arguments that never change: the QP's maps and rows, the limits
        self._tick_consts = (
            self._q_from_z, self._q_from_ref, self._hinv, *self._rows,
            float(s.u_max_mps2), float(s.v_max_mps), float(s.dt_s), _SANE_LIMIT, int(s.active_set_max_iter),
        )  # fmt: skip
        self._tick_scratch = (np.empty(n_max, dtype=np.int64), np.empty(n_max, dtype=np.int64))  # status, iterations
        self.setups: int = 0
        if self._use_active_set:  # compile (or load from numba's cache) now, never inside the loop
            self._solve_active_set(np.zeros((1, 4)), np.zeros((1, np_, 4)), np.ones(1, dtype=bool))
        elif not rebuild_each_tick:
            l0, u0 = self._bounds(np.zeros(2 * n_max))
            self._solver = self._new_solver(n_max, np.zeros(2 * n_max * nc), l0, u0)
            self.setups = 1
        self.last_inputs: FloatArray = np.zeros((n_max, nc, 2))
        self.last_info: MpcSolveInfo = MpcSolveInfo("not solved", 0, True, 0, 0.0, np.zeros(n_max, bool))

    @classmethod
    def build_naive(cls, settings: MpcSettings, n_max: int) -> FormationMpc:
        """Same controller, but a fresh OSQP problem is set up at every solve (no warm start)."""
        return cls(settings, n_max, rebuild_each_tick=True)

    @property
    def robots_in_problem(self) -> IntArray:
        """Indices of the robots whose blocks are in the current OSQP problem (the last active set)."""
        return self._robots.copy()

    # ------------------------------------------------------------------ internals

    def _solve_active_set(self, z: FloatArray, ref: FloatArray, act: BoolArray) -> FloatArray:
        """:meth:`solve` with the exact active-set method: one compiled call for the whole team."""
        m = z.shape[0]
        zc = np.ascontiguousarray(z)
        ref_flat = np.ascontiguousarray(ref.reshape(m, -1))
        u_seq = np.empty((self.n_max, self.settings.control_horizon, 2))
        braking = np.empty(m, dtype=bool)
        status, iters = self._tick_scratch  # per robot, overwritten (the kernel's first m entries)
        t0 = time.perf_counter()
        total, n_act, n_brake, n_failed, worst = kernels.formation_tick(
            zc, ref_flat, np.ascontiguousarray(act), *self._tick_consts, u_seq, braking, status, iters,
        )  # fmt: skip
        run_time = time.perf_counter() - t0
        if n_brake:
            u_seq[np.flatnonzero(braking)] = self.braking_input(z[braking])[:, None, :]
        if not n_act:
            info = MpcSolveInfo("no active robot", 0, True, 0, 0.0, braking)
        else:
            ok = n_failed < n_act
            text = "solved"
            if n_failed:
                text = f"{dense_qp.STATUS_TEXT[worst]} ({n_failed} of {n_act} robots braking)"
            exact = total == 0  # every block's unconstrained optimum was feasible
            self.exact_solves += int(exact)
            info = MpcSolveInfo(text, _SOLVED_VAL if ok else -1, ok, total, run_time, braking, exact)
        self.last_inputs = u_seq
        self.last_info = info
        out: FloatArray = u_seq[:m, 0, :].copy()
        return out

    def _matrices(self, k: int) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """``(P, A)`` of the batched problem for ``k`` robots (cached)."""
        if k not in self._mats:
            eye = sp.eye(2 * k, format="csc")
            self._mats[k] = (
                sp.kron(eye, self._h_triu, format="csc"),
                sp.kron(eye, self._a_block, format="csc"),
            )
        return self._mats[k]

    def _new_solver(self, k: int, q: FloatArray, l: FloatArray, u: FloatArray) -> osqp.OSQP:
        p_mat, a_mat = self._matrices(k)
        solver = osqp.OSQP()
        solver.setup(p_mat, q, a_mat, l, u, **self._osqp_settings)
        return solver

    def _bounds(self, v0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Constraint bounds ``(l, u)`` (2k·(Nc+Np),) for initial velocities ``v0`` (2k,) (m/s)."""
        s = self.settings
        lo = np.empty((v0.shape[0], self._ncon_block))
        hi = np.empty_like(lo)
        umax, vmax, dt = float(s.u_max_mps2), float(s.v_max_mps), float(s.dt_s)
        kernels.block_bounds(np.ascontiguousarray(v0, dtype=np.float64), umax, vmax, dt, s.control_horizon, lo, hi)
        return lo.ravel(), hi.ravel()

    def _run_osqp(self, robots: IntArray, q: FloatArray, l: FloatArray, u: FloatArray) -> Any:
        """Update (or set up, if the active set changed) and solve; returns OSQP's result object."""
        k = robots.shape[0]
        if self.rebuild_each_tick:
            self.setups += 1
            return self._new_solver(k, q, l, u).solve(raise_error=False)
        if self._solver is not None and np.array_equal(robots, self._robots):
            self._solver.update(q=q, l=l, u=u)
        else:
            self._solver = None
            solver = self._new_solver(k, q, l, u)
            self.setups += 1
            xw, yw = self._x_store[robots].ravel(), self._y_store[robots].ravel()
            if np.any(xw) or np.any(yw):
                solver.warm_start(x=xw, y=yw)
            self._solver = solver
            self._robots = robots
        return self._solver.solve(raise_error=False)

    def _solve_unconstrained(self, z: FloatArray, ref: FloatArray, act: BoolArray) -> FloatArray | None:
        """The answer of :meth:`solve` when it can be had without OSQP, else None.

        When every active robot's data is finite and sane, U = −H⁻¹q for every block; if that
        satisfies every constraint (|u| ≤ u_max, predicted |v| ≤ v_max, which implies the relaxed
        velocity bounds) it is the optimum of the strictly convex QP, returned exactly. A few
        matrix products for all robots; the naive baseline (``rebuild_each_tick``) never takes it.
        """
        s = self.settings
        if self.rebuild_each_tick or not s.exact_if_inactive:
            return None
        m = z.shape[0]
        all_active = bool(act.all())
        robots = self._all_robots[:m] if all_active else np.flatnonzero(act)
        k = robots.shape[0]
        if k == 0:
            return None
        zk = z if all_active else z[robots]
        rk = (ref if all_active else ref[robots]).reshape(k, -1)
        with np.errstate(invalid="ignore"):  # NaN compares False: not finite, not sane
            if not (np.abs(zk).max() <= _SANE_LIMIT and np.abs(rk).max() <= _SANE_LIMIT):
                return None
        q = (zk @ self._q_from_z + rk @ self._q_from_ref).reshape(2 * k, -1)  # blocks 2j + axis
        u = q @ self._neg_hinv  # (2k, Nc)
        if not np.abs(u).max() <= s.u_max_mps2:
            return None
        v_pred = zk[:, 2:4].reshape(2 * k, 1) + s.dt_s * (u @ self._count_t)  # (2k, Np)
        if not np.abs(v_pred).max() <= s.v_max_mps:
            return None
        nc = s.control_horizon
        x = u.reshape(k, 2, nc)
        u_seq = np.zeros((self.n_max, nc, 2))
        u_seq[robots] = x.transpose(0, 2, 1)
        self._x_store[robots] = u.reshape(k, -1)
        self._y_store[robots] = 0.0  # no constraint active: zero multipliers (OSQP's warm start if needed next)
        self._osqp_iterate_stale = True
        self.exact_solves += 1
        self.last_inputs = u_seq
        self.last_info = MpcSolveInfo("solved", 1, True, 0, 0.0, np.zeros(m, bool), exact=True)
        out: FloatArray = u_seq[:m, 0, :].copy()
        return out

    # ------------------------------------------------------------------ API

    def predict(self, z0: npt.ArrayLike, inputs: npt.ArrayLike) -> FloatArray:
        """Predicted states ``(m, Np, 4)`` from ``z0`` ``(m, 4)`` under ``inputs`` ``(m, Nc, 2)`` (m/s²)."""
        z = np.asarray(z0, dtype=np.float64)
        uu = np.asarray(inputs, dtype=np.float64)
        m = z.shape[0]
        np_ = self.settings.horizon
        out = np.empty((m, np_, 4))
        for axis in range(2):
            s0 = z[:, [axis, axis + 2]]  # (m, 2)
            traj = s0 @ self._phi.T + uu[:, :, axis] @ self._gam.T  # (m, 2Np)
            out[:, :, axis] = traj[:, 0::2]
            out[:, :, axis + 2] = traj[:, 1::2]
        return out

    def braking_input(self, z0: npt.ArrayLike) -> FloatArray:
        """Safe input ``(m, 2)`` (m/s²) that brakes each robot to rest: clip(−ż/dt, ±u_max)."""
        z = np.asarray(z0, dtype=np.float64)
        vel = np.where(np.isfinite(z[:, 2:4]), z[:, 2:4], 0.0)
        umax = self.settings.u_max_mps2
        out: FloatArray = np.clip(-vel / self.settings.dt_s, -umax, umax)
        return out

    def solve(self, z0: npt.ArrayLike, z_ref: npt.ArrayLike, active: npt.ArrayLike | None = None) -> FloatArray:
        """First optimal input u(k|k) per robot, ``(m, 2)`` [ẍ, ÿ] (m/s²), for ``m ≤ n_max`` robots.

        - ``z0`` ``(m, 4)``: current [x, y, ẋ, ẏ] (m, m/s) — use the velocity estimate.
        - ``z_ref`` ``(m, Np, 4)``: reference [x, y, ẋ, ẏ] at k+1 … k+Np.
        - ``active`` ``(m,)`` bool (default all): inactive robots get u = 0 and are not in the QP.

        The OSQP problem holds the blocks of the active robots only. It is set up in the
        constructor for all ``n_max`` robots and set up again (warm-started from the previous
        iterate of the robots that stay) only when the active set changes — i.e. when a robot
        leaves or rejoins the formation. Robots beyond ``m`` count as inactive.

        Never returns NaN: a failed or infeasible solve returns :meth:`braking_input` for the active
        robots; a solve stopped by the iteration/time limit returns the last iterate clipped to the
        input box. An active robot with a non-finite (or absurd, > 1e6) estimate or reference keeps
        its block (with zero cost) and gets the braking input. :attr:`last_info` reports which happened;
        :attr:`last_inputs` holds the ``(n_max, Nc, 2)`` input sequences actually returned.
        """
        s = self.settings
        nc, np_ = s.control_horizon, s.horizon
        z = np.asarray(z0, dtype=np.float64)
        ref = np.asarray(z_ref, dtype=np.float64)
        m = z.shape[0] if z.ndim == 2 else -1
        if z.shape != (m, 4) or m > self.n_max or m < 0:
            raise ValueError(f"z0 must have shape (m <= {self.n_max}, 4), got {z.shape}")
        if ref.shape != (m, np_, 4):
            raise ValueError(f"z_ref must have shape ({m}, {np_}, 4), got {ref.shape}")
        act = np.ones(m, dtype=bool) if active is None else np.asarray(active, dtype=bool).reshape(-1)
        if act.shape != (m,):
            raise ValueError(f"active must have shape ({m},), got {act.shape}")
        if self._use_active_set:
            return self._solve_active_set(z, ref, act)
        fast = self._solve_unconstrained(z, ref, act)
        if fast is not None:
            return fast
        with np.errstate(invalid="ignore"):  # NaN compares False: not finite, not sane
            finite = np.all(np.abs(z) <= _SANE_LIMIT, axis=1) & np.all(np.abs(ref) <= _SANE_LIMIT, axis=(1, 2))

        robots = np.flatnonzero(act)
        k = robots.shape[0]
        braking = act & ~finite
        u_seq = np.zeros((self.n_max, nc, 2))
        if k == 0:
            info = MpcSolveInfo("no active robot", 0, True, 0, 0.0, braking.copy())
        else:
            good = finite[robots]  # blocks of non-finite robots: at rest on their reference, U* = 0
            zk = np.where(good[:, None], z[robots], 0.0)
            rk = np.where(good[:, None, None], ref[robots], 0.0)
            # Blocks b = 2·j + axis; q from the same two maps as the unconstrained shortcut.
            with np.errstate(over="ignore", invalid="ignore"):
                q_blocks = (zk @ self._q_from_z + rk.reshape(k, -1) @ self._q_from_ref).reshape(2 * k, nc)
                lo, hi = self._bounds(zk[:, 2:4].reshape(2 * k))
            # belt and braces: anything that still overflowed is handled like a non-finite estimate
            lo2, hi2 = lo.reshape(k, -1), hi.reshape(k, -1)
            over = ~(
                np.all(np.isfinite(q_blocks.reshape(k, -1)), axis=1)
                & np.all(np.isfinite(lo2), axis=1)
                & np.all(np.isfinite(hi2), axis=1)
            )
            if np.any(over):
                q_blocks.reshape(k, -1)[over] = 0.0
                rest_lo, rest_hi = self._bounds(np.zeros(2))
                lo2[over] = rest_lo
                hi2[over] = rest_hi
                braking[robots[over]] = True
            try:
                if self._osqp_iterate_stale and self._solver is not None and np.array_equal(robots, self._robots):
                    self._solver.warm_start(x=self._x_store[robots].ravel(), y=self._y_store[robots].ravel())
                self._osqp_iterate_stale = False
                res = self._run_osqp(robots, q_blocks.ravel(), lo, hi)
                status, status_val = str(res.info.status), int(res.info.status_val)
                iters, run_time = int(res.info.iter), float(res.info.run_time)
                ok = status_val in _USABLE and res.x is not None and res.y is not None
            except (osqp.OSQPException, ValueError, RuntimeError) as exc:  # never let the loop die here
                status, status_val, iters, run_time, ok = f"osqp error: {exc!r}", -1, 0, 0.0, False
                self._solver = None  # set up afresh next tick
            nonfinite = np.zeros(k, dtype=bool)
            if ok:
                x = np.array(res.x, dtype=np.float64).reshape(k, 2, nc)  # (robot, axis, step)
                nonfinite = ~np.all(np.isfinite(x), axis=(1, 2))
                x = np.clip(np.where(np.isfinite(x), x, 0.0), -s.u_max_mps2, s.u_max_mps2)
                u_seq[robots] = np.transpose(x, (0, 2, 1))
                y = np.array(res.y, dtype=np.float64).reshape(k, -1)
                keep = ~nonfinite & np.all(np.isfinite(y), axis=1)
                self._x_store[robots[keep]] = x.reshape(k, -1)[keep]
                self._y_store[robots[keep]] = y[keep]
            else:
                nonfinite[:] = True
            if np.any(nonfinite):
                # never warm-start from a poisoned or failed iterate
                self._x_store[robots[nonfinite]] = 0.0
                self._y_store[robots[nonfinite]] = 0.0
                if self._solver is not None and not self.rebuild_each_tick:
                    self._solver.warm_start(x=self._x_store[robots].ravel(), y=self._y_store[robots].ravel())
            braking[robots[nonfinite]] = True
            info = MpcSolveInfo(status, status_val, ok, iters, run_time, braking.copy())
        if np.any(braking):
            u_seq[np.flatnonzero(braking)] = self.braking_input(z[braking])[:, None, :]
        self.last_inputs = u_seq
        self.last_info = info
        out: FloatArray = u_seq[:m, 0, :].copy()
        return out


# =========================================================================== feedback linearisation


@dataclass(frozen=True, slots=True, eq=False)
class FlState:
    """Dynamic-extension state of all robots: ``xi_mps`` ``(n,)`` — the commanded forward speed ξ (m/s)."""

    xi_mps: FloatArray

    @classmethod
    def zeros(cls, n: int) -> FlState:
        """All robots at rest."""
        return cls(np.zeros(n))


@dataclass(frozen=True, slots=True)
class FlSettings:
    """Options of :func:`fl_step` used by :func:`ugv_control_step`.

    ``v_max_mps`` None → each robot's ``UnicycleParams.v_max_mps``; ``omega_max_radps`` None → no cap
    (the wheel scaling limits ω anyway).
    """

    xi_min_mps: float = 0.05
    v_max_mps: float | None = None
    allow_reverse: bool = True
    omega_max_radps: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.xi_min_mps) and self.xi_min_mps > 0.0):
            raise ValueError(f"FlSettings.xi_min_mps must be finite and > 0 (got {self.xi_min_mps!r})")
        if self.v_max_mps is not None and not (math.isfinite(self.v_max_mps) and self.v_max_mps > 0.0):
            raise ValueError(f"FlSettings.v_max_mps must be finite and > 0 (got {self.v_max_mps!r})")
        if self.omega_max_radps is not None and not (
            math.isfinite(self.omega_max_radps) and self.omega_max_radps > 0.0
        ):
            raise ValueError(f"FlSettings.omega_max_radps must be finite and > 0 (got {self.omega_max_radps!r})")


def fl_step(
    state: FlState,
    heading_rad: npt.ArrayLike,
    u: npt.ArrayLike,
    dt_s: float,
    xi_min_mps: float,
    v_max: npt.ArrayLike,
    *,
    allow_reverse: bool = True,
    omega_max_radps: float | None = None,
) -> tuple[FloatArray, FloatArray, FlState]:
    """Dynamic compensator (paper Eq. 11) for all robots: ``(v_mps (n,), omega_radps (n,), new_state)``.

    Inputs: ``heading_rad`` ``(n,)``, ``u`` ``(n, 2)`` = desired [ẍ, ÿ] (m/s²), ``dt_s`` the control
    period, ``v_max`` scalar or ``(n,)`` (m/s) bound on |ξ|.

    With a_∥ = u1 cos φ + u2 sin φ and a_⊥ = u2 cos φ − u1 sin φ, ξ is integrated explicitly
    (ξ⁺ = clip(ξ + a_∥ dt, ±v_max)) and the command for the coming period is v = ξ⁺,
    ω = a_⊥ / ξ⁺; to first order in dt the velocity vector then changes by exactly u·dt.

    Singularity rule (|ξ⁺| < ξ_min, including the start from rest): v = ξ⁺ is left free — it may
    reach 0, so the robot can stop — but the division uses ±ξ_min instead of ξ⁺, signed by the
    direction of motion (sign of ξ⁺; of a_∥ if ξ⁺ = 0; + if both are 0). So a robot at rest turns in
    place toward the commanded acceleration at rate |u| sin(e)/ξ_min (e = angle from its heading,
    or from its rear when reversing) while ξ builds up along its axis, and u = 0 gives v → 0, ω = 0.
    ``allow_reverse=False`` keeps ξ ≥ 0: an acceleration pointing behind the robot (|e| > 90°)
    turns it in place at the full rate |u|/ξ_min, in the shorter direction.

    Non-finite heading, u or ξ for a robot gives v = ω = 0 and resets its ξ to 0. Optionally
    |ω| ≤ ``omega_max_radps``. Outputs are always finite.
    """
    xi = np.ascontiguousarray(state.xi_mps, dtype=np.float64).reshape(-1)
    phi = np.ascontiguousarray(heading_rad, dtype=np.float64).reshape(-1)
    uu = np.ascontiguousarray(u, dtype=np.float64).reshape(-1, 2)
    n = xi.shape[0]
    if phi.shape != (n,) or uu.shape != (n, 2):
        raise ValueError(f"expected heading (n,) and u (n, 2) with n = {n}, got {phi.shape}, {uu.shape}")
    vmax = np.ascontiguousarray(np.broadcast_to(np.asarray(v_max, dtype=np.float64), (n,)))
    v, omega = np.empty(n), np.empty(n)
    om_cap = math.inf if omega_max_radps is None else float(omega_max_radps)
    kernels.fl_batch(xi, phi, uu, float(dt_s), float(xi_min_mps), vmax, bool(allow_reverse), om_cap, v, omega)
    return v, omega, FlState(v.copy())


_DEFAULT_FL = FlSettings()


# =========================================================================== wheels


def _param_arrays(
    params: UnicycleParams | Sequence[UnicycleParams], n: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    plist = [params] * n if isinstance(params, UnicycleParams) else list(params)
    if len(plist) != n:
        raise ValueError(f"got {len(plist)} parameter sets for {n} robots")
    r = np.array([p.wheel_radius_m for p in plist], dtype=np.float64)
    h = np.array([p.half_track_m for p in plist], dtype=np.float64)
    wmax = np.array([p.wheel_speed_max_radps for p in plist], dtype=np.float64)
    return r, h, wmax


_TickParams = tuple[FloatArray, FloatArray, FloatArray, FloatArray]
_PARAM_CACHE: dict[int, tuple[object, int, _TickParams]] = {}


def _param_arrays_cached(params: UnicycleParams | Sequence[UnicycleParams], n: int) -> _TickParams:
    """:func:`_param_arrays` and the wheels' speed limit r · ω_max (m/s) of each robot; kept for
    immutable ``params`` (one set or a tuple: the runner's, every tick)."""
    if not isinstance(params, (tuple, UnicycleParams)):
        r, h, wmax = _param_arrays(params, n)
        return r, h, wmax, r * wmax
    hit = _PARAM_CACHE.get(id(params))
    if hit is not None and hit[0] is params and hit[1] == n:
        return hit[2]
    r, h, wmax = _param_arrays(params, n)
    arrays = (r, h, wmax, r * wmax)  # not marked read-only: numba would compile another variant
    if len(_PARAM_CACHE) >= 32:
        _PARAM_CACHE.clear()
    _PARAM_CACHE[id(params)] = (params, n, arrays)  # the entry holds params: its id is not reused
    return arrays


def wheels_from_twist(
    v_mps: npt.ArrayLike, omega_radps: npt.ArrayLike, params: UnicycleParams | Sequence[UnicycleParams]
) -> tuple[FloatArray, FloatArray]:
    """Wheel setpoints ``(right_radps (n,), left_radps (n,))`` from the body twist (paper Eqs. 6–7).

    ω_R = (v + h ω)/r, ω_L = (v − h ω)/r; if the larger |wheel| exceeds ``wheel_speed_max_radps`` both
    v and ω are divided by the same factor, so the largest wheel is exactly at the limit and the
    curvature ω/v is kept. Non-finite v or ω → 0. Scalars give ``(1,)`` arrays.
    """
    v = np.atleast_1d(np.asarray(v_mps, dtype=np.float64)).reshape(-1)
    om = np.atleast_1d(np.asarray(omega_radps, dtype=np.float64)).reshape(-1)
    v, om = np.broadcast_arrays(v, om)
    r, h, wmax = _param_arrays(params, v.shape[0])
    return _wheels(v, om, r, h, wmax)


def _wheels(
    v: FloatArray, om: FloatArray, r: FloatArray, h: FloatArray, wmax: FloatArray, eff: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    n = v.shape[0]
    e = np.ones((n, 2)) if eff is None else np.ascontiguousarray(eff, dtype=np.float64)
    wr, wl = np.empty(n), np.empty(n)
    c = np.ascontiguousarray
    kernels.wheels_batch(c(v, dtype=np.float64), c(om, dtype=np.float64), c(r), c(h), c(wmax), e, wr, wl)
    return wr, wl


def twist_from_wheels(
    right_radps: npt.ArrayLike, left_radps: npt.ArrayLike, params: UnicycleParams | Sequence[UnicycleParams]
) -> tuple[FloatArray, FloatArray]:
    """Inverse of Eqs. 6–7: ``(v_mps (n,), omega_radps (n,))`` from wheel speeds (rad/s)."""
    wr = np.atleast_1d(np.asarray(right_radps, dtype=np.float64)).reshape(-1)
    wl = np.atleast_1d(np.asarray(left_radps, dtype=np.float64)).reshape(-1)
    r, h, _ = _param_arrays(params, wr.shape[0])
    v: FloatArray = r * (wr + wl) * 0.5
    om: FloatArray = r * (wr - wl) / (2.0 * h)
    return v, om


# =========================================================================== one tick


class UgvControlOutput(NamedTuple):
    """Result of :func:`ugv_control_step` for ``n`` robots."""

    wheels_radps: FloatArray  # (n, 2) [right, left] setpoints, within ±wheel_speed_max
    twist: FloatArray  # (n, 2) [v_mps, omega_radps] after wheel scaling
    u_mps2: FloatArray  # (n, 2) MPC output [ẍ, ÿ]
    fl_state: FlState  # ξ after the tick (= commanded v, anti-windup through the wheel scaling)
    info: MpcSolveInfo


def ugv_control_step(
    mpc: FormationMpc,
    fl_state: FlState,
    pos_m: npt.ArrayLike,
    vel_mps: npt.ArrayLike,
    heading_rad: npt.ArrayLike,
    z_ref: npt.ArrayLike,
    params: UnicycleParams | Sequence[UnicycleParams],
    active: npt.ArrayLike | None = None,
    fl: FlSettings | None = None,
    u_filter: Callable[[FloatArray], FloatArray] | None = None,
    effectiveness: npt.ArrayLike | None = None,
) -> UgvControlOutput:
    """One control tick for ``n`` robots: estimate + references → MPC → FL → wheel setpoints.

    ``u_filter``, if given, maps the MPC's accelerations ``(n, 2)`` to the ones FL receives (the
    CBF safety filter of :mod:`ground_station.ftcc.collision` plugs in here). ``effectiveness``
    ``(n, 2)`` [right, left] ∈ (0, 1] (default all 1): the known 1 − γ of each wheel; each wheel's
    setpoint is divided by it (then scaled to the limit), and the returned twist is the one the
    wheels achieve.

    - ``pos_m`` ``(n, 2)`` [x, y], ``vel_mps`` ``(n, 2)`` [ẋ, ẏ] (estimates, e.g. mocap finite
      differences), ``heading_rad`` ``(n,)``.
    - ``z_ref`` ``(n, Np, 4)`` reference [x, y, ẋ, ẏ] at k+1 … k+Np (Np = ``mpc.settings.horizon``).
    - ``params``: the controller's model of the robots (one for all, or ``n``).
    - ``active`` ``(n,)`` bool (default all): inactive robots get zero wheels and ξ = 0.

    No state is kept here except the MPC solver's warm start inside ``mpc``. The FL period is
    ``mpc.settings.dt_s``. The returned ξ equals the commanded v after wheel scaling, so the
    dynamic extension does not wind up while the wheels saturate. A robot whose MPC input was the
    braking fallback (``info.braking``) still goes through FL and wheel scaling.
    """
    fls = fl if fl is not None else _DEFAULT_FL
    pos = np.asarray(pos_m, dtype=np.float64).reshape(-1, 2)
    vel = np.asarray(vel_mps, dtype=np.float64).reshape(-1, 2)
    phi = np.asarray(heading_rad, dtype=np.float64).reshape(-1)
    n = pos.shape[0]
    if vel.shape != (n, 2) or phi.shape != (n,):
        raise ValueError(f"pos (n, 2), vel (n, 2), heading (n,) must agree: {pos.shape}, {vel.shape}, {phi.shape}")
    act = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool).reshape(-1)
    r, h, wmax, v_wheels = _param_arrays_cached(params, n)
    vmax = v_wheels if fls.v_max_mps is None else np.full(n, float(fls.v_max_mps))

    z0 = np.concatenate([pos, vel], axis=1)
    u = mpc.solve(z0, z_ref, act)
    if u_filter is not None:
        u = np.asarray(u_filter(u), dtype=np.float64).reshape(n, 2)
    eff = np.ones((n, 2)) if effectiveness is None else np.asarray(effectiveness, dtype=np.float64).reshape(n, 2)
    wheels, twist = np.empty((n, 2)), np.empty((n, 2))
    kernels.fl_wheels_step(
        np.ascontiguousarray(fl_state.xi_mps, dtype=np.float64), np.ascontiguousarray(phi),
        np.ascontiguousarray(u), np.ascontiguousarray(act), float(mpc.settings.dt_s), float(fls.xi_min_mps),
        vmax, bool(fls.allow_reverse),
        math.inf if fls.omega_max_radps is None else float(fls.omega_max_radps), r, h, wmax,
        np.ascontiguousarray(eff), wheels, twist,  # the kernel takes each effectiveness within [1e-3, 1]
    )  # fmt: skip
    return UgvControlOutput(
        wheels_radps=wheels,
        twist=twist,
        u_mps2=u,
        fl_state=FlState(twist[:, 0].copy()),
        info=mpc.last_info,
    )
