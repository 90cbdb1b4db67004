"""FTCC in the loop: the FDD listener, the supervisor, the re-planner and collision avoidance.

:class:`TeamCoordinator` holds the fault-tolerance state of a run and is called by the runner:

* :meth:`on_message` for every vehicle message drained from the transports (FDD listener: link
  ages; fault reports queued for screening);
* :meth:`control_tick` once per control tick, with the followers' positions and the leader's
  pose: screens the queued reports (rejected ones counted by reason, never acted on), steps the
  supervisor (decisions: ``degrade``, ``reassign``, ``hold``, ``resume``, ``recover``, ``abort``),
  steps the re-planner with the worst γ, and the impedance offsets;
* :meth:`leader_reference`, :meth:`follower_offsets`, :meth:`filter_accelerations` give the
  controllers what they need.

All state is frozen objects from :mod:`ground_station.ftcc`, replaced each tick.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .config import ExperimentConfig, settings_from_dict, supervisor_settings
from .ftcc import collision, kernels, replanner, supervisor
from .ftcc.shapes import ShapeLibrary, Slot
from .messages import FaultReport, VehicleMessage
from .trajectory import LeaderTrajectory, ReferenceSample

STATUS_FOR_SUMMARY = {"nominal": "active", "hold": "active", "degraded": "degraded", "removed": "removed"}


@dataclass
class CoordinatorCounters:
    reports_received: int = 0
    reports_valid: int = 0
    rejected: dict[str, int] = field(default_factory=dict)


class TeamCoordinator:
    DEADLOCK_S = 0.5
    DEADLOCK_TURN_RAD = math.pi / 3  # turn the nominal input 60°, away from the nearest robot
    ESCAPE_S = 2.0  # an escape lasts this long (a unicycle first turns in place, then drives around)
    DETOUR_MAX_S = 15.0  # a detour around stopped robots ends when the way to the slot is clear, or after this
    DETOUR_SPEED_MPS = 0.25  # speed of a detour (tracked with time constant DETOUR_TAU_S)
    DETOUR_TAU_S = 0.5
    DETOUR_AIM_SLACK_M = 0.1  # a detour aims past the stopped robots' barriers by this much
    DETOUR_CLEAR_SLACK_M = 0.05  # the way to the slot counts as clear this far outside their barriers
    EXIT_REACHED_M = 0.1  # a detour to where a slot comes out past stopped robots ends this close to it
    CLEARANCE_HORIZON_S = 20.0  # path time ahead over which new slots must stay clear of stopped robots
    CLEARANCE_SAMPLE_S = 0.25

    def __init__(self, cfg: ExperimentConfig, follower_names: list[str], leader_name: str) -> None:
        self.cfg = cfg
        f = cfg.ftcc
        self.enabled = f.enabled
        self.followers = list(follower_names)
        self._follower_set = frozenset(self.followers)
        self._wheels_healthy = np.ones((len(self.followers), 2))  # wheel_effectiveness starts from a copy
        self.leader = leader_name
        self.settings: supervisor.SupervisorSettings = supervisor_settings(cfg)
        self.shapes = ShapeLibrary.from_config(
            {n: [[s.distance_m, s.angle_deg] for s in shape] for n, shape in cfg.formation.shapes.items()}
        )
        initial = {
            n: Slot(cfg.formation.followers[n].distance_m, cfg.formation.followers[n].angle_deg) for n in self.followers
        }
        self.imp_settings: collision.ImpedanceSettings = settings_from_dict(
            collision.ImpedanceSettings,
            f.collision.impedance_settings,
            "ftcc.collision.impedance_settings",
            collision.ImpedanceSettings(),
        )
        cbf_settings: collision.CbfSettings = settings_from_dict(
            collision.CbfSettings, f.collision.cbf_settings, "ftcc.collision.cbf_settings", collision.CbfSettings()
        )
        if self.settings.obstacle_clearance_m is None:
            self.settings = replace(self.settings, obstacle_clearance_m=self._slot_clearance_m(cbf_settings))
        self.state = supervisor.initial_state(self.settings, self.followers, self.shapes, initial)
        self._cached_for: object = None  # the supervisor state of _cached
        self._cached_key: tuple[object, list[str]] = (None, [])  # its slot map and the followers' statuses
        self._cached: tuple[np.ndarray, np.ndarray] = (np.zeros(0, dtype=bool), np.zeros((0, 2)))
        self.cost: Any = f.assignment_cost
        lead = cfg.vehicle(leader_name)
        self.trajectory = LeaderTrajectory(cfg.trajectory, (lead.initial_pose.x_m, lead.initial_pose.y_m))
        self.rp_settings = replanner.ReplannerSettings(mode=f.replanner.mode)
        self.rp_state = replanner.ReplannerState()
        self.imp_state = collision.ImpedanceState.zeros(len(self.followers))
        self.cbf: collision.CbfFilter | None = None
        if f.collision.cbf and self.followers:
            self.cbf = collision.CbfFilter(len(self.followers), cbf_settings)
        self._stuck_ticks = np.zeros(len(self.followers), dtype=int)
        self._escape_ticks = np.zeros(len(self.followers), dtype=int)  # ticks left of the current escape
        self._escape_sign = np.zeros(len(self.followers))  # side of the last escape (+1 CCW), 0 = none yet
        self._escape_from = np.full(len(self.followers), -1)  # the robot it went around
        self._detour = np.zeros(len(self.followers), dtype=bool)  # the escape is a detour around stopped robots
        self._detour_held = np.zeros(len(self.followers), dtype=int)  # ticks a detour has been held still
        self._escape_work = False  # some robot is due to start an escape, or is escaping
        # per follower: the slot (distance, angle) for which the point where it comes out past the stopped
        # robots was computed, and that point (None: not within the horizon)
        self._exits: dict[int, tuple[tuple[float, float], np.ndarray | None]] = {}
        self._leader_pose = (0.0, 0.0, 0.0)  # as of the last control tick
        self.deadlock_escapes = 0
        self.n_actuators = {v.name: v.n_actuators for v in cfg.vehicles if v.enabled}
        self.actuator_gamma: dict[str, tuple[float, ...]] = {}  # latest valid per-actuator γ estimate
        self.last_rx: dict[str, float] = {}
        self.t_start_s = 0.0  # set by the runner when the loop starts
        self.paused = False  # operator pause: path time frozen
        self.queue: list[VehicleMessage] = []
        self.counters = CoordinatorCounters()

    def _slot_clearance_m(self, cbf: collision.CbfSettings) -> float:
        """How far a slot must be from a stopped robot for a survivor to sit on it (5 cm more than
        needed): the safety distance; the CBF's plus its margin; the impedance scheme's radius (it
        pushes the survivor off a slot closer than that)."""
        c = self.cfg.ftcc.collision
        need = 2 * max((v.limits.safety_radius_m for v in self.cfg.vehicles if v.kind == "ugv"), default=0.0)
        if c.cbf:
            need = max(need, cbf.safety_distance_m + cbf.margin_m)
        if c.impedance:
            need = max(need, self.imp_settings.radius_m)
        return need + 0.05

    # ------------------------------------------------------------------ FDD listener
    def on_message(self, msg: VehicleMessage, now_s: float) -> str | None:
        """Record a vehicle message. Returns ``"link_restored"`` when a vehicle removed for link loss
        is heard again (it stays removed: the operator decides whether it may rejoin, ``ctl rejoin``)."""
        event = None
        if msg.vehicle in self.n_actuators:
            last = self.last_rx.get(msg.vehicle, self.t_start_s)
            vs = self.state.vehicles.get(msg.vehicle)
            removed_for_link = vs is not None and vs.health == "removed" and vs.cause == supervisor.CAUSE_LINK_LOSS
            if removed_for_link and now_s - last > self.settings.link_timeout_s:
                event = "link_restored"
            self.last_rx[msg.vehicle] = now_s
        if isinstance(msg, FaultReport):
            self.counters.reports_received += 1
            if self.enabled:  # off: nobody screens them (the log has them); kept, they grew without bound
                self.queue.append(msg)
        return event

    def link_ages(self, now_s: float, among: Collection[str] | None = None) -> dict[str, float]:
        """Seconds since each vehicle (of ``among``; default: all) was last heard from (the start of
        the loop counts as heard)."""
        last, t0 = self.last_rx, self.t_start_s
        return {v: now_s - last.get(v, t0) for v in self.n_actuators if among is None or v in among}

    # ------------------------------------------------------------------ tick
    def control_tick(
        self,
        now_s: float,
        dt_s: float,
        follower_xy: np.ndarray,
        mocap_ages_s: Mapping[str, float],
        leader_pose: tuple[float, float, float],
        removals: Mapping[str, str] | None = None,
    ) -> tuple[supervisor.Decision, ...]:
        """One supervisor/re-planner/impedance step; returns this tick's decisions. ``removals``:
        followers the runner's own checks remove, with the cause (``geofence``, ``battery``)."""
        decisions: tuple[supervisor.Decision, ...] = ()
        self._leader_pose = leader_pose
        if self.enabled:
            screened = supervisor.screen_reports(
                self.queue,
                self.n_actuators,
                now_s,
                self.settings.max_report_age_s,
                future_tolerance_s=self.settings.future_tolerance_s,
            )
            self.queue = []
            self.counters.reports_valid += len(screened.valid)
            for rep in screened.valid:
                self.actuator_gamma[rep.vehicle] = rep.gamma
            for why, k in screened.rejected.items():
                self.counters.rejected[why] = self.counters.rejected.get(why, 0) + k
            followers = self._follower_set
            self.state, decisions = supervisor.supervisor_step(
                self.settings,
                self.state,
                now_s,
                screened.valid,
                self.link_ages(now_s, followers),
                {n: a for n, a in mocap_ages_s.items() if n in followers},
                dict(zip(self.followers, follower_xy, strict=False)),  # (2,) rows of follower_xy
                leader_pose,
                self.shapes,
                self.cost,
                leader_path=lambda: self.leader_path_ahead(leader_pose[:2]),
                removals=removals or {},
            )
        # paused: the mission (path time) stands still; the team holds where the reference stopped
        if not self.paused:
            self.rp_state = replanner.step(self.rp_state, self.state.worst_gamma, dt_s, self.rp_settings)
        if self.followers and self.cfg.ftcc.collision.impedance:  # off: the offsets stay zero, nothing to step
            imp_active = self._of_state()[0]  # read only
            self.imp_state = collision.impedance_step(self.imp_state, follower_xy, imp_active, dt_s, self.imp_settings)
        return decisions

    def readmit(
        self, name: str, now_s: float, follower_xy: np.ndarray, leader_pose: tuple[float, float, float]
    ) -> supervisor.Decision:
        """Take the removed follower ``name`` back into the team (:func:`supervisor.readmit`); its
        actuators start again from the last valid FDD report (the caller checked it was nominal)."""
        positions = {n: follower_xy[j] for j, n in enumerate(self.followers)}
        self.state, decision = supervisor.readmit(
            self.settings,
            self.state,
            now_s,
            name,
            positions,
            leader_pose,
            self.shapes,
            self.cost,
            leader_path=lambda: self.leader_path_ahead(leader_pose[:2]),
        )
        return decision

    # ------------------------------------------------------------------ queries
    def status(self, name: str) -> str:
        if name in self.state.vehicles:
            return self.state.status(name)
        return "nominal"

    def _of_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(active mask, slots array) of the current supervisor state; computed again only when the
        slot map or a follower's status changed (a new state object is mostly a report's sample)."""
        state = self.state
        if self._cached_for is not state:
            statuses = [self.status(n) for n in self.followers]
            if self._cached_key[0] is not state.slot_map or self._cached_key[1] != statuses:
                active = np.array([st not in ("removed", "hold") for st in statuses], dtype=bool)
                slots = np.zeros((len(self.followers), 2))
                for j, n in enumerate(self.followers):
                    s = state.slot_map.get(n)
                    if s is not None:
                        slots[j] = (s.distance_m, math.radians(s.angle_deg))
                self._cached = (active, slots)
                self._cached_key = (state.slot_map, statuses)
            self._cached_for = state
        return self._cached

    def active_mask(self) -> np.ndarray:
        """Followers that track a slot this tick (not removed, not on hold)."""
        return self._of_state()[0].copy()

    def removed(self) -> list[str]:
        return [n for n in self.followers if self.status(n) == "removed"]

    def slot(self, name: str) -> Slot | None:
        return self.state.slot_map.get(name)

    def slots_array(self) -> np.ndarray:
        """(n, 2) [distance_m, angle_rad] per follower (removed ones keep their last slot, unused)."""
        return self._of_state()[1].copy()

    def leader_path_ahead(self, leader_xy: tuple[float, float]) -> np.ndarray:
        """(k, 2) the leader's ground positions over the next ``CLEARANCE_HORIZON_S`` of path time,
        its planned path shifted to start where it is now."""
        s0 = self.rp_state.s_path_s
        ss = s0 + np.arange(0.0, self.CLEARANCE_HORIZON_S + 1e-9, self.CLEARANCE_SAMPLE_S)
        path = np.array([self.trajectory.at(float(t)).pos_m[:2] for t in ss])
        out: np.ndarray = path - path[0] + np.asarray(leader_xy, dtype=np.float64)
        return out

    def mission_time(self) -> float:
        return self.rp_state.s_path_s

    def leader_reference(self, traj: LeaderTrajectory) -> ReferenceSample:
        """The (possibly re-planned) leader reference at the current path time."""
        pos, vel, acc = replanner.reference_values(self.rp_state, traj.vectors, self.rp_settings)
        if self.paused:
            vel = acc = (0.0, 0.0, 0.0)
        return ReferenceSample(pos, vel, acc, traj.yaw_rad)

    def wheel_effectiveness(self) -> np.ndarray:
        """(n, 2) [right, left] effectiveness 1 − γ of each follower's wheels, for the wheel allocation.

        From the latest valid FDD report of every follower not removed; a wheel whose γ is within the
        healthy band (≤ ``nominal_gamma_max``, FDD noise) counts as 1, and no wheel counts as less than
        1 − γ̂ (a wheel worse than that means removal). Dividing a wheel's command by it makes a
        degraded robot move as commanded (within its wheel limit) instead of drifting: with one wheel
        at 55 %, a turn in place on the nominal model also drives the robot forward, which no
        avoidance filter working on the commanded motion can see.
        """
        out = self._wheels_healthy.copy()
        if not self.enabled:
            return out
        healthy, floor = self.settings.nominal_gamma_max, 1.0 - self.settings.gamma_hat
        for j, name in enumerate(self.followers):
            g = self.actuator_gamma.get(name)
            if g is None or len(g) != 2 or not (g[0] > healthy or g[1] > healthy) or self.status(name) == "removed":
                continue
            for w in range(2):
                if g[w] > healthy:
                    out[j, w] = max(1.0 - g[w], floor)
        return out

    def follower_offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """Impedance offsets of the followers' references: δ (n, 2) m and δ̇ (n, 2) m/s."""
        return self.imp_state.offset_m, self.imp_state.offset_rate_mps

    def filter_accelerations(self, pos: np.ndarray, vel: np.ndarray, u: np.ndarray) -> np.ndarray:
        """CBF safety filter on the MPC's accelerations (identity when the option is off).

        Deadlock escape: a robot that the filter has held (almost) still against its nominal input
        for ``DEADLOCK_S`` escapes. Its target is its slot; while a stopped robot (removed, on hold)
        sits on the slot, the point where the slot comes out past the stopped robots as the leader
        flies on (its planned path over ``CLEARANCE_HORIZON_S``), and it waits there (or where it is,
        when the slot does not come out within the horizon, or a moving robot sits on it).

        * Blocked by a stopped robot: a *detour*. The robots whose barriers overlap or leave a gap
          too narrow to pass (``DETOUR_AIM_SLACK_M`` on each side) form one obstacle with it; the
          robot goes around it on the side that needs the smaller turn from the direction of its
          target (the same side again for the same obstacle; the other side after a detour was held
          still for ``DEADLOCK_S``), at ``DETOUR_SPEED_MPS`` along the obstacle's edge as seen from
          where it is, until the straight way to its slot is clear of the stopped robots, it is
          within ``EXIT_REACHED_M`` of the point where its slot comes out, or ``DETOUR_MAX_S``.
          A fixed turn of the input for a fixed time (the escape below) did not get around: a robot
          behind a stopped one turned off for 2 s and drove back into it, one facing two stopped
          robots with a gap too narrow between them went back and forth between the two for the rest
          of the run, and a robot whose slot passed through a stopped one waited behind it for 17 s
          and then had to go around it (campaign seeds 1002, 1055 and 1026, cbf).
        * Blocked by a moving robot: its nominal input is turned by ``DEADLOCK_TURN_RAD`` for
          ``ESCAPE_S``, toward the side away from it (the same side again for the same robot).

        The filter still bounds every output, so this never weakens the guarantee.
        """
        if self.cbf is None:
            return u
        active = self._of_state()[0]  # read only
        limit = float(self.DEADLOCK_S * self.cfg.controller.rate_hz)
        u = np.ascontiguousarray(u)
        u_nom = u  # the escapes' inputs go into a copy
        if self._escape_work:  # a robot is due to escape, or escaping (as the last bookkeeping found)
            u_nom = u.copy()
            start = (self._stuck_ticks >= limit) & (self._escape_ticks == 0)
            self._escapes(pos, vel, u, u_nom, active, start)
        out = self.cbf.filter(pos, vel, u_nom, active)
        # a robot held still against its input counts towards an escape; a detour held still again (by a
        # moving robot, or in a corner) ends, and the next one around the same obstacle takes the other side
        self._escape_work = kernels.deadlock_bookkeeping(
            np.ascontiguousarray(vel), u, out, u_nom, active, self._detour,
            self._stuck_ticks, self._detour_held, self._escape_ticks, self._escape_sign, limit,
        )  # fmt: skip
        return out

    def _escapes(
        self, pos: np.ndarray, vel: np.ndarray, u: np.ndarray, u_nom: np.ndarray, active: np.ndarray, start: np.ndarray
    ) -> None:
        """Start, end and steer the deadlock escapes (see :meth:`filter_accelerations`): updates the
        escape state and writes the escaping robots' nominal inputs into ``u_nom``."""
        assert self.cbf is not None  # escapes exist only with the CBF filter
        rate = self.cfg.controller.rate_hz
        lx, ly, yaw = self._leader_pose
        slots = self.slots_array()
        goals = np.array([lx, ly]) + slots[:, :1] * np.stack([np.cos(yaw + slots[:, 1]), np.sin(yaw + slots[:, 1])], 1)
        reach = self.cbf.settings.safety_distance_m + self.cbf.settings.margin_m
        clear_r = reach + self.DETOUR_CLEAR_SLACK_M
        known = np.all(np.isfinite(pos), axis=1)
        stopped = ~active & known

        def others(i: int) -> np.ndarray:
            m = known.copy()
            m[i] = False
            return m

        def target(i: int) -> np.ndarray | None:
            """Where robot i heads for: its slot, the point where the slot comes out past the stopped
            robots sitting on it, or None: wait where it is."""
            if not self._slot_taken(i, pos, goals, reach):
                return np.asarray(goals[i])
            sitting = stopped & (np.hypot(*(pos - goals[i]).T) < reach)
            sitting[i] = False
            if not sitting.any():
                return None  # a moving robot is on it: it will leave
            key = (float(slots[i, 0]), float(slots[i, 1]))
            if i not in self._exits or self._exits[i][0] != key:
                self._exits[i] = (key, self._slot_exit(slots[i], pos[others(i) & stopped], clear_r))
            exit_xy = self._exits[i][1]
            if exit_xy is None or float(np.hypot(*(exit_xy - pos[i]))) < self.EXIT_REACHED_M:
                return None
            return exit_xy

        for i in map(int, np.flatnonzero(start)):
            d = np.hypot(*(pos - pos[i]).T)
            d[i] = np.inf
            j = int(np.argmin(d))
            tgt = target(i)
            if tgt is None or float(np.hypot(*(tgt - pos[i]))) < self.EXIT_REACHED_M:
                continue  # wait: its slot is taken, or it is (almost) where it is going
            if stopped[j]:
                members = self._obstacle_of(j, pos, others(i), reach)
                key = int(members.min())
                if self._escape_from[i] != key or self._escape_sign[i] == 0.0:
                    lo, hi = self._shadow(i, pos, tgt, members, reach + self.DETOUR_AIM_SLACK_M)
                    self._escape_sign[i] = 1.0 if hi <= -lo else -1.0  # the smaller turn
                    self._escape_from[i] = key
                self._detour[i] = True
                self._detour_held[i] = 0
                self._escape_ticks[i] = round(self.DETOUR_MAX_S * rate)
            else:
                # go around it on the side on which the turned input gains distance; the side is kept for
                # the whole escape, and for the next one around the same robot (chosen afresh each tick, it
                # chattered between the two sides when the input pointed straight at the robot, and the
                # unicycle only turned in place)
                if self._escape_from[i] != j or self._escape_sign[i] == 0.0:
                    away = (pos[i] - pos[j]) / max(float(d[j]), 1e-9)
                    perp = np.array([-u[i, 1], u[i, 0]])
                    self._escape_sign[i] = 1.0 if float(away @ perp) >= 0 else -1.0
                    self._escape_from[i] = j
                self._detour[i] = False
                self._escape_ticks[i] = round(self.ESCAPE_S * rate)
            self.deadlock_escapes += 1
        targets: dict[int, np.ndarray] = {}
        for i in map(int, np.flatnonzero((self._escape_ticks > 0) & active & self._detour)):
            # a detour ends when the way to the slot is clear, at the point where the slot comes out, or
            # when there is nothing to go for (it waits)
            tgt = target(i)
            at_slot = tgt is not None and not self._slot_taken(i, pos, goals, reach)  # heading for the slot itself
            if tgt is None or (at_slot and self._way_clear(i, pos, goals[i], stopped, clear_r)):
                self._escape_ticks[i] = 0
            else:
                targets[i] = tgt
        escaping = (self._escape_ticks > 0) & active
        for i in map(int, np.flatnonzero(escaping)):
            if self._detour[i]:
                tgt = targets[i]
                members = self._obstacle_of(int(self._escape_from[i]), pos, others(i), reach)
                lo, hi = self._shadow(i, pos, tgt, members, reach + self.DETOUR_AIM_SLACK_M)
                g = tgt - pos[i]
                aim = math.atan2(g[1], g[0]) + (hi if self._escape_sign[i] > 0 else lo)
                speed_i = min(self.DETOUR_SPEED_MPS, 0.5 * float(np.hypot(*g)))  # slows down at a target point
                v_des = speed_i * np.array([math.cos(aim), math.sin(aim)])
                u_nom[i] = (v_des - vel[i]) / self.DETOUR_TAU_S
            else:
                turn = self._escape_sign[i] * self.DEADLOCK_TURN_RAD
                c, s_ = math.cos(turn), math.sin(turn)
                u_nom[i] = (c * u[i, 0] - s_ * u[i, 1], s_ * u[i, 0] + c * u[i, 1])

    def _slot_exit(self, slot: np.ndarray, stopped_xy: np.ndarray, clear_m: float) -> np.ndarray | None:
        """Where the slot (distance_m, angle_rad) first comes out ``clear_m`` from every stopped robot
        (m, 2) as the leader flies on along its planned path (``leader_path_ahead``, leader's heading
        kept); None when it does not within the horizon."""
        lx, ly, yaw = self._leader_pose
        path = self.leader_path_ahead((lx, ly))
        off = float(slot[0]) * np.array([math.cos(yaw + float(slot[1])), math.sin(yaw + float(slot[1]))])
        ahead = path + off
        if stopped_xy.shape[0] == 0:
            return np.asarray(ahead[0])
        dmin = np.hypot(*(ahead[:, None, :] - stopped_xy[None, :, :]).transpose(2, 0, 1)).min(axis=1)
        ok = np.flatnonzero(dmin >= clear_m)
        return np.asarray(ahead[ok[0]]) if ok.size else None

    @staticmethod
    def _slot_taken(i: int, pos: np.ndarray, goals: np.ndarray, reach: float) -> bool:
        """Another robot is within ``reach`` of robot i's slot."""
        return bool(np.min(np.hypot(*(np.delete(pos, i, axis=0) - goals[i]).T), initial=np.inf) < reach)

    def _obstacle_of(self, j: int, pos: np.ndarray, candidates: np.ndarray, reach: float) -> np.ndarray:
        """Indices of the robots (of the mask ``candidates``) joined to robot j: a chain of them, each
        closer to the next than a robot can pass between (its barrier on both sides plus the detour's
        slack)."""
        gap = 2 * (reach + self.DETOUR_AIM_SLACK_M)
        members, frontier = {j}, [j]
        idx = np.flatnonzero(candidates)
        while frontier:
            k = frontier.pop()
            near = idx[np.hypot(*(pos[idx] - pos[k]).T) < gap]
            for m in near:
                if int(m) not in members:
                    members.add(int(m))
                    frontier.append(int(m))
        return np.array(sorted(members), dtype=int)

    @staticmethod
    def _shadow(i: int, pos: np.ndarray, goal: np.ndarray, members: np.ndarray, radius: float) -> tuple[float, float]:
        """The obstacle ``members`` (discs of ``radius``) as seen from robot i, in angles from the direction
        of its slot (rad): the interval around 0 covered by the discs in the way (those overlapping one
        another from the one on the straight line; nearer than the slot). (0, 0) when none is in the way.
        A disc is never taken larger than its distance to the slot (the slot itself stays in view)."""
        g = goal - pos[i]
        dist_goal = float(np.hypot(*g))
        heading = math.atan2(g[1], g[0])
        spans = []
        for k in members:
            b = pos[k] - pos[i]
            dk = float(np.hypot(*b))
            r = min(radius, float(np.hypot(*(pos[k] - goal))) - 1e-3)
            if r <= 0 or dk - r >= dist_goal:
                continue  # beyond the slot: not in the way
            beta = math.remainder(math.atan2(b[1], b[0]) - heading, math.tau)
            alpha = math.asin(min(1.0, r / max(dk, 1e-9)))
            spans.append((beta - alpha, beta + alpha))
        lo = hi = 0.0
        grown = True
        while grown:  # the union of the spans connected to the direction of the slot
            grown = False
            for a, b in spans:
                if a <= hi and b >= lo and (a < lo or b > hi):
                    lo, hi, grown = min(lo, a), max(hi, b), True
        if not any(a <= 0.0 <= b for a, b in spans):
            return 0.0, 0.0
        return max(lo, -math.pi), min(hi, math.pi)

    @staticmethod
    def _way_clear(i: int, pos: np.ndarray, goal: np.ndarray, stopped: np.ndarray, radius: float) -> bool:
        """The straight way from robot i to its slot keeps ``radius`` from every stopped robot (less for a
        stopped robot nearer the slot, or the robot, than that: the way is blocked only if it gets
        closer to it than both its ends)."""
        p, g = pos[i], goal
        seg = g - p
        L2 = float(seg @ seg)
        for k in np.flatnonzero(stopped):
            if k == i:
                continue
            t = 0.0 if L2 < 1e-12 else min(1.0, max(0.0, float((pos[k] - p) @ seg) / L2))
            closest = float(np.hypot(*(p + t * seg - pos[k])))
            ends = min(float(np.hypot(*(g - pos[k]))), float(np.hypot(*(p - pos[k]))))
            if closest < min(radius, ends) - 1e-3:
                return False
        return True

    def summary_counters(self) -> dict[str, Any]:
        c = self.counters
        out: dict[str, Any] = {
            "reports_received": c.reports_received,
            "reports_valid": c.reports_valid,
            "reports_rejected": dict(c.rejected),
            "replanner": {"mode": self.rp_settings.mode, "gamma": self.rp_state.gamma},
        }
        if self.cbf is not None:
            out["cbf_fallbacks"] = self.cbf.fallback_count
            out["cbf_exact"] = self.cbf.exact_count  # filter calls that needed no QP solve
            out["deadlock_escapes"] = self.deadlock_escapes
        return out
