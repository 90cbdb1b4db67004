"""FDD listener and FTCC supervisor (paper §3.1, plus vehicle loss beyond the paper).

**Listener.** :func:`validate_report` screens one :class:`~ground_station.messages.FaultReport`
and returns why it must be rejected (or ``None``); :func:`screen_reports` does a batch and counts
the rejections by reason. Rejected reports are never acted on.

**Supervisor.** A pure step, :func:`supervisor_step`, over a frozen :class:`SupervisorState`.
Per vehicle, with g = the worst actuator's γ of a report (dimensionless)::

    nominal ──(0 < g < γ̂ confirmed)──► degraded ──(g ≥ γ̂ confirmed)──► removed (terminal)
       │                                  ▲  │
       └──────────(g ≥ γ̂ confirmed)───────┼──┴──► removed
                                          └── back to nominal only if ``allow_recovery``

plus ``hold`` (orthogonal: a short mocap dropout; the loop stops the UGV / hovers the UAV) and
removal on link loss (no report or heartbeat for ``link_timeout_s``), mocap loss (rigid body
not tracked for ``mocap_timeout_s``) or the caller's own checks (``removals``: a geofence breach, a
flat battery).

*Bands* of g: nominal ``g ≤ nominal_gamma_max``, degraded in between, severe ``g ≥ gamma_hat``.
*Hysteresis*: a sample counts against the confirmed band only if it lies beyond it by more than
``hysteresis`` (for a degraded vehicle also: more than ``hysteresis`` above its confirmed γ — a
worsening fault); a pending candidate band is kept while samples stay inside that band widened by
``hysteresis``, and replaced (timer restarted) when a sample falls clearly in another band.
*Confirmation*: a candidate becomes a decision when its samples (report times) span
``confirm_s``; the decision's γ is the mean of the candidate's samples. So a noisy estimate
near γ̂ yields one decision, and an estimate still converging toward a severe value is not first
declared "degraded" if it gets there within ``confirm_s``.

*Team*: severe faults, link and mocap losses and the caller's removals of followers within one step give **one**
``reassign`` decision: the survivors take the library shape for their count, by optimal
assignment. A stopped (removed) robot stays where it stopped, so the shape is turned about the
leader by the smallest angle (steps of ``rotation_step_deg``; 1° steps when none of those is clear
at the end of the path) that keeps every slot at least ``obstacle_clearance_m`` from every removed
robot over the leader's path ahead (given by the caller); the library orientation when it is
clear, the least blocked one when none is (:func:`clear_orientation`). A degraded
vehicle's γ feeds ``worst_gamma`` (for the re-planner) until it is removed. Losing the leader
gives an ``abort`` decision (paper Assumption 3 excludes it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from numbers import Real
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from ..messages import FaultReport
from .assignment import DEFAULT_ASSIGNMENT_COST, AssignmentCost, assign_slots
from .shapes import Shape, ShapeLibrary, Slot, path_clearances_m, rotated, slot_positions

Health = Literal["nominal", "degraded", "removed"]
Band = Literal["nominal", "degraded", "severe"]
DecisionKind = Literal["degrade", "reassign", "recover", "hold", "resume", "abort", "rejoin"]

# Causes carried by decisions (those of a removal — fault, link and mocap loss, geofence, battery — are
# also the StopCommand reasons of its stop).
CAUSE_FAULT = "fault"
CAUSE_LINK_LOSS = "link_loss"
CAUSE_MOCAP_LOSS = "mocap_loss"
CAUSE_GEOFENCE = "geofence"
CAUSE_BATTERY = "battery"
CAUSE_MOCAP_DROPOUT = "mocap_dropout"
CAUSE_MOCAP_RESTORED = "mocap_restored"
CAUSE_RECOVERED = "recovered"
CAUSE_REJOINED = "rejoined"

# Rejection reasons of validate_report.
REJECT_MALFORMED = "malformed"
REJECT_UNKNOWN_VEHICLE = "unknown_vehicle"
REJECT_ACTUATOR_COUNT = "wrong_actuator_count"
REJECT_GAMMA_NOT_FINITE = "gamma_not_finite"
REJECT_GAMMA_RANGE = "gamma_out_of_range"
REJECT_BAD_TIME = "bad_timestamp"
REJECT_STALE = "stale"
REJECT_FUTURE = "future"
REJECT_REASONS: tuple[str, ...] = (
    REJECT_MALFORMED,
    REJECT_UNKNOWN_VEHICLE,
    REJECT_ACTUATOR_COUNT,
    REJECT_GAMMA_NOT_FINITE,
    REJECT_GAMMA_RANGE,
    REJECT_BAD_TIME,
    REJECT_STALE,
    REJECT_FUTURE,
)

# --------------------------------------------------------------------------- FDD listener


def _is_real(x: object) -> bool:
    t = type(x)
    if t is float or t is int:  # the common case first: the ABC check costs a microsecond
        return True
    return isinstance(x, Real) and not isinstance(x, bool)


def validate_report(
    report: object,
    known_vehicles: Mapping[str, int],
    now_s: float,
    max_age_s: float,
    *,
    future_tolerance_s: float = 0.0,
) -> str | None:
    """Why ``report`` must be rejected, or ``None`` if it may be acted on.

    ``known_vehicles``: vehicle name → number of actuators (UGV 2, quadrotor 4). A report is
    rejected if it is not a :class:`FaultReport` or its fields have the wrong types
    (``malformed``), names an unknown vehicle, carries the wrong number of γ values, a γ that is
    not finite or outside [0, 1], a non-finite time, is older than ``max_age_s`` (``stale``) or
    stamped more than ``future_tolerance_s`` after ``now_s`` (``future``). Times in s.
    """
    if not isinstance(report, FaultReport):
        return REJECT_MALFORMED
    if not isinstance(report.vehicle, str) or not isinstance(report.gamma, tuple | list):
        return REJECT_MALFORMED
    if not _is_real(report.t_s):
        return REJECT_MALFORMED
    for g in report.gamma:  # loops, not all()/any() over generators: a few values, each generator costs more
        if not _is_real(g):
            return REJECT_MALFORMED
    if report.vehicle not in known_vehicles:
        return REJECT_UNKNOWN_VEHICLE
    if len(report.gamma) != known_vehicles[report.vehicle]:
        return REJECT_ACTUATOR_COUNT
    gam = [float(g) for g in report.gamma]  # plain floats: a few values, numpy calls cost more
    for g in gam:
        if not math.isfinite(g):
            return REJECT_GAMMA_NOT_FINITE
    for g in gam:
        if g < 0.0 or g > 1.0:
            return REJECT_GAMMA_RANGE
    t = float(report.t_s)
    if not math.isfinite(t):
        return REJECT_BAD_TIME
    if now_s - t > max_age_s:
        return REJECT_STALE
    if t - now_s > future_tolerance_s:
        return REJECT_FUTURE
    return None


@dataclass(frozen=True, slots=True)
class ScreenResult:
    """``valid``: the reports that passed, in input order; ``rejected``: count by reason."""

    valid: tuple[FaultReport, ...]
    rejected: Mapping[str, int]


_NOTHING_SCREENED = ScreenResult((), MappingProxyType({}))  # most control ticks: no report came in


def screen_reports(
    reports: Iterable[object],
    known_vehicles: Mapping[str, int],
    now_s: float,
    max_age_s: float,
    *,
    future_tolerance_s: float = 0.0,
) -> ScreenResult:
    """:func:`validate_report` over a batch."""
    valid: list[FaultReport] = []
    counts: dict[str, int] = {}
    for r in reports:
        why = validate_report(r, known_vehicles, now_s, max_age_s, future_tolerance_s=future_tolerance_s)
        if why is None:
            assert isinstance(r, FaultReport)
            valid.append(r)
        else:
            counts[why] = counts.get(why, 0) + 1
    if not valid and not counts:
        return _NOTHING_SCREENED
    return ScreenResult(tuple(valid), MappingProxyType(counts))


# --------------------------------------------------------------------------- settings and state


@dataclass(frozen=True, slots=True)
class SupervisorSettings:
    """Decision thresholds and timeouts.

    ``gamma_hat``: severe threshold γ̂ (paper: 0.7); ``nominal_gamma_max``: γ at or below which a
    vehicle counts as healthy (estimates are noisy; the paper's γ = 0); ``hysteresis``: band
    margin (dimensionless); ``confirm_s``: time an estimate must stay in a new band (s);
    ``allow_recovery``: degraded → nominal allowed; ``link_timeout_s``: no report or heartbeat
    for longer → removed (``link_loss``; 1 Hz heartbeats, 4–5 missed); ``mocap_hold_s``: rigid
    body untracked for longer → hold; ``mocap_timeout_s``: for longer → removed
    (``mocap_loss``); ``max_report_age_s``, ``future_tolerance_s``: for the listener (s);
    ``leader``: name of the leader vehicle, whose loss aborts the mission (optional);
    ``obstacle_clearance_m``: at a re-assignment, distance every new slot must keep from every
    removed robot along the leader's path ahead (m; 0 or None = keep the library orientation; the
    coordinator replaces None by what its collision avoidance needs to let a robot sit there);
    ``rotation_step_deg``: the angle step in which the shape may be turned to get it (1° steps are
    tried too when no step leaves the slots clear at the end of the path);
    ``turn_cost_samples``: what one step of turn costs, in blocked samples of the leader's path
    (the coordinator samples it every 0.25 s: 4 = one second of a blocked slot per 15°, about the
    time a survivor needs to move the 0.2–0.26 m a 15° turn moves a slot).
    """

    gamma_hat: float = 0.7
    nominal_gamma_max: float = 0.1
    hysteresis: float = 0.05
    confirm_s: float = 0.3
    allow_recovery: bool = False
    link_timeout_s: float = 4.5
    mocap_hold_s: float = 0.1
    mocap_timeout_s: float = 1.0
    max_report_age_s: float = 0.5
    future_tolerance_s: float = 0.05
    leader: str | None = None
    obstacle_clearance_m: float | None = None
    rotation_step_deg: float = 15.0
    turn_cost_samples: float = 4.0

    def __post_init__(self) -> None:
        if not (0.0 < self.gamma_hat <= 1.0):
            raise ValueError(f"gamma_hat must be in (0, 1], got {self.gamma_hat!r}")
        if not (0.0 <= self.hysteresis < 0.5):
            raise ValueError(f"hysteresis must be in [0, 0.5), got {self.hysteresis!r}")
        if self.nominal_gamma_max < 0.0 or self.nominal_gamma_max + 2 * self.hysteresis >= self.gamma_hat:
            raise ValueError("need 0 <= nominal_gamma_max and nominal_gamma_max + 2·hysteresis < gamma_hat")
        if not (math.isfinite(self.confirm_s) and self.confirm_s >= 0.0):
            raise ValueError("confirm_s must be finite and >= 0")
        for name in ("link_timeout_s", "mocap_hold_s", "mocap_timeout_s", "max_report_age_s"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not self.mocap_hold_s < self.mocap_timeout_s:
            raise ValueError("mocap_hold_s must be < mocap_timeout_s")
        if not self.future_tolerance_s >= 0:
            raise ValueError("future_tolerance_s must be >= 0")
        c = self.obstacle_clearance_m
        if c is not None and not (math.isfinite(c) and c >= 0):
            raise ValueError("obstacle_clearance_m must be finite and >= 0 (or None)")
        if not (0 < self.rotation_step_deg <= 180):
            raise ValueError("rotation_step_deg must be in (0, 180]")
        if not (math.isfinite(self.turn_cost_samples) and self.turn_cost_samples >= 0):
            raise ValueError("turn_cost_samples must be finite and >= 0")


@dataclass(frozen=True, slots=True)
class Candidate:
    """A band change waiting for confirmation: first and last sample times (s), γ sum and count."""

    band: Band
    since_s: float
    last_s: float
    gamma_sum: float
    count: int

    @property
    def gamma_mean(self) -> float:
        return self.gamma_sum / self.count


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One vehicle: ``health``; ``gamma`` the confirmed worst-actuator γ (0 when nominal);
    ``cause`` of the last change; ``hold`` (short mocap dropout); the pending ``candidate``;
    ``last_report_t_s`` (s), reports not newer than it are ignored as duplicates."""

    health: Health = "nominal"
    gamma: float = 0.0
    cause: str = ""
    hold: bool = False
    candidate: Candidate | None = None
    last_report_t_s: float = -math.inf
    changed_t_s: float | None = None

    @property
    def status(self) -> Literal["nominal", "degraded", "removed", "hold"]:
        if self.health == "removed":
            return "removed"
        return "hold" if self.hold else self.health

    def _sampled(self, candidate: Candidate | None, last_report_t_s: float) -> VehicleState:
        """This state with a new ``candidate`` and ``last_report_t_s`` (a report's sample; the
        constructor, as ``dataclasses.replace`` costs microseconds)."""
        return VehicleState(
            health=self.health,
            gamma=self.gamma,
            cause=self.cause,
            hold=self.hold,
            candidate=candidate,
            last_report_t_s=last_report_t_s,
            changed_t_s=self.changed_t_s,
        )


@dataclass(frozen=True, slots=True)
class SupervisorState:
    """Team state: per-vehicle state, follower order, the current slot map (follower → slot),
    the worst γ of the degraded vehicles still in the team (for the re-planner), and whether the
    mission was aborted (leader lost)."""

    vehicles: Mapping[str, VehicleState]
    followers: tuple[str, ...]
    slot_map: Mapping[str, Slot]
    worst_gamma: float = 0.0
    aborted: bool = False

    def status(self, vehicle: str) -> str:
        return self.vehicles[vehicle].status

    @property
    def survivors(self) -> tuple[str, ...]:
        """Followers not removed, in configuration order."""
        return tuple(f for f in self.followers if self.vehicles[f].health != "removed")

    @property
    def pending(self) -> Mapping[str, Candidate]:
        """Vehicles with a band change awaiting confirmation."""
        return MappingProxyType({v: s.candidate for v, s in self.vehicles.items() if s.candidate is not None})


@dataclass(frozen=True, slots=True)
class Decision:
    """A supervisor decision (an event for the log and ``summary.json``).

    ``vehicle``: the vehicle concerned (for ``reassign``, the first removed one); ``gamma``: the
    γ that caused it (``None`` for link/mocap events); ``cause``: see the ``CAUSE_*`` constants
    (``+``-joined when a reassignment has several); ``slot_map``: the slot map after the
    decision; ``removed``: vehicle → cause of every vehicle removed by this decision.
    """

    t_s: float
    vehicle: str
    decision: DecisionKind
    gamma: float | None
    cause: str
    slot_map: Mapping[str, Slot]
    removed: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: ``{"type": "decision", ...}``."""
        return {
            "type": "decision",
            "t_s": self.t_s,
            "vehicle": self.vehicle,
            "decision": self.decision,
            "gamma": self.gamma,
            "cause": self.cause,
            "slot_map": {k: {"distance_m": s.distance_m, "angle_deg": s.angle_deg} for k, s in self.slot_map.items()},
            "removed": dict(self.removed),
        }


def initial_state(
    settings: SupervisorSettings,
    followers: Sequence[str],
    shape_library: ShapeLibrary,
    slot_map: Mapping[str, Slot] | None = None,
) -> SupervisorState:
    """All vehicles nominal. The slot map defaults to the library shape for ``len(followers)``
    in configuration order (follower k → slot k), as in the paper's experiment."""
    names = tuple(followers)
    if len(set(names)) != len(names):
        raise ValueError("follower names must be unique")
    if settings.leader is not None and settings.leader in names:
        raise ValueError("the leader cannot also be a follower")
    if slot_map is None:
        shape = shape_library.shape(len(names)) if names else ()
        slot_map = dict(zip(names, shape, strict=True))
    elif set(slot_map) != set(names):
        raise ValueError("slot_map must have exactly one slot per follower")
    everyone = (*names, settings.leader) if settings.leader is not None else names
    return SupervisorState(
        vehicles=MappingProxyType({v: VehicleState() for v in everyone}),
        followers=names,
        slot_map=MappingProxyType(dict(slot_map)),
    )


# --------------------------------------------------------------------------- band logic


def _raw_band(g: float, s: SupervisorSettings) -> Band:
    if g >= s.gamma_hat:
        return "severe"
    return "nominal" if g <= s.nominal_gamma_max else "degraded"


def _in_widened(g: float, band: Band, s: SupervisorSettings) -> bool:
    h = s.hysteresis
    if band == "severe":
        return g >= s.gamma_hat - h
    if band == "degraded":
        return s.nominal_gamma_max - h < g < s.gamma_hat + h
    return g <= s.nominal_gamma_max + h


def _outside_confirmed(g: float, vs: VehicleState, s: SupervisorSettings) -> bool:
    h = s.hysteresis
    if vs.health == "nominal":
        return g > s.nominal_gamma_max + h
    if g >= s.gamma_hat + h or g >= vs.gamma + h:
        return True
    return s.allow_recovery and g <= s.nominal_gamma_max - h


def _observe(vs: VehicleState, g: float, t_s: float, s: SupervisorSettings) -> tuple[VehicleState, Candidate | None]:
    """Feed one report's sample (γ ``g`` at ``t_s``); returns the new vehicle state (its
    ``last_report_t_s`` = ``t_s``) and the confirmed candidate, if any."""
    if not _outside_confirmed(g, vs, s):
        return vs._sampled(None, t_s), None
    c = vs.candidate
    if c is None or not _in_widened(g, c.band, s):
        c = Candidate(band=_raw_band(g, s), since_s=t_s, last_s=t_s, gamma_sum=g, count=1)
    else:
        c = Candidate(band=c.band, since_s=c.since_s, last_s=t_s, gamma_sum=c.gamma_sum + g, count=c.count + 1)
    if c.last_s - c.since_s >= s.confirm_s - 1e-9:
        return vs._sampled(None, t_s), c
    return vs._sampled(c, t_s), None


# --------------------------------------------------------------------------- the step


def _finite_xy(p: ArrayLike | None) -> np.ndarray | None:
    if p is None:
        return None
    a = np.asarray(p, dtype=np.float64).reshape(-1)
    return a[:2] if a.shape[0] >= 2 and np.all(np.isfinite(a[:2])) else None


def clear_orientation(
    shape: Shape,
    leader_path_xy_m: ArrayLike,
    heading_rad: float,
    obstacles_xy_m: ArrayLike,
    clearance_m: float,
    step_deg: float,
    turn_cost_samples: float = 0.0,
    fine_step_deg: float = 1.0,
) -> Shape:
    """``shape`` turned about the leader so that its slots stay ``clearance_m`` from every obstacle
    while the leader runs along ``leader_path_xy_m`` (k, 2; now first).

    Angles 0, ±step, ±2·step, … 180° are ranked by: a slot still inside the clearance at the end of
    the path (it would stay blocked), then the number of path points at which a slot is inside it
    (a pass-by the survivor must wait out) plus ``turn_cost_samples`` per ``step_deg`` turned
    (turning moves every survivor), then the smallest clearance (larger first); the smaller turn
    wins a tie, so the library orientation is kept when it is clear.

    When every one of those angles leaves a slot blocked at the end of the path, the angles in
    between (every ``fine_step_deg``) are tried too, and the best of them that is clear at the end
    is taken: a gap between stopped robots may be narrower than ``step_deg`` (campaign seed 1043:
    the only orientations of a square clear of one stopped robot at the end lay 1–13° from the
    library's, the 15° steps missed them and the one taken left a slot 0.30 m from the robot, which
    the survivor could never reach).
    """

    def key(angle: float) -> tuple[bool, float, float]:
        cand = rotated(shape, angle) if angle else shape
        c = path_clearances_m(cand, leader_path_xy_m, heading_rad, obstacles_xy_m)
        blocked = c < clearance_m
        turn = abs(angle) / step_deg * turn_cost_samples
        if not blocked.any():
            return (False, turn, 0.0)  # clear: how clear does not matter
        return (bool(blocked[-1]), int(np.count_nonzero(blocked)) + turn, -float(c.min()))

    def search(angles: Iterable[float], best: float | None, best_key: tuple[bool, float, float]) -> float | None:
        for a in angles:  # in order of |angle|
            turn = abs(a) / step_deg * turn_cost_samples
            if best_key[0] is False and turn >= best_key[1]:
                break  # no larger turn can do better
            k = key(a)
            if k < best_key:
                best, best_key = a, k
        return best

    def turns(step: float) -> list[float]:
        out = [0.0]
        for m in range(1, int(180.0 // step + 1e-9) + 1):
            a = m * step
            out += [a, -a] if a < 180.0 - 1e-9 else [a]
        return out

    inf_key = (True, math.inf, math.inf)
    coarse = search(turns(step_deg), None, inf_key)
    assert coarse is not None
    best_key = key(coarse)
    if best_key[0] and fine_step_deg < step_deg:
        fine = search(
            [a for a in turns(fine_step_deg) if abs(a / step_deg - round(a / step_deg)) > 1e-6],
            None,
            (False, math.inf, math.inf),  # only a turn clear at the end beats the coarse one
        )
        if fine is not None:
            return rotated(shape, fine)
    return rotated(shape, coarse) if coarse else shape


def reassign(
    survivors: Sequence[str],
    old_slot_map: Mapping[str, Slot],
    positions_xy_m: Mapping[str, ArrayLike],
    leader_pose: tuple[float, float, float],
    shape_library: ShapeLibrary,
    cost: AssignmentCost = DEFAULT_ASSIGNMENT_COST,
    obstacles_xy_m: ArrayLike | None = None,
    leader_path_xy_m: ArrayLike | None = None,
    clearance_m: float = 0.0,
    rotation_step_deg: float = 15.0,
    turn_cost_samples: float = 0.0,
) -> Mapping[str, Slot]:
    """New slot map: the library shape for ``len(survivors)``, optimally assigned.

    ``leader_pose`` = (x_m, y_m, heading_rad). A survivor without a finite position is taken to
    be at its old slot (or at the leader if it had none). With ``obstacles_xy_m`` (m, 2) (stopped
    robots), ``leader_path_xy_m`` (k, 2) (the leader's ground positions ahead, from now) and
    ``clearance_m`` > 0, the shape is first turned by :func:`clear_orientation`.
    """
    if not survivors:
        return MappingProxyType({})
    shape = shape_library.shape(len(survivors))
    lx, ly, heading = leader_pose
    if obstacles_xy_m is not None and clearance_m > 0:
        path = np.array([[lx, ly]]) if leader_path_xy_m is None else leader_path_xy_m
        shape = clear_orientation(
            shape, path, heading, obstacles_xy_m, clearance_m, rotation_step_deg, turn_cost_samples
        )
    goals = slot_positions(shape, (lx, ly), heading)
    starts = np.empty((len(survivors), 2))
    for k, name in enumerate(survivors):
        xy = _finite_xy(positions_xy_m.get(name))
        if xy is None:
            old = old_slot_map.get(name)
            xy = slot_positions((old,), (lx, ly), heading)[0] if old is not None else np.array([lx, ly])
        starts[k] = xy
    result = assign_slots(list(survivors), starts, goals, cost)
    return MappingProxyType({name: shape[j] for name, j in result.slot_of.items()})


def readmit(
    settings: SupervisorSettings,
    state: SupervisorState,
    now_s: float,
    vehicle: str,
    positions_xy_m: Mapping[str, ArrayLike],
    leader_pose: tuple[float, float, float],
    shape_library: ShapeLibrary,
    cost: AssignmentCost = DEFAULT_ASSIGNMENT_COST,
    leader_path: Callable[[], ArrayLike] | None = None,
) -> tuple[SupervisorState, Decision]:
    """Take a removed follower back into the team (the operator's ``rejoin``, once the vehicle is
    ready again): nominal, and the team — the survivors and it — re-assigned to the library shape
    for its new size by optimal assignment, turned clear of the robots still stopped. Reports not
    newer than its last one stay ignored. Returns the new state and a ``rejoin`` decision.

    Raises :class:`ValueError` for a vehicle that is not a removed follower, or an aborted mission.
    """
    if vehicle not in state.followers:
        raise ValueError(f"{vehicle!r} is not a follower")
    vs = state.vehicles[vehicle]
    if vs.health != "removed":
        raise ValueError(f"{vehicle!r} is not removed (it is {vs.status})")
    if state.aborted:
        raise ValueError("the mission was aborted")
    s = settings
    vehicles = dict(state.vehicles)
    vehicles[vehicle] = replace(
        vs, health="nominal", gamma=0.0, cause=CAUSE_REJOINED, hold=False, candidate=None, changed_t_s=now_s
    )
    slot_map = _reassign_team(s, state, vehicles, positions_xy_m, leader_pose, shape_library, cost, leader_path)
    new_state = _team_state(state, vehicles, slot_map, state.aborted)
    return new_state, Decision(now_s, vehicle, "rejoin", None, CAUSE_REJOINED, slot_map)


def _reassign_team(
    s: SupervisorSettings,
    state: SupervisorState,
    vehicles: Mapping[str, VehicleState],
    positions_xy_m: Mapping[str, ArrayLike],
    leader_pose: tuple[float, float, float],
    shape_library: ShapeLibrary,
    cost: AssignmentCost,
    leader_path: Callable[[], ArrayLike] | None,
) -> Mapping[str, Slot]:
    """The slot map of the followers not removed in ``vehicles``, turned clear of the removed ones."""
    team = tuple(f for f in state.followers if vehicles[f].health != "removed")
    stopped = [f for f in state.followers if vehicles[f].health == "removed"]
    obstacles = [xy for f in stopped if (xy := _finite_xy(positions_xy_m.get(f))) is not None]
    return reassign(
        team,
        state.slot_map,
        positions_xy_m,
        leader_pose,
        shape_library,
        cost,
        np.array(obstacles).reshape(-1, 2),
        leader_path() if leader_path is not None and obstacles else None,
        s.obstacle_clearance_m or 0.0,
        s.rotation_step_deg,
        s.turn_cost_samples,
    )


def _team_state(
    state: SupervisorState, vehicles: Mapping[str, VehicleState], slot_map: Mapping[str, Slot], aborted: bool
) -> SupervisorState:
    """The team state of ``vehicles``, ``slot_map`` and ``aborted``: ``state`` itself when that is what
    it holds (every vehicle state the same object; most control ticks), else a new one."""
    degraded = [v.gamma for v in vehicles.values() if v.health == "degraded"]
    worst_gamma = float(max(degraded)) if degraded else 0.0
    if slot_map is state.slot_map and aborted == state.aborted and worst_gamma == state.worst_gamma:
        old = state.vehicles
        if len(vehicles) == len(old):
            for k, v in old.items():
                if vehicles.get(k) is not v:
                    break
            else:
                return state
    return SupervisorState(
        vehicles=MappingProxyType(dict(vehicles)),
        followers=state.followers,
        slot_map=slot_map,
        worst_gamma=worst_gamma,
        aborted=aborted,
    )


def _report_order(r: FaultReport) -> tuple[float, int]:
    return r.t_s, r.seq


def loss_cause(settings: SupervisorSettings, link_age_s: float | None, mocap_age_s: float | None) -> str | None:
    """Why a vehicle counts as lost (``link_loss``: nothing heard for longer than ``link_timeout_s``;
    ``mocap_loss``: its rigid body untracked for longer than ``mocap_timeout_s``), or None; an age
    not given is not checked. The supervisor's rule, and the runner's for the leader and with the
    FTCC off."""
    if link_age_s is not None and link_age_s > settings.link_timeout_s:
        return CAUSE_LINK_LOSS
    if mocap_age_s is not None and mocap_age_s > settings.mocap_timeout_s:
        return CAUSE_MOCAP_LOSS
    return None


def supervisor_step(
    settings: SupervisorSettings,
    state: SupervisorState,
    now_s: float,
    valid_reports: Iterable[FaultReport],
    link_ages_s: Mapping[str, float],
    mocap_ages_s: Mapping[str, float],
    positions_xy_m: Mapping[str, ArrayLike],
    leader_pose: tuple[float, float, float],
    shape_library: ShapeLibrary,
    cost: AssignmentCost = DEFAULT_ASSIGNMENT_COST,
    leader_path: Callable[[], ArrayLike] | None = None,
    removals: Mapping[str, str] = MappingProxyType({}),
) -> tuple[SupervisorState, tuple[Decision, ...]]:
    """One supervisor tick at clock time ``now_s`` (s).

    ``valid_reports``: reports that passed :func:`validate_report` since the last tick (any
    order; those not newer than the vehicle's last one are ignored); ``link_ages_s``: per vehicle,
    seconds since its last report or heartbeat; ``mocap_ages_s``: seconds since its rigid body
    was last tracked (a vehicle missing from a mapping is not judged on it);
    ``positions_xy_m``: followers' positions (2,) in m, for the assignment; ``leader_pose``:
    (x_m, y_m, heading_rad); ``cost``: assignment cost; ``leader_path``: called at a re-assignment
    for the leader's ground positions ahead (k, 2), from now (default: where it is);
    ``removals``: vehicles the caller's own checks remove this tick, with the cause (``geofence``:
    outside the geofence; ``battery``: below its critical voltage), before anything else is judged.
    Returns the
    new state (``state`` itself when nothing changed) and the decisions of this tick (per-vehicle
    decisions by vehicle name, then ``abort``, then one ``reassign``). Once aborted, a ``reassign``
    only drops the removed followers from the slot map.
    """
    s = settings
    old = state.vehicles  # a mappingproxy's copy() is a few times faster than dict() of it
    vehicles = old.copy() if isinstance(old, MappingProxyType | dict) else dict(old)
    decisions: list[Decision] = []
    removed_now: dict[str, tuple[str, float | None]] = {}

    by_vehicle: dict[str, list[FaultReport]] = {}  # each vehicle's reports in time order
    for r in valid_reports:
        by_vehicle.setdefault(r.vehicle, []).append(r)
    for reports in by_vehicle.values():
        reports.sort(key=_report_order)

    def remove(name: str, cause: str, gamma: float | None) -> None:
        vehicles[name] = replace(
            vehicles[name], health="removed", cause=cause, hold=False, candidate=None, changed_t_s=now_s
        )
        removed_now[name] = (cause, gamma)

    for name in sorted(vehicles):
        vs = vehicles[name]
        if vs.health == "removed":
            continue
        if name in removals:
            remove(name, removals[name], None)
            continue
        mocap_age = mocap_ages_s.get(name)
        why_lost = loss_cause(s, link_ages_s.get(name), mocap_age)
        if why_lost is not None:
            remove(name, why_lost, None)
            continue
        if mocap_age is not None:
            if mocap_age > s.mocap_hold_s and not vs.hold:
                vs = replace(vs, hold=True, cause=CAUSE_MOCAP_DROPOUT, changed_t_s=now_s)
                decisions.append(Decision(now_s, name, "hold", None, CAUSE_MOCAP_DROPOUT, state.slot_map))
            elif mocap_age <= s.mocap_hold_s and vs.hold:
                vs = replace(vs, hold=False, cause=CAUSE_MOCAP_RESTORED, changed_t_s=now_s)
                decisions.append(Decision(now_s, name, "resume", None, CAUSE_MOCAP_RESTORED, state.slot_map))
        for r in by_vehicle.get(name, ()):
            if r.t_s <= vs.last_report_t_s:
                continue
            vs, confirmed = _observe(vs, float(max(r.gamma)), float(r.t_s), s)  # sets last_report_t_s
            if confirmed is None:
                continue
            g = confirmed.gamma_mean
            if confirmed.band == "severe":
                vehicles[name] = vs
                remove(name, CAUSE_FAULT, g)
                break
            if confirmed.band == "degraded":
                vs = replace(vs, health="degraded", gamma=g, cause=CAUSE_FAULT, changed_t_s=now_s)
                decisions.append(Decision(now_s, name, "degrade", g, CAUSE_FAULT, state.slot_map))
            else:
                vs = replace(vs, health="nominal", gamma=0.0, cause=CAUSE_RECOVERED, changed_t_s=now_s)
                decisions.append(Decision(now_s, name, "recover", g, CAUSE_RECOVERED, state.slot_map))
        if vehicles[name].health != "removed":
            vehicles[name] = vs

    slot_map = state.slot_map
    aborted = state.aborted
    if s.leader is not None and s.leader in removed_now and not aborted:
        cause, leader_gamma = removed_now[s.leader]
        aborted = True
        decisions.append(
            Decision(now_s, s.leader, "abort", leader_gamma, cause, slot_map, MappingProxyType({s.leader: cause}))
        )
    lost = sorted(n for n in removed_now if n in state.followers) if removed_now else []
    if lost:
        survivors = tuple(f for f in state.followers if vehicles[f].health != "removed")
        if not aborted:
            slot_map = _reassign_team(s, state, vehicles, positions_xy_m, leader_pose, shape_library, cost, leader_path)
        else:
            slot_map = MappingProxyType({k: v for k, v in state.slot_map.items() if k in survivors})
        causes = sorted({removed_now[n][0] for n in lost})
        fault_gammas = [fg for n in lost if (fg := removed_now[n][1]) is not None]
        decisions.append(
            Decision(
                now_s,
                lost[0],
                "reassign",
                max(fault_gammas) if fault_gammas else None,
                "+".join(causes),
                slot_map,
                MappingProxyType({n: removed_now[n][0] for n in lost}),
            )
        )

    return _team_state(state, vehicles, slot_map, aborted), tuple(decisions)
