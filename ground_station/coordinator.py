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
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .config import ExperimentConfig, settings_from_dict
from .ftcc import collision, replanner, supervisor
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

    def __init__(self, cfg: ExperimentConfig, follower_names: list[str], leader_name: str) -> None:
        self.cfg = cfg
        f = cfg.ftcc
        self.enabled = f.enabled
        self.followers = list(follower_names)
        self.leader = leader_name
        self.settings: supervisor.SupervisorSettings = settings_from_dict(
            supervisor.SupervisorSettings, f.supervisor, "ftcc.supervisor", supervisor.SupervisorSettings()
        )
        self.shapes = ShapeLibrary.from_config(
            {n: [[s.distance_m, s.angle_deg] for s in shape] for n, shape in cfg.formation.shapes.items()}
        )
        initial = {
            n: Slot(cfg.formation.followers[n].distance_m, cfg.formation.followers[n].angle_deg) for n in self.followers
        }
        self.state = supervisor.initial_state(self.settings, self.followers, self.shapes, initial)
        self.cost: Any = f.assignment_cost
        self.rp_settings = replanner.ReplannerSettings(mode=f.replanner.mode)
        self.rp_state = replanner.ReplannerState()
        self.imp_settings: collision.ImpedanceSettings = settings_from_dict(
            collision.ImpedanceSettings,
            f.collision.impedance_settings,
            "ftcc.collision.impedance_settings",
            collision.ImpedanceSettings(),
        )
        self.imp_state = collision.ImpedanceState.zeros(len(self.followers))
        self.cbf: collision.CbfFilter | None = None
        if f.collision.cbf and self.followers:
            cbf_settings: collision.CbfSettings = settings_from_dict(
                collision.CbfSettings, f.collision.cbf_settings, "ftcc.collision.cbf_settings", collision.CbfSettings()
            )
            self.cbf = collision.CbfFilter(len(self.followers), cbf_settings)
        self._stuck_ticks = np.zeros(len(self.followers), dtype=int)
        self._was_stuck = np.zeros(len(self.followers), dtype=bool)
        self.deadlock_escapes = 0
        self.n_actuators = {v.name: v.n_actuators for v in cfg.vehicles if v.enabled}
        self.last_rx: dict[str, float] = {}
        self.t_start_s = 0.0  # set by the runner when the loop starts
        self.paused = False  # operator pause: path time frozen
        self.queue: list[VehicleMessage] = []
        self.counters = CoordinatorCounters()

    # ------------------------------------------------------------------ FDD listener
    def on_message(self, msg: VehicleMessage, now_s: float) -> str | None:
        """Record a vehicle message. Returns ``"link_restored"`` when a vehicle removed for link loss
        is heard again (it stays removed: the operator decides whether it may rejoin)."""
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
            self.queue.append(msg)
        return event

    def link_ages(self, now_s: float) -> dict[str, float]:
        """Seconds since each vehicle was last heard from (the start of the loop counts as heard)."""
        return {v: now_s - self.last_rx.get(v, self.t_start_s) for v in self.n_actuators}

    # ------------------------------------------------------------------ tick
    def control_tick(
        self,
        now_s: float,
        dt_s: float,
        follower_xy: np.ndarray,
        mocap_ages_s: Mapping[str, float],
        leader_pose: tuple[float, float, float],
    ) -> tuple[supervisor.Decision, ...]:
        """One supervisor/re-planner/impedance step; returns this tick's decisions."""
        decisions: tuple[supervisor.Decision, ...] = ()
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
            for why, k in screened.rejected.items():
                self.counters.rejected[why] = self.counters.rejected.get(why, 0) + k
            positions = {n: follower_xy[j] for j, n in enumerate(self.followers)}
            ages = {n: a for n, a in mocap_ages_s.items() if n in self.followers}
            self.state, decisions = supervisor.supervisor_step(
                self.settings,
                self.state,
                now_s,
                screened.valid,
                {n: a for n, a in self.link_ages(now_s).items() if n in self.followers},
                ages,
                positions,
                leader_pose,
                self.shapes,
                self.cost,
            )
        # paused: the mission (path time) stands still; the team holds where the reference stopped
        if not self.paused:
            self.rp_state = replanner.step(self.rp_state, self.state.worst_gamma, dt_s, self.rp_settings)
        if self.followers:
            imp_active = (
                self.active_mask() if self.cfg.ftcc.collision.impedance else np.zeros(len(self.followers), bool)
            )
            self.imp_state = collision.impedance_step(self.imp_state, follower_xy, imp_active, dt_s, self.imp_settings)
        return decisions

    # ------------------------------------------------------------------ queries
    def status(self, name: str) -> str:
        if name in self.state.vehicles:
            return self.state.status(name)
        return "nominal"

    def active_mask(self) -> np.ndarray:
        """Followers that track a slot this tick (not removed, not on hold)."""
        return np.array([self.status(n) not in ("removed", "hold") for n in self.followers], dtype=bool)

    def removed(self) -> list[str]:
        return [n for n in self.followers if self.status(n) == "removed"]

    def slot(self, name: str) -> Slot | None:
        return self.state.slot_map.get(name)

    def slots_array(self) -> np.ndarray:
        """(n, 2) [distance_m, angle_rad] per follower (removed ones keep their last slot, unused)."""
        out = np.zeros((len(self.followers), 2))
        for j, n in enumerate(self.followers):
            s = self.state.slot_map.get(n)
            if s is not None:
                out[j] = (s.distance_m, math.radians(s.angle_deg))
        return out

    def mission_time(self) -> float:
        return self.rp_state.s_path_s

    def leader_reference(self, traj: LeaderTrajectory) -> ReferenceSample:
        """The (possibly re-planned) leader reference at the current path time."""

        def ref_fn(s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            r = traj.at(s)
            return np.array(r.pos_m), np.array(r.vel_mps), np.array(r.acc_mps2)

        pos, vel, acc = replanner.reference(self.rp_state, ref_fn, self.rp_settings)
        if self.paused:
            vel, acc = np.zeros(3), np.zeros(3)
        return ReferenceSample(
            (float(pos[0]), float(pos[1]), float(pos[2])),
            (float(vel[0]), float(vel[1]), float(vel[2])),
            (float(acc[0]), float(acc[1]), float(acc[2])),
            traj.yaw_rad,
        )

    def follower_offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """Impedance offsets of the followers' references: δ (n, 2) m and δ̇ (n, 2) m/s."""
        return self.imp_state.offset_m, self.imp_state.offset_rate_mps

    def filter_accelerations(self, pos: np.ndarray, vel: np.ndarray, u: np.ndarray) -> np.ndarray:
        """CBF safety filter on the MPC's accelerations (identity when the option is off).

        Deadlock escape: a robot that the filter has held (almost) still against its nominal
        input for ``DEADLOCK_S`` gets its nominal input turned by ``DEADLOCK_TURN_RAD``, toward the
        side away from its nearest neighbour, until it moves again. The filter still bounds every
        output, so this never weakens the guarantee.
        """
        if self.cbf is None:
            return u
        active = self.active_mask()
        stuck = self._stuck_ticks >= self.DEADLOCK_S * self.cfg.controller.rate_hz
        u_nom = u.copy()
        for i in np.flatnonzero(stuck):
            # turn away from the nearest other robot: the side on which the turned input gains distance
            d = np.hypot(*(pos - pos[i]).T)
            d[i] = np.inf
            j = int(np.argmin(d))
            away = (pos[i] - pos[j]) / max(float(d[j]), 1e-9)
            perp = np.array([-u[i, 1], u[i, 0]])
            turn = self.DEADLOCK_TURN_RAD if float(away @ perp) >= 0 else -self.DEADLOCK_TURN_RAD
            c, s_ = math.cos(turn), math.sin(turn)
            u_nom[i] = (c * u[i, 0] - s_ * u[i, 1], s_ * u[i, 0] + c * u[i, 1])
        out = self.cbf.filter(pos, vel, u_nom, active)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        held = np.hypot(*(out - u).T) > 0.5 * np.maximum(np.hypot(u[:, 0], u[:, 1]), 1e-3)
        blocked = active & (speed < 0.03) & held & (np.hypot(u[:, 0], u[:, 1]) > 0.05)
        self._stuck_ticks = np.where(blocked, self._stuck_ticks + 1, np.where(speed > 0.06, 0, self._stuck_ticks))
        self.deadlock_escapes += int(np.count_nonzero(stuck & ~self._was_stuck))
        self._was_stuck = stuck
        return out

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
            out["deadlock_escapes"] = self.deadlock_escapes
        return out
