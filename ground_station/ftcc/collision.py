"""Collision avoidance between ground robots (paper §3.2, and a guaranteed alternative).

Two independent tools (``ftcc.collision``: the CBF filter alone by default, the impedance scheme
alone in the paper configs, both in the hexagon fault configs):

* **Impedance offsets** (the paper's scheme, [11]): every other ground robot closer than
  ``radius_m`` — moving or stopped — pushes follower i with a virtual repulsive force; the force
  drives a mass–spring–damper offset δ_i of that follower's reference::

      M_v δ̈ + B_v δ̇ + K_v δ = Σ_j F_ij,   F_ij = gain_n · (radius_m / d_ij − 1) · (p_i − p_j)/d_ij

  (zero outside ``radius_m``, growing without bound as d → 0 but capped at ``max_force_n``). The
  step is the exact zero-order-hold discretisation, stable for any ``dt``. It guarantees nothing.

* **CBF safety filter** (:class:`CbfFilter`): for double-integrator robots (``p̈ = u``, the
  feedback-linearised UGV), the minimally invasive correction of the nominal accelerations

      min Σ_i ‖u_i − u_nom,i‖²   s.t.  ḣ_ij + κ h_ij ≥ 0 for every pair,  |u_i|_∞ ≤ accel_max

  with the braking-distance barrier of Wang, Ames & Egerstedt (2017, "Safety barrier
  certificates for collisions-free multirobot systems")::

      h_ij = √(2 a_ij (‖Δp‖ − D_s)) + Δpᵀ Δv / ‖Δp‖,   a_ij = α_i + α_j

  (the square root continued by its tangent just above and below ``D_s``, see ``inside_slope_per_s``)

  where α is the braking acceleration a controlled robot can always spend on one pair (α = 0 for a
  robot the filter does not control, e.g. a stopped faulty one). h ≥ 0 means the pair can still
  stop before the distance ``D_s`` by braking along the line joining them; the constraint keeps it
  so. Solved with OSQP, set up once and warm-started; when the QP fails the robots brake at max.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..control import dense_qp
from . import kernels

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


# --------------------------------------------------------------------------- helpers


def _xy(arr: ArrayLike, n: int | None, what: str) -> FloatArray:
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(n, 2)"
        raise ValueError(f"{what} must have shape {want}, got {a.shape}")
    return a


def _mask(active: ArrayLike | None, n: int) -> BoolArray:
    if active is None:
        return np.ones(n, dtype=bool)
    m = np.asarray(active, dtype=bool).reshape(-1)
    if m.shape[0] != n:
        raise ValueError(f"active mask must have shape ({n},), got {m.shape}")
    return m


def _frozen(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------- impedance (paper §3.2)


@dataclass(frozen=True, slots=True)
class ImpedanceSettings:
    """Virtual impedance ``M_v δ̈ + B_v δ̇ + K_v δ = ΣF`` and the repulsive-force law.

    Defaults: critically damped (B = 2√(KM)), natural frequency 2 rad/s; force active within
    0.7 m; 1.5 N gain gives a steady offset of ≈ 0.28 m at 0.4 m separation.
    """

    mass_kg: float = 1.0
    """Virtual mass M_v [kg]."""
    damping_nspm: float = 4.0
    """Virtual damping B_v [N·s/m]."""
    stiffness_npm: float = 4.0
    """Virtual stiffness K_v [N/m]."""
    radius_m: float = 0.7
    """The repulsive force acts between robots closer than this [m]."""
    gain_n: float = 1.5
    """Gain of the repulsive force [N]."""
    max_force_n: float = 4.0
    """The summed force on a robot is limited to this [N]."""
    max_offset_m: float = 0.6
    """A reference is moved at most this far from its slot [m]."""

    def __post_init__(self) -> None:
        for name in ("mass_kg", "radius_m", "max_force_n", "max_offset_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ImpedanceSettings.{name} must be finite and > 0, got {v!r}")
        for name in ("damping_nspm", "stiffness_npm", "gain_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"ImpedanceSettings.{name} must be finite and >= 0, got {v!r}")


DEFAULT_IMPEDANCE_SETTINGS = ImpedanceSettings()


@dataclass(frozen=True, slots=True, eq=False)
class ImpedanceState:
    """Reference offsets of the n followers: ``offset_m`` δ (n, 2) in m, ``offset_rate_mps`` δ̇
    (n, 2) in m/s. The arrays are read-only copies."""

    offset_m: FloatArray
    offset_rate_mps: FloatArray

    def __post_init__(self) -> None:
        d = _frozen(_xy(self.offset_m, None, "offset_m"))
        r = _frozen(_xy(self.offset_rate_mps, d.shape[0], "offset_rate_mps"))
        object.__setattr__(self, "offset_m", d)
        object.__setattr__(self, "offset_rate_mps", r)

    @classmethod
    def _taking(cls, offset_m: FloatArray, offset_rate_mps: FloatArray) -> ImpedanceState:
        """The state of two new (n, 2) float64 arrays that nobody else holds (a step's outputs): made
        read-only in place instead of checked and copied (the constructor's checks cost microseconds)."""
        offset_m.setflags(write=False)
        offset_rate_mps.setflags(write=False)
        out = object.__new__(cls)
        object.__setattr__(out, "offset_m", offset_m)
        object.__setattr__(out, "offset_rate_mps", offset_rate_mps)
        return out

    @classmethod
    def zeros(cls, n: int) -> ImpedanceState:
        return cls(np.zeros((n, 2)), np.zeros((n, 2)))

    @property
    def n(self) -> int:
        return int(self.offset_m.shape[0])


def repulsive_forces(
    positions_xy_m: ArrayLike,
    settings: ImpedanceSettings = DEFAULT_IMPEDANCE_SETTINGS,
) -> FloatArray:
    """Sum of the virtual repulsive forces on each robot from every other one, (n, 2) in N.

    ``positions_xy_m`` (n, 2); rows with a non-finite position neither push nor are pushed.
    Coincident robots are pushed apart along ±x (by index order).
    """
    p = np.ascontiguousarray(_xy(positions_xy_m, None, "positions_xy_m"))
    forces: FloatArray = np.empty((p.shape[0], 2))
    kernels.repulsion(p, settings.radius_m, settings.gain_n, settings.max_force_n, forces)
    return forces


@functools.lru_cache(maxsize=64)
def _zoh(mass: float, damping: float, stiffness: float, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretisation of [δ, δ̇]' = A [δ, δ̇] + B F: returns (Ad (2, 2), Bd (2,))."""
    a = np.array([[0.0, 1.0], [-stiffness / mass, -damping / mass]])
    b = np.array([0.0, 1.0 / mass])
    aug = np.zeros((3, 3))
    aug[:2, :2] = a
    aug[:2, 2] = b
    e = scipy.linalg.expm(aug * dt)
    return e[:2, :2].copy(), e[:2, 2].copy()


def impedance_step(
    state: ImpedanceState,
    positions_xy_m: ArrayLike,
    active: ArrayLike | None,
    dt_s: float,
    settings: ImpedanceSettings = DEFAULT_IMPEDANCE_SETTINGS,
) -> ImpedanceState:
    """Advance the reference offsets by ``dt_s`` seconds.

    ``positions_xy_m`` (n, 2): every ground robot, same order as the state (non-finite = unknown,
    ignored). ``active`` (n,) bool: robots that follow a reference and so get an offset; inactive
    ones (stopped, removed) still push the others, their own offset is reset to zero. The force
    is held constant over the step. ``|δ|`` is limited to ``max_offset_m`` (the outward rate is
    then removed).
    """
    n = state.n
    p = np.ascontiguousarray(_xy(positions_xy_m, n, "positions_xy_m"))
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
    # dt to 0.1 ms for the cached discretisation: a real-time run's steps (its real elapsed times)
    # all differ, and each new value cost a matrix exponential in the tick (≈ 0.1 ms). The virtual
    # offset then integrates a step up to 50 µs off (none at 50 Hz, whose 20 ms is a whole multiple).
    ad, bd = _zoh(settings.mass_kg, settings.damping_nspm, settings.stiffness_npm, round(float(dt_s), 4))
    d1, r1 = np.empty((n, 2)), np.empty((n, 2))
    s = settings
    kernels.impedance_tick(
        p, state.offset_m, state.offset_rate_mps, _mask(active, n), ad, bd,
        float(s.radius_m), float(s.gain_n), float(s.max_force_n), float(s.max_offset_m), d1, r1,
    )  # fmt: skip
    return ImpedanceState._taking(d1, r1)


# --------------------------------------------------------------------------- CBF safety filter


@dataclass(frozen=True, slots=True)
class CbfSettings:
    """Double-integrator CBF safety filter.

    ``safety_distance_m``: centre-to-centre distance never to be crossed (default 2 × the
    UGV's 0.2 m safety radius); ``margin_m``: extra distance the barrier keeps, for the
    sampled-data implementation; ``accel_max_mps2``: input box per axis; ``braking_accel_mps2``
    (α ≤ accel_max): deceleration the barrier assumes each controlled robot can spend on a pair;
    ``kappa_per_s``: class-K gain (ḣ ≥ −κ h); ``activation_distance_m``: pairs farther apart are
    not constrained; ``brake_time_s``: time constant of the fallback brake (u = −v/τ, saturated);
    ``inside_slope_per_s``: K, the barrier's √(2a·gap) is continued below the gap a/(2K²) by its
    tangent (slope K), so it stays smooth at and inside the margin and pushes a pair that got
    inside it back out. (Clipped at zero instead, its derivative term a·ḋ/√(2a·gap) flipped with
    the sign of the measured approach speed, and the filter banged between pushing away and
    letting go: a unicycle held there turned in place back and forth and crept closer.)

    Defaults: α = accel_max / 2 leaves authority for several simultaneous constraints; with
    κ = 1/s and a 5 cm margin a 6-robot antipodal swap at 50 Hz never got closer than 0.43 m
    and never needed the fallback (the √ barrier is stiff near its zero, so the margin absorbs
    the sampled-data error).

    ``solver``: ``"active_set"`` (default) solves the QP exactly with the dual active-set method of
    :mod:`ground_station.control.dense_qp` (sparse rows, H = I; about one iteration per binding row),
    falling back to OSQP if it does not finish in ``max_iter`` iterations; ``"osqp"`` uses OSQP
    (ADMM to ``eps_abs``/``eps_rel``, at most ``max_iter`` iterations) every time.
    """

    safety_distance_m: float = 0.4
    margin_m: float = 0.05
    accel_max_mps2: float = 0.5
    braking_accel_mps2: float = 0.25
    kappa_per_s: float = 1.0
    activation_distance_m: float = 3.0
    brake_time_s: float = 0.2
    inside_slope_per_s: float = 5.0
    eps_abs: float = 1e-6
    """OSQP's absolute tolerance (``solver: osqp``, or its fallback)."""
    eps_rel: float = 1e-6
    """OSQP's relative tolerance."""
    max_iter: int = 4000
    """Iterations at most, of the active-set method or of OSQP."""
    solver: str = "active_set"

    def __post_init__(self) -> None:
        for name in (
            "safety_distance_m",
            "accel_max_mps2",
            "braking_accel_mps2",
            "kappa_per_s",
            "activation_distance_m",
            "brake_time_s",
            "inside_slope_per_s",
            "eps_abs",
            "eps_rel",
        ):
            v = getattr(self, name)
            if not (v > 0 and not math.isnan(v)):
                raise ValueError(f"CbfSettings.{name} must be > 0, got {v!r}")
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError("CbfSettings.margin_m must be finite and >= 0")
        if self.braking_accel_mps2 > self.accel_max_mps2:
            raise ValueError("braking_accel_mps2 must not exceed accel_max_mps2")
        if self.max_iter < 1:
            raise ValueError("max_iter must be >= 1")
        if self.solver not in dense_qp.SOLVERS:
            raise ValueError(f"CbfSettings.solver must be one of {', '.join(dense_qp.SOLVERS)}, got {self.solver!r}")


class CbfFilter:
    """Centralised CBF-QP safety filter for ``n_robots`` double integrators (``p̈ = u``).

    When the nominal input, clipped to the box, already satisfies every pair row, that is the QP's
    optimum and is returned without a solver (``exact_count``; most calls, robots far apart).
    Otherwise the QP (2n variables, the constrained pair rows and the box) is solved exactly by the
    dual active-set method (``settings.solver == "active_set"``, ``active_set_count``), or by OSQP:
    its problem (all n(n−1)/2 pair rows + 2n box rows) is set up once, each call updates the vectors
    and matrix values and warm-starts it. Not thread-safe (it owns the solver).
    ``last_status`` is the status of the last solve (OSQP's words), ``fallback_count`` the number of calls
    that had to brake because the QP was not solved.
    """

    def __init__(self, n_robots: int, settings: CbfSettings | None = None) -> None:
        self.n_robots = int(n_robots)
        self.settings = settings if settings is not None else CbfSettings()
        self.last_status = "unsolved"
        self.fallback_count = 0
        self.exact_count = 0  # calls answered without a solver (no pair row binds the nominal input)
        self.active_set_count = 0  # calls solved exactly by the active-set method
        self.active_set_iterations = 0
        n = self.n_robots
        if n < 1:
            raise ValueError("n_robots must be >= 1")
        pi, pj = np.triu_indices(n, k=1)
        self._pi, self._pj = pi.astype(np.intp), pj.astype(np.intp)
        n_pairs = pi.shape[0]
        s = self.settings
        # the barrier's constants, as kernels.cbf_rows takes them (after the pairs)
        self._row_params = (
            float(s.braking_accel_mps2),
            float(s.activation_distance_m),
            float(s.safety_distance_m + s.margin_m),
            float(s.inside_slope_per_s),
            float(s.kappa_per_s),
        )
        # one filter call's working arrays: active robots, pair rows (ci, cj, b, h), nominal inputs (u0, passthrough)
        self._scratch = (
            np.empty(n, dtype=np.bool_),
            np.empty((n_pairs, 2)),
            np.empty((n_pairs, 2)),
            np.empty(n_pairs),
            np.empty(n_pairs),
            np.empty((n, 2)),
            np.empty((n, 2)),
        )
        # Pattern: pair row k has entries at columns 2i, 2i+1, 2j, 2j+1; then a 2n identity.
        rows = np.concatenate([np.repeat(np.arange(n_pairs), 4), n_pairs + np.arange(2 * n)])
        cols = np.concatenate(
            [np.stack([2 * pi, 2 * pi + 1, 2 * pj, 2 * pj + 1], axis=1).reshape(-1), np.arange(2 * n)]
        )
        ids = np.arange(1, rows.shape[0] + 1, dtype=np.float64)
        a = sp.csc_matrix((ids, (rows, cols)), shape=(n_pairs + 2 * n, 2 * n))
        a.sort_indices()
        self._perm = (a.data.astype(np.intp) - 1).astype(np.intp)
        a.data = np.ones_like(a.data)
        p = sp.identity(2 * n, format="csc")
        inf = np.full(n_pairs, np.inf)
        box = np.full(2 * n, self.settings.accel_max_mps2)
        self._solver = osqp.OSQP()
        self._solver.setup(
            p,
            np.zeros(2 * n),
            a,
            np.concatenate([-inf, -box]),
            np.concatenate([inf, box]),
            verbose=False,
            warm_starting=True,
            polishing=False,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
        )

    def constraints(
        self, positions_xy_m: FloatArray, velocities_xy_mps: FloatArray, active: BoolArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Pair rows ``-nᵀu_i + nᵀu_j ≤ b``: coefficients for u_i (P, 2), for u_j (P, 2), b (P,)
        in m/s², and the barrier values h (P,) in m/s (``inf`` for unconstrained pairs)."""
        n_pairs = self._pi.shape[0]
        ci, cj = np.empty((n_pairs, 2)), np.empty((n_pairs, 2))
        b, h = np.empty(n_pairs), np.empty(n_pairs)
        c = np.ascontiguousarray
        kernels.cbf_rows(
            c(positions_xy_m, dtype=np.float64), c(velocities_xy_mps, dtype=np.float64), c(active, dtype=np.bool_),
            self._pi, self._pj, *self._row_params, ci, cj, b, h,
        )  # fmt: skip
        return ci, cj, b, h

    def brake(self, velocities_xy_mps: ArrayLike) -> FloatArray:
        """Fallback: brake toward rest, ``u = −v / max(τ, |v|_∞ / accel_max)``, (n, 2) m/s²."""
        v = np.nan_to_num(np.asarray(velocities_xy_mps, dtype=np.float64).reshape(-1, 2))
        vmax = np.max(np.abs(v), axis=1)
        denom = np.maximum(self.settings.brake_time_s, vmax / self.settings.accel_max_mps2)
        out: FloatArray = -v / denom[:, None]
        return out

    def filter(
        self,
        positions_xy_m: ArrayLike,
        velocities_xy_mps: ArrayLike,
        u_nominal_mps2: ArrayLike,
        active: ArrayLike | None = None,
    ) -> FloatArray:
        """Safe accelerations (n, 2) in m/s² closest to ``u_nominal_mps2`` (n, 2).

        ``positions_xy_m``, ``velocities_xy_mps`` (n, 2) of every ground robot; ``active`` (n,)
        bool marks the robots the filter may steer (default all); the others (stopped, removed)
        are obstacles moving at their measured velocity with zero acceleration, and their
        nominal input is returned unchanged. A robot with a non-finite state is treated as
        inactive. Active outputs are always finite and within the input box; if the QP is not
        solved, the active robots brake (:meth:`brake`) and ``fallback_count`` increments.
        """
        n = self.n_robots
        s = self.settings
        c = np.ascontiguousarray
        p = c(_xy(positions_xy_m, n, "positions_xy_m"))
        v = c(_xy(velocities_xy_mps, n, "velocities_xy_mps"))
        u_nom = c(_xy(u_nominal_mps2, n, "u_nominal_mps2"))
        act, ci, cj, b, h, u0, passthrough = self._scratch  # all overwritten below
        exact: FloatArray = np.empty((n, 2))
        if kernels.cbf_exact(
            p, v, u_nom, _mask(active, n), self._pi, self._pj, *self._row_params, float(s.accel_max_mps2),
            act, ci, cj, b, h, u0, passthrough, exact,
        ):  # fmt: skip
            # The box projection of the nominal input meets every pair row: it minimises ½‖u − u_nom‖²
            # over the box, so over the smaller feasible set too — the QP's exact optimum, no OSQP call.
            self.last_status = "solved"
            self.exact_count += 1
            return exact
        if s.solver == "active_set":
            x_as = np.empty((n, 2))
            status, iters = kernels.cbf_qp(
                u0, act, self._pi, self._pj, ci, cj, b, float(s.accel_max_mps2), int(s.max_iter), x_as
            )
            self.active_set_iterations += iters
            if status == dense_qp.SOLVED:  # the QP's optimum; otherwise OSQP below
                self.last_status = "solved"
                self.active_set_count += 1
                u_act = np.clip(x_as, -s.accel_max_mps2, s.accel_max_mps2)  # rounding only
                out_as: FloatArray = np.where(act[:, None], u_act, passthrough)
                return out_as
        n_pairs = b.shape[0]
        vals = np.concatenate([np.concatenate([ci, cj], axis=1).reshape(-1), np.ones(2 * n)])
        box = np.where(np.repeat(act, 2), s.accel_max_mps2, 0.0)
        self._solver.update(
            q=-u0.reshape(-1),
            l=np.concatenate([np.full(n_pairs, -np.inf), -box]),
            u=np.concatenate([b, box]),
            Ax=vals[self._perm],
        )
        res = self._solver.solve(raise_error=False)
        self.last_status = str(res.info.status)
        ok = res.info.status_val in (
            osqp.SolverStatus.OSQP_SOLVED,
            osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
        )
        x = None if res.x is None else np.asarray(res.x, dtype=np.float64)
        if ok and x is not None and x.shape == (2 * n,) and np.all(np.isfinite(x)):
            u_act = np.clip(x.reshape(n, 2), -s.accel_max_mps2, s.accel_max_mps2)
        else:
            self.fallback_count += 1
            u_act = self.brake(v)
        out: FloatArray = np.where(act[:, None], u_act, passthrough)
        return out
