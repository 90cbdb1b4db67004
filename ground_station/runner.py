"""The fixed-rate loop: one experiment from config to run directory.

One tick at the UAV inner rate (``controller.rate_hz × controller.uav_inner_multiple``):

1. lockstep only: the simulated world advances one inner period (physics, then mocap sampling);
2. the newest mocap frame updates the pose tracker;
3. every ``uav_inner_multiple``-th tick (the control tick, ``controller.rate_hz``): the leader's
   reference, the LQR outer loop, the followers' slot references, the batched MPC → FL → wheel
   setpoints, sent to each UGV;
4. every tick: the UAV inner SMC → four PWM, sent to the UAV;
5. after the commands: vehicle reports are drained from the transports (FDD reports, heartbeats:
   the supervisor's state for the next control tick), then the tick's log records are written.

Commands are clamped to the configured limits once more just before they are sent; on exit, on
error and on interrupt every vehicle gets a :class:`~ground_station.messages.StopCommand`.
"""

from __future__ import annotations

import contextlib
import gc
import heapq
import logging
import math
import os
import resource
import select
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from drivers import background_io
from drivers.base import DriverContext, MocapSource, Transport
from drivers.codec import CodecContext
from drivers.loopback import LoopbackMedium
from drivers.registry import make_mocap_source, make_transport
from sim_backends import kernels as sim_kernels
from sim_backends.fleet import vehicle_ports, world_from_config
from sim_backends.world import SimWorld

from . import rejoin, tracker_kernel
from .arming import arm_vehicles
from .battery import BatteryLimits, BatteryWatch
from .clock import Clock, MonotonicClock, SimClock
from .config import ConfigError, ExperimentConfig, UavVehicleConfig, UgvVehicleConfig, mpc_settings, uav_gains
from .control import kernels as ugv_kernels
from .control import uav as uavc
from .control import uav_kernel
from .control import ugv as ugvc
from .coordinator import TeamCoordinator
from .estimation import BodyEstimate, PoseTracker
from .ftcc import kernels as ftcc_kernels
from .ftcc.supervisor import loss_cause
from .gc_pauses import GcWatch
from .geofence import Geofence
from .messages import (
    STOP_REASONS,
    ArmAck,
    Command,
    FaultReport,
    Heartbeat,
    LinkReport,
    MocapFrame,
    MotorPwmCommand,
    StopAck,
    StopCommand,
    StopReason,
    Telemetry,
    WheelSpeedCommand,
)
from .persistence import Persistence
from .rt_priority import (
    SchedulingOutcome,
    apply_scheduling,
    cpus_problem,
    pin_threads,
    process_thread_ids,
    restore_scheduling,
)
from .runlog import RunLog
from .series import Column, SpillStore
from .termination import Terminated
from .trajectory import LeaderTrajectory

log = logging.getLogger(__name__)

PRESTART_DRAIN_S = 0.02
"""Real time: the last read of the reports before the loop's start is this long before it [s]."""
TIMING_FILE = "timing.f64"
"""Per-tick loop figures of a run (:attr:`ExperimentRunner.tick_ms` …), in the run directory."""


class PreflightRefused(RuntimeError):
    """Preflight said no-go (or the operator declined); the message is the go/no-go table."""


LEADER_ALT_ERROR_ABORT_M = 0.5
"""In flight (3 s after the take-off), the leader this far [m] from its altitude reference …"""
LEADER_ALT_ERROR_ABORT_S = 1.0
"""… for this long [s] aborts the mission (the flights here stay within 1 mm; a crash is metres)."""


class StartRefused(RuntimeError):
    """The run was refused before anything was started or opened (its vehicles are another run's)."""


class FleetStartError(StartRefused):
    """The spawned simulated fleet did not start (a port in use, a child that died): nothing moved."""


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles in degrees wrapped to [−180, 180)."""
    out: np.ndarray = (a + 180.0) % 360.0 - 180.0
    return out


def min_separation_m(xy: list[list[float]]) -> float:
    """The smallest distance between two of the points ``xy`` (at least two rows x, y [m]).

    The same float as the smallest off-diagonal entry of ``np.linalg.norm(p[:, None] - p[None], axis=2)``
    (each distance √(dx² + dy²), its sum and root rounded once; √ is monotonic, so the root of the
    smallest square), NaN if a coordinate is NaN (numpy's ``min``); without numpy's per-call cost
    (1 + 6 robots: ≈ 4 µs instead of ≈ 30 µs).
    """
    squares = []
    for i, (xi, yi) in enumerate(xy):
        for xj, yj in xy[i + 1 :]:
            dx, dy = xi - xj, yi - yj
            squares.append(dx * dx + dy * dy)
    if math.isnan(sum(squares)):  # a NaN square (squares are never negative: no inf − inf here)
        return math.nan
    return math.sqrt(min(squares))


class Series:
    """Time series recorded at the control rate for the summary and the figures.

    Columns of :mod:`ground_station.series`: bounded memory (older rows spilled to ``series.f64`` in the
    run directory); read them (``np.asarray``) after :meth:`finish`.
    """

    def __init__(self, run_dir: Path, background: bool = True) -> None:
        self.store = SpillStore(run_dir / "series.f64", background=background)
        self.t = self.store.column()
        self.pwm = self.store.column(4)
        self.min_sep = self.store.column()
        self.pos: dict[str, Column] = {}  # (x, y, z) m
        self.speed: dict[str, Column] = {}  # ground speed m/s
        self.ref: dict[str, Column] = {}  # (x, y, z) m: leader reference, followers' slots
        self.form_dist: dict[str, Column] = {}
        self.form_angle: dict[str, Column] = {}
        self.slot_err: dict[str, Column] = {}
        self.wheels: dict[str, Column] = {}  # (right, left) rad/s

    def of(self, table: dict[str, Column], name: str, width: int = 1) -> Column:
        col = table.get(name)
        if col is None:
            col = table[name] = self.store.column(width)
        return col

    def finish(self) -> None:
        """Stop recording; every column can be read whole from now on.

        A control tick that an interrupt (Ctrl-C, SIGTERM) or an error cut inside :meth:`ExperimentRunner._record`
        leaves the columns it had reached one row longer than the rest: that row is dropped from them,
        so that every series holds the same control ticks (the summary and figures pair them)."""
        self.store.finish()
        lengths = [len(c) for c in self.store.columns if len(c)]
        if lengths and max(lengths) - min(lengths) == 1:
            for c in self.store.columns:
                c.truncate(min(lengths))


@dataclass
class CommandLimits:
    """Extremes of everything sent, checked against the configured limits in the summary."""

    pwm_min: float = math.inf
    pwm_max: float = -math.inf
    wheel_abs_max: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class _TickChannels:
    """The log channels (:meth:`RunLog.channel` ids) of the records every tick or control tick writes,
    looked up once (see :meth:`ExperimentRunner._make_tick_channels`)."""

    tick: int  # /tick
    mocap: int  # /mocap
    leader_reference: int  # /reference/<leader>
    followers: list[tuple[int, int]]  # per follower (ExperimentRunner.fnames): /formation/<f>, /reference/<f>
    estimate: int  # /estimate
    poses: list[tuple[int, int]]  # per vehicle of ExperimentRunner.body_of: /pose/<vehicle>, its rigid body


def command_limits(cfg: ExperimentConfig) -> dict[str, tuple[float, float]]:
    """Per vehicle, the (low, high) bound of its commands: PWM range (UAV) or ±wheel speed (UGV)."""
    out: dict[str, tuple[float, float]] = {}
    for v in cfg.vehicles:
        if isinstance(v, UavVehicleConfig):
            out[v.name] = (v.limits.pwm_min, v.limits.pwm_max)
        else:
            out[v.name] = (-v.limits.wheel_speed_radps, v.limits.wheel_speed_radps)
    return out


def clamp_command(cmd: Command, limits: dict[str, tuple[float, float]]) -> Command:
    """Last line of defence: clamp a command to its vehicle's configured limits (NaN → safe value:
    ``pwm_min`` for a motor, 0 for a wheel)."""
    lo, hi = limits[cmd.vehicle]
    if isinstance(cmd, MotorPwmCommand):
        p = cmd.pwm
        if all(lo <= x <= hi for x in p):  # the common case: the controller already clamped
            return cmd
        pwm = tuple(lo if not math.isfinite(x) else min(max(x, lo), hi) for x in p)
        return MotorPwmCommand(cmd.vehicle, cmd.t_s, (pwm[0], pwm[1], pwm[2], pwm[3]), cmd.seq)
    if isinstance(cmd, WheelSpeedCommand):
        r, lft = cmd.right_radps, cmd.left_radps
        if lo <= r <= hi and lo <= lft <= hi:
            return cmd

        def c(x: float) -> float:
            return 0.0 if not math.isfinite(x) else min(max(x, lo), hi)

        return WheelSpeedCommand(cmd.vehicle, cmd.t_s, c(r), c(lft), cmd.seq)
    return cmd


def _usage_since(ru0: resource.struct_rusage | None) -> dict[str, float]:
    """What the loop thread's ``getrusage`` counted since ``ru0`` (None: lockstep, nothing): system
    CPU time [ms] (the kernel's share of the tick: syscalls, page faults, network work done in its
    context), minor and major page faults, voluntary waits (the interpreter lock, a blocking call)
    and involuntary preemptions."""
    if ru0 is None:
        return {}
    ru = resource.getrusage(resource.RUSAGE_THREAD)
    return {
        "sys_ms": round((ru.ru_stime - ru0.ru_stime) * 1e3, 3),
        "minor_faults": ru.ru_minflt - ru0.ru_minflt,
        "major_faults": ru.ru_majflt - ru0.ru_majflt,
        "waits": ru.ru_nvcsw - ru0.ru_nvcsw,
        "preempted": ru.ru_nivcsw - ru0.ru_nivcsw,
    }


class ExperimentRunner:
    """Builds drivers, the simulated world (lockstep) and the controllers; runs; writes the results."""

    def __init__(
        self,
        cfg: ExperimentConfig,
        run_dir: Path,
        clock: Clock | None = None,
        progress: Callable[[float, float], None] | None = None,
        config_path: Path | None = None,
        overrides: list[str] | None = None,
        drivers: tuple[MocapSource, dict[str, Transport]] | None = None,
        liveview: Any = None,
    ) -> None:
        self.cfg = cfg
        self.config_path = config_path
        self.overrides = list(overrides or [])
        self.fleet: dict[str, tuple[subprocess.Popen[bytes], Any]] = {}
        self.control: Any = None  # control_channel.ControlServer in real-time runs
        self.operator_queue: deque[Any] = deque()  # commands from the terminal's keys (thread-safe append)
        self.landing_since: float | None = None
        self.landing_from_z: float | None = None  # the leader's altitude when its landing began [m]
        self.landing_reason: tuple[StopReason, str] = ("operator", "landed on operator request")
        self.locks: Any = None  # preflight.IdLocks held for the run
        self.preflight_started: float | None = None
        self.on_preflight: Callable[[str], None] | None = None  # shows the go/no-go table
        self.confirm: Callable[[], bool] | None = None  # asks the operator; None = no confirmation (--yes)
        self.shadow = cfg.realtime.shadow
        self.forward = [v.name for v in cfg.vehicles if v.enabled and v.forward_mocap]
        # rigid body name → the id the vehicle is tracked under (mapping by name, when configured)
        self.by_name = {v.rigid_body_name: v.rigid_body_id for v in cfg.vehicles if v.enabled and v.rigid_body_name}
        self._ids_by_name = set(self.by_name.values())
        self.show_status = False  # keep last_command for the operator's status table
        self._tick_started: tuple[int, float | None] = (-1, None)
        self._last_tick_start = -math.inf  # clock time the previous tick started (mocap-synchronised ticks)
        self._loop_thread: int | None = None
        self._stall_stop = threading.Event()
        self.stalls: list[dict[str, Any]] = []
        self.scheduling: SchedulingOutcome | None = None  # real time: what rt_priority did
        # real time: the loop thread's kernel id, and every Python thread's (id → name), to read a system
        # trace by (tools.bench.sched_trace)
        self.loop_native_id: int | None = None
        self.thread_names: dict[int, str] = {}
        self.gc_watch: GcWatch | None = None  # real time: garbage-collector pauses
        self.last_command: dict[str, str] = {}
        self.run_dir = run_dir
        run_dir.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        self.lockstep = cfg.mode == "lockstep"
        if not self.lockstep:  # CPUs of another machine: refused before anything is opened or started
            sc = cfg.realtime.scheduling
            pins = [("cpus", sc.cpus)] + ([("fleet_cpus", sc.fleet_cpus)] if cfg.realtime.spawn_fleet else [])
            issues = [(f"realtime.scheduling.{k}", why) for k, v in pins if (why := cpus_problem(v))]
            if issues:
                raise ConfigError(issues)
        self.inner_dt = 1.0 / cfg.inner_rate_hz
        self.outer_dt = 1.0 / cfg.controller.rate_hz
        self.multiple = cfg.controller.uav_inner_multiple
        self.wall = MonotonicClock()  # for measuring compute time only; never drives the loop
        # Every compiled kernel, before any loop and before t = 0 is placed: on a machine without
        # numba's cache the first compile takes ≈ 25 s, which would otherwise eat a spawned fleet's
        # start delay; the simulator's too, so that the fleet's processes find them in the cache.
        ugv_kernels.warm_up()
        ftcc_kernels.warm_up()
        tracker_kernel.warm_up()
        uav_kernel.warm_up()
        sim_kernels.warm_up()
        self.clock: Clock
        if self.lockstep:
            self.sim_clock = SimClock(1.0 / cfg.simulation.physics_rate_hz)
            self.clock = clock or self.sim_clock
        else:
            # With a spawned fleet, t = 0 lies start_delay_s ahead: the children start meanwhile, and the
            # loop, the world's fault schedule and the mission all begin at the same t = 0, as in lockstep.
            rt = cfg.realtime
            delay_s = rt.start_delay_s + (rt.preflight.window_s + 2.0 if rt.preflight.enabled else 0.0)
            delay_ns = int(delay_s * 1e9) if rt.spawn_fleet else 0
            self.clock = clock or MonotonicClock(epoch_ns=time.monotonic_ns() + delay_ns)
        self.liveview = liveview  # liveview.LiveView (started by the caller), or None
        self.log = RunLog(
            run_dir,
            mcap=cfg.outputs.mcap,
            sink=liveview.publish_event if liveview is not None else None,
            background=not self.lockstep,  # lockstep: no deadline, no writer threads (they only cost)
        )
        # whole or not at all (a crash while writing it would leave a run that replay cannot read)
        part = run_dir / "config.json.part"
        part.write_text(cfg.model_dump_json(indent=1) + "\n")
        part.replace(run_dir / "config.json")
        self.medium = LoopbackMedium()
        self.world: SimWorld | None = None
        self.mocap: MocapSource
        self.transports: dict[str, Transport] = {}
        if drivers is not None:  # replay: recorded mocap and reports, no world
            self.mocap, self.transports = drivers
        else:
            self.world = self._build_world() if self.lockstep else None
            ctx_base = DriverContext(clock=self.clock, run_dir=run_dir, medium=self.medium, world=self.world)
            self.mocap = make_mocap_source(cfg.mocap.source, ctx_base)
            for i, v in enumerate(cfg.vehicles):
                if not v.enabled:
                    continue
                ctx = DriverContext(
                    self.clock, run_dir, self.medium, self.world, CodecContext(v.name, v.kind, i), events=self.log.event
                )
                self.transports[v.name] = make_transport(v.transport, v.name, ctx)

        # controllers
        leader = cfg.leader
        assert isinstance(leader, UavVehicleConfig)
        self.leader_name = leader.name
        self.uav_params = leader.quadrotor_params()
        self.uav_design = uavc.design(self.uav_params, uav_gains(cfg), self.outer_dt, self.inner_dt)
        self.uav_state = uavc.initial_state(self.uav_params)
        self.followers = [v for v in cfg.followers if isinstance(v, UgvVehicleConfig)]
        self.fnames = [v.name for v in self.followers]
        # the followers' transports that can hold a control tick's writes (Transport.hold_writes)
        self._follower_transports = [
            tr
            for name in self.fnames
            if (tr := self.transports.get(name)) is not None and type(tr).hold_writes is not Transport.hold_writes
        ]
        self.ugv_params = tuple(v.unicycle_params() for v in self.followers)
        self.mpc = ugvc.FormationMpc(mpc_settings(cfg), max(1, len(self.followers)))  # compiles its kernel
        self.fl_state = ugvc.FlState.zeros(len(self.followers))
        self.fl_settings = ugvc.FlSettings(xi_min_mps=cfg.controller.xi_min_mps)
        self.limits = command_limits(cfg)
        self.coord = TeamCoordinator(cfg, self.fnames, leader.name)
        self._follower_ids = [v.rigid_body_id for v in self.followers]
        self.slots = self.coord.slots_array()
        self.active = self.coord.active_mask()
        self.leader_hold_xyz: tuple[float, float, float] | None = None
        self.aborted = False
        self.loop_started = False  # the tick loop was entered (what an error before it left unmoved)
        gf = cfg.safety.geofence
        self.fence = Geofence.from_config(gf) if gf is not None else None
        if gf is not None and liveview is not None:
            liveview.set_geofence(gf.x_m, gf.y_m, gf.z_max_m)
        self.fence_held: set[str] = set()  # followers whose reference is held at the fence's margin now
        self.fence_breaches: list[dict[str, Any]] = []  # vehicle, t_s, bound: for summary.json
        self.fence_holds: dict[str, int] = {}  # follower → times its reference began to be held
        self._outside = Persistence(gf.confirm_s if gf is not None else 0.0)  # vehicles outside, since when
        # followers to be removed at the next control tick by the runner's own checks (battery), and why
        self._removals: dict[str, StopReason] = {}
        self.rejoining: dict[str, tuple[float, float]] = {}  # follower → (rejoin asked, last arm request sent)
        self._acks_logged: dict[str, ArmAck] = {}  # the arm answers already recorded, per vehicle
        limits = {v.name: v.battery for v in cfg.vehicles if v.enabled and v.battery is not None}
        self.battery = (
            BatteryWatch({n: BatteryLimits(b.warn_v, b.critical_v, b.confirm_s) for n, b in limits.items()})
            if limits
            else None
        )
        self.ref = uavc.UavReference((0.0, 0.0, 0.0))
        self.trajectory = LeaderTrajectory(cfg.trajectory, (leader.initial_pose.x_m, leader.initial_pose.y_m))
        body_ids = [v.rigid_body_id for v in cfg.vehicles if v.enabled]
        self.body_of = {v.name: v.rigid_body_id for v in cfg.vehicles if v.enabled}
        e = cfg.controller.estimator
        self.tracker = PoseTracker(
            body_ids,
            e.alpha,
            e.beta,
            e.gate_m if e.gate_m is not None else math.inf,
            math.radians(e.gate_deg) if e.gate_deg is not None else math.inf,
        )
        self._leader_body = self.body_of[self.leader_name]
        self._name_of_body = {b: name for name, b in self.body_of.items()}
        self._outlier_event_t: dict[str, float] = {}  # vehicle → when its last outlier event was logged
        self._outliers_logged = np.zeros(len(body_ids), dtype=np.int64)  # tracker.rejected at that event
        self.series = Series(run_dir, background=not self.lockstep)
        self._record_cols: tuple[tuple[Column, ...], list[tuple[Column, ...]]] | None = None  # see _record_columns
        # Log channel ids (RunLog.channel), looked up once: the ticks' records', and per vehicle its commands'
        self._tick_channels: _TickChannels | None = None
        self._command_channels: dict[str, int] = {}
        self.limits_seen = CommandLimits()
        # Per-tick figures: columns of their own spill store, kept in the run directory (``timing.f64``,
        # the format of ``series.f64``; read after :meth:`run`, e.g. by the benchmarks): a long real-time
        # run's memory stays flat (as float32 arrays they grew by 0.19 MiB a minute at 200 Hz).
        self.timing = SpillStore(run_dir / TIMING_FILE, background=not self.lockstep)
        self.tick_ms = self.timing.column()  # tick start → its last command handed to the transports
        self.tick_total_ms = self.timing.column()  # the whole tick, the logging after the commands included
        # the 10 longest ticks (total ms, CPU ms of the loop thread, k, t): CPU ≪ wall means the thread
        # waited (preempted, the interpreter lock, I/O), CPU ≈ wall that the tick had that much work
        self._slowest: list[tuple[float, float, int, float, dict[str, float]]] = [(-1.0, 0.0, -1, 0.0, {})] * 10
        # Inside a tick, log records wait here until every command is out (then they are written):
        # the commands never wait for the log. None outside a tick (records are written at once).
        self._deferred: list[tuple[int, float, dict[str, Any] | MocapFrame | Command]] | None = None
        self._pending_record: tuple[Any, ...] | None = None
        self._commands_out: tuple[float, float] = (0.0, 0.0)  # (wall, clock) time the last command left
        self.lateness_ms = self.timing.column()  # real time: tick start − the time it was due
        self.mocap_sync = not self.lockstep and cfg.realtime.tick_sync == "mocap" and type(self.mocap).pushes_frames
        self.e2e_ms = self.timing.column()  # real time: a mocap frame's arrival → the tick's commands out
        self.overruns = 0
        self.skipped_ticks = 0
        self.seq = 0
        self.takeoff_done_t = cfg.trajectory.takeoff_start_s + cfg.trajectory.takeoff_duration_s
        self._alt_bad_since: float | None = None  # since when the leader is off its altitude (abort)
        self.alt_err_after_takeoff = 0.0
        self.stop_sent: dict[str, StopReason] = {}
        # vehicle → (the reason of its latest stop, control ticks it is still repeated for)
        self._stop_repeats: dict[str, tuple[StopReason, int]] = {}
        # vehicle → (when its latest stop was sent, its reason, control ticks it is still awaited for;
        # 0: reported unconfirmed) until the vehicle confirms it (StopAck); per vehicle: stops sent,
        # confirmed, reported unconfirmed
        self._stops_pending: dict[str, tuple[float, StopReason, int]] = {}
        self.stop_confirmations: dict[str, dict[str, Any]] = {}
        self.stop_repeat_ticks = math.ceil(cfg.safety.stop_repeat_s * cfg.controller.rate_hz - 1e-9)
        self._last_control_t: float | None = None  # real time: when the last control tick ran
        self.measured_dt = not self.lockstep  # real time: measured control periods (see begin_loop)
        self._failures_seen = len(background_io.FAILURES)  # the process's write failures before this run
        self.write_failures: list[dict[str, Any]] = []
        self.shutting_down = False  # set when run() enters its exit path (stops, results, log closed)
        self.in_loop = False  # run() is ticking: a termination signal waits for the next tick (request_stop)
        self.stop_requested: int | None = None  # that signal's number

    # ------------------------------------------------------------------ construction helpers
    def _build_world(self) -> SimWorld:
        ports = vehicle_ports(self.cfg, medium=self.medium, clock=self.sim_clock)
        return world_from_config(self.cfg, self.sim_clock, ports)

    def _spawn_fleet(self) -> None:
        """Start the simulated fleet as child processes: the main one (physics of the ungrouped vehicles,
        their transports' vehicle ends, the NatNet emulator) and one per ``realtime.fleet_groups`` entry."""
        rt = self.cfg.realtime
        assert isinstance(self.clock, MonotonicClock)
        base = [
            sys.executable, "-m", "sim_backends.fleet", str(self.config_path),
            "--epoch-ns", str(self.clock.epoch_ns),
            "--duration", str(self.cfg.duration_s + 30.0),
        ]  # fmt: skip
        for ov in self.overrides:
            base += ["--set", ov]
        grouped = {n for g in rt.fleet_groups for n in g}
        main_vehicles = [v.name for v in self.cfg.vehicles if v.enabled and v.name not in grouped]
        main = [*base, "--natnet-port", str(rt.natnet_port), "--natnet-version", rt.natnet_version]
        if rt.natnet_multicast:
            main.append("--natnet-multicast")
        if rt.fleet_groups:
            main += ["--pose-listen", str(rt.pose_feed_port)]
        main += ["--vehicles", ",".join(main_vehicles)]
        # Every child at once, then each awaited: their start-up (imports, numba's cache) overlaps. A
        # group's CAN links wait for the main one's brokers (sim_backends.fleet.wait_for_endpoints), its
        # pose feed is datagrams. One after the other, a 1 + 6 run's children took 4.0–5.5 s of the 6 s
        # start delay on this machine, and once 7.0 s: the loop began 1.02 s late, 203 ticks skipped
        # (session 14, a traced run; docs/benchmarks-history.md).
        children = {"main": main} | {
            "+".join(g): [*base, "--vehicles", ",".join(g), "--pose-feed", str(rt.pose_feed_port)]
            for g in rt.fleet_groups
        }
        for name, cmd in children.items():
            self._launch_child(name, cmd)
        deadline = self.wall.now() + rt.startup_timeout_s
        for name in children:
            self._await_child(name, deadline)

    def _launch_child(self, name: str, cmd: list[str]) -> None:
        log_file = open(self.run_dir / f"fleet-{name}.log", "wb")  # noqa: SIM115 - closed in _stop_fleet
        # a session of its own: a Ctrl-C in the terminal reaches the ground station only, which stops
        # the vehicles first and the fleet after (sent to the whole group, it killed the fleet first and
        # every stop went unconfirmed); if the ground station dies, the fleet sees it (fleet.py) and exits
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log_file, start_new_session=True)
        self.fleet[name] = (proc, log_file)
        cpus = self.cfg.realtime.scheduling.fleet_cpus
        if cpus:  # from its start (imports included); its threads inherit them (checked in __init__)
            os.sched_setaffinity(proc.pid, set(cpus))

    def _await_child(self, name: str, deadline: float) -> None:
        """Wait (until ``deadline``, wall clock) for child ``name`` to print ``READY``; if it does not
        (it exits, or stays silent), every child is stopped and the run refused. The pipe is read as it
        comes (``select``), so a silent child cannot hold the wait past its deadline."""
        proc = self.fleet[name][0]
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        out = b""
        while b"READY" not in out.splitlines():
            remaining = deadline - self.wall.now()
            if remaining <= 0 or len(out) > 65536 or not select.select([fd], [], [], remaining)[0]:
                break
            chunk = os.read(fd, 4096)
            if not chunk:  # the child closed its output: it is exiting
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=2.0)
                break
            out += chunk
        if b"READY" in out.splitlines():
            self.log.event(self.clock.now(), "fleet_started", group=name, pid=proc.pid)
            return
        code = proc.poll()
        self._stop_fleet()
        last = out.decode(errors="replace").strip().splitlines()[-1:] or [""]
        why = (
            f"exited with code {code}"
            if code is not None
            else f"not ready within {self.cfg.realtime.startup_timeout_s:g} s"
        )
        raise FleetStartError(
            f"simulated fleet {name!r} did not start: {why} (see {self.run_dir}/fleet-{name}.log); "
            f"last output {last[0]!r}"
        )

    def _stop_fleet(self) -> None:
        for name, (proc, log_file) in list(self.fleet.items()):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            else:
                self.log.event(self.clock.now(), "fleet_exited", group=name, returncode=proc.returncode, level=3)
            if proc.stdout is not None:
                proc.stdout.close()
            log_file.close()
        self.fleet.clear()

    # ------------------------------------------------------------------ sending
    def _send(self, cmd: Command) -> None:
        cmd = clamp_command(cmd, self.limits)
        tr = self.transports.get(cmd.vehicle)
        if tr is None:
            return
        if not self.shadow:
            tr.send(cmd)
        if self._deferred is not None:  # inside a tick: accounted for and logged once its commands are out
            self._deferred.append((0, cmd.t_s, cmd))  # its channel: _account's
        else:
            self.log.write(*self._account(cmd))

    def _account(self, cmd: Command) -> tuple[int, float, dict[str, Any]]:
        """A sent command: the extremes seen and the status line updated; returns its log record
        (channel, time [s], payload), for the caller to write at once (it runs outside a tick or once
        the tick's commands are out: see :meth:`_send`)."""
        if self.show_status:
            self.last_command[cmd.vehicle] = _describe(cmd)
        t = cmd.t_s
        seen = self.limits_seen
        if isinstance(cmd, MotorPwmCommand):
            seen.pwm_min = min(seen.pwm_min, *cmd.pwm)
            seen.pwm_max = max(seen.pwm_max, *cmd.pwm)
            return self._command_channel(cmd), t, {"t_s": t, "pwm": list(cmd.pwm)}
        if isinstance(cmd, WheelSpeedCommand):
            m = max(abs(cmd.right_radps), abs(cmd.left_radps))
            seen.wheel_abs_max[cmd.vehicle] = max(seen.wheel_abs_max.get(cmd.vehicle, 0.0), m)
            return (
                self._command_channel(cmd),
                t,
                {"t_s": t, "right_radps": cmd.right_radps, "left_radps": cmd.left_radps},
            )
        # a topic of its own: an MCAP channel has one schema (/command/<vehicle> has the setpoints')
        return (
            self.log.channel(f"/stop/{cmd.vehicle}", "gs.Stop"),
            t,
            {"t_s": t, "reason": cmd.reason, "repeat": cmd.repeat},
        )

    def _command_channel(self, cmd: MotorPwmCommand | WheelSpeedCommand) -> int:
        """The log channel of ``/command/<vehicle>`` (looked up once per vehicle)."""
        ch = self._command_channels.get(cmd.vehicle)
        if ch is None:
            schema = "gs.MotorPwm" if isinstance(cmd, MotorPwmCommand) else "gs.WheelSpeed"
            ch = self._command_channels[cmd.vehicle] = self.log.channel(f"/command/{cmd.vehicle}", schema)
        return ch

    def _log_channels(self) -> list[tuple[str, str]]:
        """The (topic, schema) of every record a tick writes, registered before the first tick."""
        lead, fol = self.leader_name, self.fnames
        out = [("/tick", "gs.Tick"), ("/mocap", "gs.MocapFrame"), ("/estimate", "gs.Estimates")]
        out += [(f"/command/{lead}", "gs.MotorPwm"), (f"/reference/{lead}", "gs.Reference")]
        for name in fol:
            out += [(f"/command/{name}", "gs.WheelSpeed"), (f"/reference/{name}", "gs.Reference")]
            out += [(f"/formation/{name}", "gs.Formation")]
        out += [(f"/reports/{name}", "gs.Report") for name in self.transports]
        out += [(f"/stop/{name}", "gs.Stop") for name in self.transports]
        out += [(f"/pose/{name}", "foxglove.PoseInFrame") for name in self.body_of]
        return out

    def _log(self, channel: int, t_s: float, payload: dict[str, Any]) -> None:
        """Log a record on ``channel`` (:meth:`RunLog.channel`) now, or, inside a tick, once the tick's
        commands are out (see :meth:`_tick`)."""
        if self._deferred is None:
            self.log.write(channel, t_s, payload)
        else:
            self._deferred.append((channel, t_s, payload))

    def _make_tick_channels(self) -> _TickChannels:
        """:attr:`_tick_channels`, looked up at the first tick (every one is declared before the loop:
        see :meth:`_log_channels`)."""
        ch = self.log.channel
        self._tick_channels = _TickChannels(
            tick=ch("/tick", "gs.Tick"),
            mocap=ch("/mocap", "gs.MocapFrame"),
            leader_reference=ch(f"/reference/{self.leader_name}", "gs.Reference"),
            followers=[
                (ch(f"/formation/{f}", "gs.Formation"), ch(f"/reference/{f}", "gs.Reference")) for f in self.fnames
            ],
            estimate=ch("/estimate", "gs.Estimates"),
            poses=[(ch(f"/pose/{name}", "foxglove.PoseInFrame"), body) for name, body in self.body_of.items()],
        )
        return self._tick_channels

    def stop_all(self, reason: StopReason, now: float | None = None) -> None:
        """Send stop/land to every vehicle (each transport separately, so one failure cannot block the
        rest), stamped ``now`` (the tick's time, when a tick decided it; default: the clock's)."""
        t = self.clock.now() if now is None else now
        for name, tr in self.transports.items():
            if tr.is_open:
                self._stop(name, t, reason)
        self.log.event(t, "stop_all", reason=reason)

    def _stop(self, name: str, now: float, reason: StopReason) -> None:
        """Send ``name`` a stop, and repeat it for the next ``safety.stop_repeat_s`` of control ticks
        (:meth:`_repeat_stops`). A failed send is logged, never raised (the other stops must go).
        The vehicle's :class:`StopAck` confirms it (:meth:`_stop_confirmed`)."""
        self._send_stop(name, now, reason, 0)
        self.stop_sent.setdefault(name, reason)  # keep the first reason (e.g. "fault")
        if not self.shadow:  # shadow: nothing was sent, nothing to confirm
            # awaited for as many control ticks as it is repeated (at least one)
            self._stops_pending[name] = (now, reason, max(self.stop_repeat_ticks, 1))
            c = self.stop_confirmations.setdefault(name, {"stops": 0, "confirmed": 0, "unconfirmed": 0})
            c["stops"] += 1
        if self.stop_repeat_ticks:
            self._stop_repeats[name] = (reason, self.stop_repeat_ticks)

    def _stop_confirmed(self, ack: StopAck, now: float) -> None:
        """A vehicle confirmed a stop: the first confirmation of the stop sent last counts (its repeats
        are confirmed too; they change nothing)."""
        pending = self._stops_pending.pop(ack.vehicle, None)
        if pending is None:
            return
        sent, reason, ticks_left = pending
        late = ticks_left == 0  # already reported unconfirmed
        after = now - sent
        c = self.stop_confirmations[ack.vehicle]
        c["confirmed"] += 1
        c["max_after_s"] = round(max(after, c.get("max_after_s", 0.0)), 6)
        self.log.event(now, "stop_confirmed", ack.vehicle, reason=reason, after_s=round(after, 6), late=late)

    def _await_confirmations(self, now: float) -> None:
        """Once a control tick: a stop unconfirmed for as many control ticks as it is repeated is
        reported (:meth:`_stop_unconfirmed`)."""
        for name, (sent, reason, ticks_left) in list(self._stops_pending.items()):
            if ticks_left > 1:
                self._stops_pending[name] = (sent, reason, ticks_left - 1)
            elif ticks_left == 1:
                self._stop_unconfirmed(name, now)

    def _stop_unconfirmed(self, name: str, now: float) -> None:
        """A stop still unconfirmed: reported to the operator (level 4), once; it stays awaited (a late
        confirmation is recorded, ``late``)."""
        pending = self._stops_pending.get(name)
        if pending is None or pending[2] == 0:
            return
        sent, reason, _ = pending
        self._stops_pending[name] = (sent, reason, 0)
        self.stop_confirmations[name]["unconfirmed"] += 1
        log.warning("%s has not confirmed its stop (%s) %.2f s after it was sent: check the vehicle", name, reason,
                    now - sent)  # fmt: skip
        self.log.event(now, "stop_unconfirmed", name, level=4, reason=reason, since_s=round(now - sent, 6))

    def _repeat_stops(self, now: float) -> None:
        """Once a control tick: every stop sent in the last ``safety.stop_repeat_s`` is sent again (a
        datagram or a frame can be lost; a vehicle latches a stop, so a repeat never changes one that
        obeyed). Repeats that fail are logged, like the stop. Then the confirmations still awaited."""
        for name, (reason, left) in list(self._stop_repeats.items()):
            if left <= 1:
                del self._stop_repeats[name]
            else:
                self._stop_repeats[name] = (reason, left - 1)
            tr = self.transports.get(name)
            if tr is not None and tr.is_open:
                self._send_stop(name, now, reason, self.stop_repeat_ticks - left + 1)
        self._await_confirmations(now)

    def _send_stop(self, name: str, now: float, reason: StopReason, repeat: int) -> None:
        try:
            self._send(StopCommand(name, now, reason, self._next_seq(), repeat))
        except Exception as exc:
            log.error("stop (repeat %d) to %s failed: %s", repeat, name, exc)

    def _repeat_stops_at_exit(self) -> None:
        """Real time, after the last tick: the stops still to repeat go out once a control period (on
        the run's clock) until none is left, before the links close. An interrupt (a second Ctrl-C)
        ends the repeats, not the rest of the shutdown."""
        if self.lockstep or self.shadow:
            return  # lockstep: the loopback loses nothing; shadow: nothing was sent
        t0 = self.clock.now()
        try:
            i = 0
            while self._stop_repeats:
                i += 1
                self.clock.sleep_until(t0 + i * self.outer_dt)
                self._drain_reports(self.clock.now(), supervise=False)  # the confirmations so far
                self._repeat_stops(self.clock.now())
        except KeyboardInterrupt:
            log.error("stop repeats interrupted: %d vehicle(s) had repeats left", len(self._stop_repeats))
            self._stop_repeats.clear()

    def _confirm_stops_at_exit(self) -> None:
        """After the last stops have reached the vehicles: their confirmations are read; a stop still
        unconfirmed is reported (``stop_unconfirmed``, level 4). Never raises (the shutdown goes on)."""
        try:
            self._drain_reports(self.clock.now(), supervise=False)
        except Exception as exc:
            log.error("reading the stop confirmations failed: %s", exc)
        for name in list(self._stops_pending):
            self._stop_unconfirmed(name, self.clock.now())

    def _next_seq(self) -> int:
        self.seq += 1
        return self.seq

    # ------------------------------------------------------------------ the tick
    def _leader_estimate(self, now: float) -> uavc.UavEstimate:
        return _as_uav(self.tracker.estimate(self._leader_body, now))

    def _outer_tick(self, now: float, k: int) -> uavc.UavReference:
        lead = self._leader_estimate(now)
        n = len(self.followers)
        pos, vel, heading = self.tracker.planar(self._follower_ids)
        ages, index = self.tracker.ages(now).tolist(), self.tracker.index
        mocap_ages = {name: ages[index[b]] for name, b in self.body_of.items()}

        # --- supervisor, re-planner, impedance
        yaw, yaw_rate = lead.euler_rad[2], lead.euler_rate_radps[2]
        # Real time: the mission (re-planner) and the impedance filter advance by the time that really
        # passed since the last control tick, skipped ticks included, so that they stay on the clock the
        # vehicles and the fleet's fault schedule run on; lockstep: exactly one control period.
        dt = self.outer_dt
        if self.measured_dt and self._last_control_t is not None:
            dt = max(0.0, now - self._last_control_t)
        self._last_control_t = now
        self._repeat_stops(now)  # the stops of earlier control ticks (this one's are repeated from the next)
        if self.rejoining:
            rejoin.progress(self, now)  # the operator's rejoin requests: arm answers, resends
        # the runner's own removals: followers outside the geofence, with a flat battery
        removals: dict[str, StopReason] = self._removals
        if self.fence is not None:
            removals.update(dict.fromkeys(self._fence_breaches(now, lead, pos), "geofence"))
        self._removals = {}
        st = self.coord.settings
        link_ages = self.coord.link_ages(now)
        if not self.coord.enabled:  # the FTCC off decides nothing, but no robot may drive on a lost link or pose
            for name in self.fnames:
                if (lost := loss_cause(st, link_ages[name], mocap_ages[name])) is not None:
                    removals.setdefault(name, cast(StopReason, lost))
        decisions = self.coord.control_tick(
            now, dt, pos, mocap_ages, (lead.pos_m[0], lead.pos_m[1], yaw), removals=removals
        )
        for d in decisions:
            self._apply_decision(d, now)
        for name, why in removals.items():  # with the FTCC off nobody removes them: stopped here all the same
            if name not in self.stop_sent:
                self._stop(name, now, why)
        self.active = self.coord.active_mask()
        if not self.coord.enabled and n:  # and a robot whose pose is stale holds still (zero wheels), as on hold
            self.active = self.active & (np.array([mocap_ages[f] for f in self.fnames]) <= st.mocap_hold_s)
        self.slots = self.coord.slots_array()

        # --- leader reference (re-planned), held in place while its rigid body is not tracked
        r = self.coord.leader_reference(self.trajectory)
        ref = uavc.UavReference(r.pos_m, r.vel_mps, r.acc_mps2, r.yaw_rad)
        if self.landing_since is not None:
            # operator "land": descend at 0.3 m/s where the leader is, then stop everything and end
            if self.leader_hold_xyz is None:
                self.leader_hold_xyz = lead.pos_m
            if self.landing_from_z is None:  # from where it is (during a take-off: below its height)
                self.landing_from_z = min(float(lead.pos_m[2]), self.trajectory.cfg.takeoff_height_m)
            z = max(0.0, self.landing_from_z - 0.3 * (now - self.landing_since))
            ref = uavc.UavReference((self.leader_hold_xyz[0], self.leader_hold_xyz[1], z), yaw_rad=r.yaw_rad)
            if z == 0.0 and lead.pos_m[2] < 0.05:
                self._landed(now)
        # the leader lost, by the supervisor's rule for the followers (with the FTCC off too): the mission
        # cannot go on without it (on a lost link its stop may not get through: its own watchdog lands it)
        leader_age, link_age = mocap_ages[self.leader_name], link_ages[self.leader_name]
        if (cause := loss_cause(st, link_age, leader_age)) is not None:
            if cause == "link_loss":
                self._abort(now, "link_loss", f"leader not heard from for {link_age:.2f} s")
            else:
                self._abort(now, "mocap_loss", f"leader rigid body lost for {leader_age:.2f} s")
            return ref
        if self.landing_since is not None:
            pass
        elif leader_age > self.coord.settings.mocap_hold_s:
            if self.leader_hold_xyz is None:
                self.leader_hold_xyz = lead.pos_m
                self.log.event(now, "hold", self.leader_name, level=3, cause="mocap_dropout")
            ref = uavc.UavReference(self.leader_hold_xyz, yaw_rad=r.yaw_rad)
        elif self.leader_hold_xyz is not None:
            self.leader_hold_xyz = None
            self.log.event(now, "resume", self.leader_name, cause="mocap_restored")
        self.uav_state = uavc.outer_step(self.uav_design, self.uav_state, lead, ref)

        # --- followers: slots from the leader's ground-projected pose, impedance offsets, MPC → (CBF) → FL
        if n:
            d_off, d_rate = self.coord.follower_offsets()
            slot_pos = np.empty((n, 2))
            z_ref = np.empty((n, self.mpc.settings.horizon, 4))
            ugv_kernels.formation_reference(
                np.array(lead.pos_m[:2]), np.array(lead.vel_mps[:2]), float(yaw), float(yaw_rate),
                np.ascontiguousarray(self.slots), np.array(d_off, dtype=np.float64),  # writable copies: the
                np.array(d_rate, dtype=np.float64), float(self.outer_dt), slot_pos, z_ref,  # offsets are frozen
            )  # fmt: skip
            if self.fence is not None:
                self._hold_at_fence(now, z_ref)
            out = ugvc.ugv_control_step(
                self.mpc,
                self.fl_state,
                pos,
                vel,
                heading,
                z_ref,
                self.ugv_params,
                self.active,
                self.fl_settings,
                u_filter=lambda u: self.coord.filter_accelerations(pos, vel, u),
                effectiveness=self.coord.wheel_effectiveness(),
            )
            self.fl_state = out.fl_state
            wheels = out.wheels_radps.tolist()
            # held and written together: robots behind one connection get their commands in one write
            held = self._follower_transports
            for tr in held:
                tr.hold_writes()
            try:
                for name, (right, left) in zip(self.fnames, wheels, strict=True):
                    if name in self.stop_sent:
                        continue  # removed: it was told to stop and its link is off
                    self._send(WheelSpeedCommand(name, now, right, left, self._next_seq()))
            finally:
                for tr in held:
                    tr.release_writes()
            self._pending_record = (now, lead, ref, pos, vel, slot_pos, out.wheels_radps)
        else:
            self._pending_record = (now, lead, ref, pos, vel, np.zeros((0, 2)), np.zeros((0, 2)))
        if now >= self.takeoff_done_t + 3.0 and self.leader_hold_xyz is None:
            alt_err = abs(lead.pos_m[2] - ref.pos_m[2])
            self.alt_err_after_takeoff = max(self.alt_err_after_takeoff, alt_err)
            # a leader that cannot hold its height (motors too weak: a fault its FDD calls degraded) is
            # going down: the mission is over before it lands among the robots
            if alt_err <= LEADER_ALT_ERROR_ABORT_M or self.landing_since is not None:
                self._alt_bad_since = None
            elif self._alt_bad_since is None:
                self._alt_bad_since = now
            elif now - self._alt_bad_since >= LEADER_ALT_ERROR_ABORT_S:
                self._abort(now, "fault", f"leader {alt_err:.2f} m off its altitude for {LEADER_ALT_ERROR_ABORT_S:g} s")
        return ref

    def _publish_live(
        self,
        now: float,
        lead: uavc.UavEstimate,
        ref: uavc.UavReference,
        pos: np.ndarray,
        vel: np.ndarray,
        slot_pos: np.ndarray,
        wheels: np.ndarray,
    ) -> None:
        """One control tick to the live view (it throttles bulk data itself; events go at once)."""
        from .liveview import VehicleView

        views = {
            self.leader_name: VehicleView(
                self.leader_name,
                "uav",
                lead.pos_m,
                _euler_to_quat(*lead.euler_rad),
                status="hold" if self.leader_hold_xyz is not None else "active",
                command=tuple(self.uav_state.pwm),
                speed_mps=math.hypot(lead.vel_mps[0], lead.vel_mps[1]),
                ref_z_m=ref.pos_m[2],
            )
        }
        slots = {}
        for j, name in enumerate(self.fnames):
            e = self.tracker.estimate(self.body_of[name], now)
            status = self.coord.status(name)
            vs = self.coord.state.vehicles.get(name)
            views[name] = VehicleView(
                name,
                "ugv",
                (float(pos[j, 0]), float(pos[j, 1]), 0.0),
                _euler_to_quat(*e.euler_rad),
                status=status,  # type: ignore[arg-type]
                gamma=(float(vs.gamma),) if vs is not None else (),
                command=(float(wheels[j, 0]), float(wheels[j, 1])),
                speed_mps=float(np.hypot(vel[j, 0], vel[j, 1])),
                formation_distance_m=self.series.form_dist[name][-1],
                formation_angle_deg=self.series.form_angle[name][-1],
            )
            if status not in ("removed", "hold"):
                slots[name] = (float(slot_pos[j, 0]), float(slot_pos[j, 1]))
        self.liveview.publish_tick(now, views, slots, ref.pos_m)

    def _fence_breaches(self, now: float, lead: uavc.UavEstimate, pos: np.ndarray) -> list[str]:
        """The geofence's hard box, once a control tick: the followers outside it (each reported
        once, level 4; the caller has them removed and stopped), and the leader — outside it, it
        lands where it is, then everything stops (as on the operator's ``land``)."""
        fence = self.fence
        assert fence is not None
        x, y, z = lead.pos_m
        why = fence.breach(x, y, z)
        confirmed = self._outside.update(self.leader_name, why is not None, now)
        if confirmed and why is not None and self.landing_since is None and not self.aborted:
            self.log.event(now, "geofence_breach", self.leader_name, level=4, bound=why, x_m=x, y_m=y, z_m=z)
            self.fence_breaches.append({"vehicle": self.leader_name, "t_s": round(now, 6), "bound": why})
            self._land(now, "geofence", f"landed: left the geofence ({why})")
        out = []
        outside = fence.outside(pos)
        for name in self._outside.pending():
            if name != self.leader_name and not outside[self.fnames.index(str(name))]:
                self._outside.update(name, False, now)  # back inside before it was acted on
        for j in np.flatnonzero(outside).tolist():
            name = self.fnames[j]
            if name in self.stop_sent or self.coord.status(name) == "removed":
                continue
            px, py = float(pos[j, 0]), float(pos[j, 1])
            bound = fence.breach(px, py)
            if self._outside.update(name, True, now):
                self.log.event(now, "geofence_breach", name, level=4, bound=bound, x_m=px, y_m=py)
                self.fence_breaches.append({"vehicle": name, "t_s": round(now, 6), "bound": bound})
                out.append(name)
        return out

    def _land(self, now: float, reason: StopReason, message: str) -> None:
        """The leader lands where it is, from its altitude, at 0.3 m/s; then every vehicle stops
        (``reason``, ``message``) and the run ends. A landing under way goes on as it is."""
        if self.landing_since is None:
            self.landing_since = now
            self.landing_reason = (reason, message)

    def _battery_report(self, msg: Telemetry, now: float) -> None:
        """A vehicle's battery voltage against its limits (:mod:`ground_station.battery`): low →
        a level-3 event; critical → level 4, and a follower removed at the next control tick, the
        leader landed."""
        assert self.battery is not None
        for key, volts in msg.values:
            if key != "battery_v":
                continue
            verdict = self.battery.observe(msg.vehicle, now, volts)
            if verdict is None:
                continue
            lim = self.battery.limits[msg.vehicle]
            if verdict == "low":
                self.log.event(now, "battery_low", msg.vehicle, level=3, volts=volts, warn_v=lim.warn_v)
                continue
            self.log.event(now, "battery_critical", msg.vehicle, level=4, volts=volts, critical_v=lim.critical_v)
            if msg.vehicle == self.leader_name:
                self._land(now, "battery", f"landed: battery at {volts:.2f} V (critical {lim.critical_v:g} V)")
            elif msg.vehicle in self.fnames and msg.vehicle not in self.stop_sent:
                self._removals[msg.vehicle] = "battery"

    def _hold_at_fence(self, now: float, z_ref: np.ndarray) -> None:
        """Hold the followers' references inside the fence's soft box; an event when a follower's
        reference starts or stops being held (its slot lies beyond the margin)."""
        assert self.fence is not None
        moved = self.fence.hold_inside(z_ref)
        if not self.fence_held and not moved.any():
            return
        held = {self.fnames[j] for j in np.flatnonzero(moved).tolist() if self.active[j]}
        for name in sorted(held - self.fence_held):
            self.log.event(now, "geofence_hold", name, level=3, held=True)
            self.fence_holds[name] = self.fence_holds.get(name, 0) + 1
        for name in sorted(self.fence_held - held):
            self.log.event(now, "geofence_hold", name, held=False)
        self.fence_held = held

    def _apply_decision(self, d: Any, now: float) -> None:
        info = d.to_dict()
        for key in ("type", "t_s", "vehicle"):
            info.pop(key, None)
        level = 3 if d.decision in ("reassign", "degrade", "hold", "abort", "rejoin") else 2
        self.log.event(d.t_s, "decision", d.vehicle, level=level, **info)
        if d.decision == "abort":  # the leader removed (its severe fault): the mission is over, all stop
            cause = next(iter(d.removed.values()), "fault")
            reason = cast(StopReason, cause) if cause in STOP_REASONS else "fault"
            gamma = "" if d.gamma is None else f", γ {d.gamma:.2f}"
            self._abort(now, reason, f"leader removed ({cause}{gamma})")
            return
        for name, cause in d.removed.items():
            if name not in self.stop_sent:  # a removal's cause is its stop's reason (fault, link_loss, …)
                self._stop(name, now, cast(StopReason, cause) if cause in STOP_REASONS else "fault")

    def _abort(self, now: float, reason: StopReason, message: str) -> None:
        if not self.aborted:
            self.aborted = True
            self.log.event(now, "abort", self.leader_name, level=4, message=message)
            self.stop_all(reason, now)

    def _landed(self, now: float) -> None:
        """A landing (:meth:`_land`) is over: every vehicle stops and the run ends. One the run or the
        operator asked for is its normal end (a ``landed`` event); one forced on the leader (its battery,
        the geofence) cut the mission short: an abort."""
        reason, message = self.landing_reason
        if reason not in ("exit", "operator"):
            self._abort(now, reason, message)
        elif not self.aborted:
            self.aborted = True
            self.log.event(now, "landed", self.leader_name, message=message)
            self.stop_all(reason, now)

    def _record(
        self,
        now: float,
        lead: uavc.UavEstimate,
        ref: uavc.UavReference,
        pos: np.ndarray,
        vel: np.ndarray,
        slot_pos: np.ndarray,
        wheels: np.ndarray,
    ) -> None:
        s = self.series
        channels = self._tick_channels or self._make_tick_channels()
        (c_lpos, c_lspeed, c_lref), fcols = self._record_columns()
        # the log records, written in one call; also, if the record is cut half-way, the ones it had
        records: list[tuple[int, float, dict[str, Any]]] = []
        try:
            s.t.append(now)
            c_lpos.append(lead.pos_m)
            c_lspeed.append(math.hypot(lead.vel_mps[0], lead.vel_mps[1]))
            c_lref.append(ref.pos_m)
            s.pwm.append(self.uav_state.pwm)
            lead_yaw = lead.euler_rad[2]
            est_payload: dict[str, Any] = {
                self.leader_name: {"pos_m": lead.pos_m, "vel_mps": lead.vel_mps, "euler_rad": lead.euler_rad}
            }
            records.append(
                (channels.leader_reference, now, {"t_s": now, "pos_m": list(ref.pos_m), "vel_mps": list(ref.vel_mps)})
            )
            if self.fnames:
                # every follower at once (numpy), then plain floats for the columns and the log records
                px, py = pos[:, 0], pos[:, 1]
                dx, dy = px - lead.pos_m[0], py - lead.pos_m[1]
                dist = np.hypot(dx, dy).tolist()
                ang = (wrap_deg(np.degrees(np.arctan2(dy, dx) - lead_yaw)) % 360.0).tolist()
                err = np.hypot(px - slot_pos[:, 0], py - slot_pos[:, 1]).tolist()
                speed = np.hypot(vel[:, 0], vel[:, 1]).tolist()
                xy, vxy, slot_xy = pos.tolist(), vel.tolist(), slot_pos.tolist()
                rows = zip(self.fnames, fcols, channels.followers, xy, vxy, slot_xy, wheels.tolist(), strict=True)
                for j, (name, cols, channel_ids, (x, y), (vx, vy), (sx, sy), (wr, wl)) in enumerate(rows):
                    c_pos, c_speed, c_dist, c_ang, c_err, c_wheels, c_ref = cols
                    p, slot, d, a, e = (x, y, 0.0), (sx, sy, 0.0), dist[j], ang[j], err[j]
                    c_pos.append(p)
                    c_speed.append(speed[j])
                    c_dist.append(d)
                    c_ang.append(a)
                    c_err.append(e)
                    c_wheels.append((wr, wl))
                    c_ref.append(slot)
                    est_payload[name] = {"pos_m": p, "vel_mps": (vx, vy, 0.0)}
                    ch_formation, ch_reference = channel_ids
                    formation = {"t_s": now, "distance_m": d, "angle_deg": a, "slot_error_m": e}
                    records.append((ch_formation, now, formation))
                    records.append((ch_reference, now, {"t_s": now, "pos_m": slot, "vel_mps": (0.0, 0.0, 0.0)}))
                # closest approach of any two active ground robots (all ground robots if fewer are active)
                if len(xy) >= 2:
                    s.min_sep.append(min_separation_m(xy))
            records.append((channels.estimate, now, {"t_s": now, "vehicles": est_payload}))
        finally:
            self.log.write_many(records)
        if self.liveview is not None:
            self._publish_live(now, lead, ref, pos, vel, slot_pos, wheels)
        states, index = self.tracker.x.tolist(), self.tracker.index  # what estimate() gives, all at once
        poses = []
        for ch, body in channels.poses:
            x, y, z, roll, pitch, yaw = states[index[body]]
            poses.append((ch, (x, y, z), _euler_to_quat(roll, pitch, yaw)))
        self.log.write_poses(now, poses)

    def _record_columns(self) -> tuple[tuple[Column, ...], list[tuple[Column, ...]]]:
        """The series columns :meth:`_record` fills, in its order (made once): the leader's, then per
        follower its own."""
        if self._record_cols is None:
            s = self.series
            lname = self.leader_name
            lead = (s.of(s.pos, lname, 3), s.of(s.speed, lname), s.of(s.ref, lname, 3))
            followers = []
            for name in self.fnames:
                cols: tuple[Column, ...] = (s.of(s.pos, name, 3), s.of(s.speed, name), s.of(s.form_dist, name))
                cols += (s.of(s.form_angle, name), s.of(s.slot_err, name), s.of(s.wheels, name, 2))
                cols += (s.of(s.ref, name, 3),)
                followers.append(cols)
            self._record_cols = (lead, followers)
        return self._record_cols

    def _tick(self, k: int, now: float) -> MocapFrame | None:
        """Everything one tick does after its time has come: mocap, controllers, commands, then reports.

        Inputs are logged so that :mod:`ground_station.replay` can feed the same tick the same data:
        ``/tick`` (k, t), ``/mocap`` (every frame consumed) and ``/reports/<vehicle>``.

        The commands go first: the tick's log records (inputs, commands, the control tick's series and
        figures) are written after the last command has been handed to the transports
        (:attr:`_commands_out`), and also if the tick fails half-way.
        """
        if len(background_io.FAILURES) > self._failures_seen:
            self._write_failed(now)
            if self.aborted:
                return None
        channels = self._tick_channels or self._make_tick_channels()
        deferred: list[tuple[int, float, dict[str, Any] | MocapFrame | Command]] = []
        self._deferred = deferred
        try:
            deferred.append((channels.tick, now, {"k": k, "t_s": now}))
            frame = self.mocap.latest()
            if frame is not None:
                if self.by_name:
                    frame = self._map_by_name(frame)
                self.tracker.update(frame)
                if self.tracker.last_rejected:
                    self._mocap_outliers(now)
                deferred.append((channels.mocap, now, frame))  # encoded after the commands
                if self.forward and k % self.multiple == 0 and not self.shadow:
                    self._forward_mocap(now, frame)
            if not self.tracker.all_seen():
                # No pose yet for some vehicle: nothing may move (idle motors, wheels at zero).
                self._hold_before_first_pose(now)
            else:
                if k % self.multiple == 0:
                    self.ref = self._outer_tick(now, k)
                if not self.aborted:
                    e = self.tracker.estimate(self._leader_body, now)
                    if e.age_s > self.coord.settings.mocap_hold_s:  # its pose is lost: no loop can close
                        pwm = uavc.blind_pwm(self.uav_params, e.pos_m[2])
                    else:
                        pwm, self.uav_state = uavc.inner_step(self.uav_design, self.uav_state, _as_uav(e), self.ref)
                    self._send(MotorPwmCommand(self.leader_name, now, pwm, self._next_seq()))
            self._commands_out = (self.wall.now(), self.clock.now())
            # Reports (FDD, heartbeats, acks) after the commands: decoding them is off the path from
            # a mocap frame to its commands; what they change (supervisor, liveness) acts from the
            # next tick on, the next control tick for the supervisor's decisions. Not in a control
            # tick (when there are others): it is the heaviest, and the vehicles' 10 Hz reports came in
            # it (a real-time control tick with them: 3.5–4.3 ms of CPU, the run's slowest); read one
            # tick later, they reach the supervisor at the same control tick.
            if self.multiple == 1 or k % self.multiple:
                self._drain_reports(now)
        finally:
            self._deferred = None
            self.log.write_many(self._deferred_records(deferred))
            rec, self._pending_record = self._pending_record, None
            if rec is not None:
                self._record(*rec)
        return frame

    def _deferred_records(
        self, deferred: list[tuple[int, float, dict[str, Any] | MocapFrame | Command]]
    ) -> Iterator[tuple[int, float, dict[str, Any]]]:
        """A tick's deferred records (see :meth:`_tick`) as log records, in order: a mocap frame
        encoded, a command accounted for (:meth:`_account`) as it comes."""
        for channel, t_s, payload in deferred:
            if isinstance(payload, dict):
                yield channel, t_s, payload
            elif isinstance(payload, MocapFrame):
                yield channel, t_s, mocap_payload(payload)
            else:  # a command the tick sent, in its place among the records
                yield self._account(payload)

    def begin_loop(self, t_start: float, measured_dt: bool | None = None) -> None:
        """The loop's origin ``t_start`` (run clock): the mission and the link ages count from it, and
        the first control period ends one control period after it. ``measured_dt`` (default: real
        time) makes each control tick advance the mission by the time that really passed since the
        previous one; a replay of a real-time run sets it as the run had it."""
        if measured_dt is not None:
            self.measured_dt = measured_dt
        self._last_control_t = t_start + self.inner_dt - self.outer_dt  # the first one is a full period
        self.coord.t_start_s = t_start

    def begin_landing(self, t_s: float) -> None:
        """The experiment is over (real time): the leader descends from ``t_s`` on, then all stop."""
        self.landing_since = t_s
        self.landing_reason = ("exit", "landed at the end of the experiment")
        # since_s: at full precision (an event's t_s is rounded to 1 µs), for replay
        self.log.event(t_s, "landing", self.leader_name, since_s=t_s)

    def request_stop(self, signum: int) -> bool:
        """A termination signal (:mod:`ground_station.termination`): while the loop runs, it ends at the
        start of the next tick (True); before the loop, the caller raises at once (False)."""
        if not self.in_loop:
            return False
        self.stop_requested = signum
        return True

    def _write_failed(self, now: float) -> None:
        """A background writer could not write a run file (``drivers.background_io.FAILURES``): an
        event and an error for each, then ``safety.on_write_failure`` (abort: every vehicle stopped)."""
        new = background_io.FAILURES[self._failures_seen :]
        self._failures_seen += len(new)
        for path, exc in new:
            self.write_failures.append({"t_s": round(now, 6), "file": str(path), "error": str(exc)})
            log.error("run file %s cannot be written: %s", path, exc)
            self.log.event(now, "write_failed", level=4, file=str(path), error=str(exc))
        if self.cfg.safety.on_write_failure == "abort":
            path, exc = new[0]
            self._abort(now, "error", f"run file {path.name} cannot be written ({exc}): the record is incomplete")

    def _preflight_enabled(self) -> bool:
        pf = self.cfg.realtime.preflight
        return pf.enabled if pf.enabled is not None else not self.cfg.realtime.spawn_fleet

    def _lock_identities(self) -> None:
        """Real time, first of all: lock every identity the vehicles occupy (endpoints, ids, rigid bodies:
        :func:`preflight.identities`) for this process, so that a second ground station on this machine
        for the same vehicles is refused before its fleet or its links start. (A second loopback
        testbed's fleet, started before any check, joined the first run's links and pose feed: its
        vehicles' reports and start poses reached the first run for 0.9 s.)"""
        from . import preflight as pf

        self.locks = pf.IdLocks()
        held = [
            f"{name}: {ident} {why}"
            for name, idents in pf.identities(self.cfg).items()
            for ident in idents
            if (why := self.locks.acquire(ident)) is not None
        ]
        if held:
            raise StartRefused("another ground station drives these vehicles: " + "; ".join(held))

    def _preflight(self) -> None:
        """Go/no-go before anything moves; raises :class:`PreflightRefused` on a no-go or a refusal."""
        from . import preflight as pf

        c = self.cfg.realtime.preflight
        self.preflight_started = self.clock.now()
        self.locks = self.locks or pf.IdLocks()  # held since the start (_lock_identities)
        checks = pf.static_checks(self.cfg, self.locks) + pf.live_checks(
            self, c.window_s, c.min_mocap_rate_hz, c.max_jump_m, c.max_age_s
        )
        text = pf.table(checks)
        (self.run_dir / "preflight.txt").write_text(text + "\n")
        ok = pf.go(checks)
        self.log.event(self.clock.now(), "preflight", level=2 if ok else 4, go=ok,
                       no_go=[f"{x.check} {x.subject}: {x.detail}" for x in checks if not x.ok])  # fmt: skip
        if self.on_preflight is not None:
            self.on_preflight(text)
        if not ok:
            raise PreflightRefused(text)
        if self.confirm is not None and not self.confirm():
            raise PreflightRefused(text + "\noperator did not confirm")

    def _operator(self, now: float) -> None:
        """Apply the operator's commands (control channel and terminal keys). E-stop first, always."""
        if self.control is None and not self.operator_queue:
            return  # none (every tick of a lockstep run): ≈ 0.4 µs a tick less
        cmds = list(self.control.poll()) if self.control is not None else []
        while self.operator_queue:
            cmds.append(self.operator_queue.popleft())
        for c in sorted(cmds, key=lambda c: c.cmd != "estop"):
            self.log.event(now, "operator_command", level=3, cmd=c.cmd, args=list(c.args), at_s=now)
            if c.cmd == "estop":
                self._abort(now, "estop", "operator e-stop")
                return
            if c.cmd == "land":
                self._land(now, "operator", "landed on operator request")
            elif c.cmd == "pause":
                self.coord.paused = True
            elif c.cmd == "resume":
                self.coord.paused = False
            elif c.cmd == "inject":
                self._inject(now, c.args)
            elif c.cmd == "rejoin":
                if len(c.args) != 1:
                    self.log.event(now, "rejoin_refused", level=3, reason=f"expected VEHICLE, got {list(c.args)}")
                else:
                    rejoin.request(self, c.args[0], now)

    def _inject(self, now: float, args: tuple[str, ...]) -> None:
        try:
            vehicle, gammas = args[0], tuple(float(g) for g in args[1].split(","))
            n = self.cfg.vehicle(vehicle).n_actuators
        except (IndexError, ValueError, KeyError):
            self.log.event(now, "inject_refused", level=3, reason=f"expected VEHICLE G1,G2,... got {list(args)}")
            return
        if len(gammas) != n or not all(0.0 <= g <= 1.0 for g in gammas):
            self.log.event(now, "inject_refused", vehicle, level=3, reason=f"{n} values in [0, 1] needed")
        elif self.world is None:
            self.log.event(now, "inject_refused", vehicle, level=3, reason="fault injection needs the in-process world")
        else:
            self.world.inject_fault(vehicle, gammas)
            self.log.event(now, "fault_injected", vehicle, level=3, gamma=list(gammas))

    def _map_by_name(self, frame: MocapFrame) -> MocapFrame:
        """Vehicles configured with ``rigid_body_name`` take the body of that name (Motive's asset
        name, from the model definitions), whatever id Motive gave it; renamed copies, never mutated."""
        taken = self._ids_by_name
        bodies = tuple(
            replace(b, body_id=self.by_name[b.name]) if b.name in self.by_name else b
            for b in frame.bodies
            if b.name in self.by_name or b.body_id not in taken  # an unnamed body must not shadow a named one
        )
        return replace(frame, bodies=bodies)

    def _forward_mocap(self, now: float, frame: MocapFrame) -> None:
        """Optional mocap forwarding (``forward_mocap: true``) at the control rate, valid bodies only."""
        for name in self.forward:
            pose = frame.body(self.body_of[name])
            tr = self.transports.get(name)
            if pose is not None and pose.tracking_valid and tr is not None and name not in self.stop_sent:
                tr.send_pose(now, pose)  # type: ignore[attr-defined]

    def _wait_for_tick(self, deadline: float) -> float:
        """Real time: wait until tick time; return the time the tick was due (lateness is measured from it).

        Clock sync: the tick is due at ``deadline``. Mocap sync (``realtime.tick_sync: mocap`` and a
        source that pushes frames): the tick is due when a frame not yet used arrives, from ½ period
        after the previous tick started (never two ticks closer than that) and at most one period
        before ``deadline`` (so the loop never runs ahead of the grid by more than a period); without
        one by ½ period after ``deadline``, it is due then and runs on the last data (the estimator's
        hold rules apply). So lateness is the wake-up delay either way.

        A frame already waiting when a grid-held window opens (``deadline`` − 1 period, later than ½
        period after the previous tick) means the loop runs a period ahead of the frames: the tick
        waits for the next frame instead (the waiting one is superseded), so the loop settles on the
        frames' arrival wherever in the period they come.

        (The window used to open at ½ period before ``deadline``: a frame that arrived while the
        previous tick was still running then waited for it, up to ½ period, and every tick after
        started at its window's opening on a frame that old — measured: 28 % of the ticks, 2.4 ms.
        Without the grid-held rule, frames arriving before a grid point locked the loop onto the grid:
        a spawned fleet's frames came 2.1 ms before the grid points and every tick started 2.4 ms
        after its frame, unless a long first tick happened to shift the loop onto the frames.)
        """
        if not self.mocap_sync:
            self.clock.sleep_until(deadline)
            return deadline
        half = 0.5 * self.inner_dt
        grid = deadline - self.inner_dt
        opens, closes = max(grid, self._last_tick_start + half), deadline + half
        self.clock.sleep_until(opens)
        now = self.clock.now()
        if now >= closes:
            return closes  # already past the window (an overrun): run at once, lateness counted from its end
        arrival = self.mocap.wait_frame(closes - now)
        if arrival is not None and arrival < opens and opens == grid and now < opens + half:
            newer = self.mocap.wait_frame(closes - self.clock.now(), after_s=arrival)
            if newer is not None:
                return max(opens, newer)
            self.clock.sleep_until(closes)
            return closes
        if arrival is not None:
            return max(opens, arrival)
        self.clock.sleep_until(closes)
        return closes

    def _schedule_realtime(self) -> None:
        """Real time: the loop thread (this one) and the mocap receive thread under the configured
        policy (``realtime.scheduling``, default SCHED_FIFO 50), the process's other threads (links,
        log writers: they take the interpreter lock too) one level lower; a refusal is reported, not
        fatal."""
        sc = self.cfg.realtime.scheduling
        self.loop_native_id = threading.get_native_id()
        self.thread_names = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
        threads = [self.loop_native_id, *self.mocap.receive_thread_ids()]
        everyone = process_thread_ids()
        others = everyone if sc.other_threads else []
        out = apply_scheduling(threads, sc.policy, sc.priority, sc.switch_interval_ms, others=others)
        out = pin_threads(out, everyone, sc.cpus)  # needs no privilege: done either way
        self.scheduling = out
        if out.applied:
            self.log.event(self.clock.now(), "realtime_scheduling", **out.as_dict())
        else:
            log.warning("real-time scheduling %s %d not applied: %s", sc.policy, sc.priority, out.reason)
            self.log.event(self.clock.now(), "realtime_scheduling_refused", level=3, **out.as_dict())

    def _watch_stalls(self, stop: Any) -> None:
        """Real time: if one tick runs longer than 0.5 s, record where the loop thread is stuck."""
        import traceback

        main_id = threading.main_thread().ident if self._loop_thread is None else self._loop_thread
        reported = -1
        while not stop.wait(0.1):
            k, started = self._tick_started
            if started is not None and k != reported and self.wall.now() - started > 0.5:
                frame = sys._current_frames().get(main_id or 0)
                stack = "".join(traceback.format_stack(frame)) if frame is not None else "?"
                # what the process's other threads were doing (one holding the interpreter lock?)
                names = {t.ident: t.name for t in threading.enumerate()}
                for tid, fr in sys._current_frames().items():
                    if tid not in (main_id, threading.get_ident()):
                        stack += f"\n== thread {names.get(tid, tid)}:\n" + "".join(traceback.format_stack(fr, limit=2))
                log.error("tick %d stalled for > 0.5 s at:\n%s", k, stack)
                self.stalls.append({"tick": k, "stack": stack[-6000:]})
                reported = k

    def slowest_ticks(self) -> list[dict[str, Any]]:
        """The longest ticks of the run, longest first: wall and loop-thread CPU time, control tick or
        not, the garbage collector's pauses in it (``gc_ms``), the part up to its last command sent
        (``to_commands_ms``; the rest: its records and reports); in real time also the loop thread's
        system time, page faults and the times it was preempted or waited during the tick
        (:func:`_usage_since`)."""
        return [
            {"k": k, "t_s": round(t, 4), "ms": round(ms, 3), "cpu_ms": round(cpu, 3), "control": k % self.multiple == 0}
            | usage
            for ms, cpu, k, t, usage in sorted(self._slowest, reverse=True)
            if k >= 0
        ]

    def _overrun(self, deadline: float, due: float, late_s: float, skipped: int) -> None:
        """A tick started ``late_s`` after it was ``due`` (``due_s`` in the event: its frame's arrival, or
        its window's end), its ``deadline`` (the event's time) being the end of its period."""
        self.overruns += 1
        self.skipped_ticks += skipped
        if self.overruns <= 50:  # the first ones in full, then only counted (summary.loop)
            self.log.event(
                deadline, "overrun", level=3, late_ms=round(late_s * 1e3, 3), skipped_ticks=skipped, due_s=round(due, 6)
            )

    def _rejoined(self, name: str, now: float) -> None:
        """``name`` is back in the team (:func:`ground_station.rejoin.readmit`): its stops end, its
        fence and battery records start afresh, its controller from rest."""
        for book in (self.stop_sent, self._stop_repeats, self._stops_pending):
            book.pop(name, None)
        self._outside.update(name, False, now)
        if self.battery is not None:
            self.battery.forget(name)
        xi = self.fl_state.xi_mps.copy()
        xi[self.fnames.index(name)] = 0.0
        self.fl_state = ugvc.FlState(xi)
        self.active = self.coord.active_mask()
        self.slots = self.coord.slots_array()

    def _mocap_outliers(self, now: float) -> None:
        """The tracker refused measurements (its innovation gate): a level-3 event per vehicle, at most
        one a second (``outliers``: refused since its previous event; ``total``)."""
        rej = self.tracker.rejected
        for i in np.flatnonzero(rej > self._outliers_logged).tolist():
            name = self._name_of_body[self.tracker.body_ids[i]]
            if now - self._outlier_event_t.get(name, -math.inf) < 1.0:
                continue
            new = int(rej[i] - self._outliers_logged[i])
            self.log.event(now, "mocap_outlier", name, level=3, outliers=new, total=int(rej[i]))
            self._outlier_event_t[name] = now
            self._outliers_logged[i] = rej[i]

    def _hold_before_first_pose(self, now: float) -> None:
        self._send(MotorPwmCommand(self.leader_name, now, uavc.safe_pwm_for_stop(self.uav_params), self._next_seq()))
        for name in self.fnames:
            self._send(WheelSpeedCommand(name, now, 0.0, 0.0, self._next_seq()))

    def _drain_until(self, t_s: float) -> None:
        """Real time, before the loop: read the reports (heartbeats, FDD reports) while waiting for
        ``t_s``, the last time :data:`PRESTART_DRAIN_S` before it. Left queued, the first tick found
        them all (101 messages after a spawned fleet's start: tick 0 took 10 ms, an overrun). The
        operator's commands are taken meanwhile too: an e-stop sent while the run waits for t = 0
        stops everything at once (read only from the first tick, it came seconds late, or not at all
        once older than the control channel's 5 s limit)."""
        last = t_s - PRESTART_DRAIN_S
        while (now := self.clock.now()) < last and not self.aborted:
            self._drain_reports(now)
            self._operator(now)
            self.clock.sleep_until(min(last, now + 0.01))

    def _drain_reports(self, now: float, supervise: bool = True) -> None:
        """Every report received: logged (``/reports``), a stop confirmation taken, and (``supervise``)
        handed to the supervisor. After the last tick ``supervise`` is False: its decisions ended with
        the loop, and its counters with them."""
        for tr in self.transports.values():
            if not tr.is_open:
                continue
            for msg in tr.poll():
                self._log(self.log.channel(f"/reports/{msg.vehicle}", "gs.Report"), now, report_payload(msg))
                if isinstance(msg, StopAck):
                    self._stop_confirmed(msg, now)
                elif supervise and isinstance(msg, Telemetry) and self.battery is not None:
                    self._battery_report(msg, now)
                if supervise and self.coord.on_message(msg, now) == "link_restored":
                    self.log.event(now, "link_restored", msg.vehicle, level=3)
            ack = tr.arm_ack if tr.vehicle in self.rejoining else None
            if ack is not None and ack is not self._acks_logged.get(tr.vehicle):
                # a vehicle's answer to the arm request of the operator's rejoin: recorded with the
                # reports, so that a replay gets it at the same tick
                self._acks_logged[tr.vehicle] = ack
                self._log(self.log.channel(f"/reports/{tr.vehicle}", "gs.Report"), now, report_payload(ack))

    def run(self) -> dict[str, Any]:
        cfg = self.cfg
        wall0 = self.wall.now()
        n_ticks = round(cfg.duration_s * cfg.inner_rate_hz)
        steps = cfg.physics_steps_per_inner() if self.lockstep else 0
        reason: StopReason = "exit"
        try:
            if not self.lockstep:
                self._lock_identities()
            if not self.lockstep and cfg.realtime.spawn_fleet:
                self._spawn_fleet()
            self.mocap.open()
            for tr in self.transports.values():
                tr.open()
            if not self.lockstep and self._preflight_enabled():
                self._preflight()
            if not self.lockstep and cfg.realtime.gc_freeze:
                # The full collection before the freeze (below), done now: done at the freeze, just
                # before t = 0, it made the loop start 105 ms late (its first tick an overrun; the
                # vehicles had been armed 2.5 ms before t = 0).
                gc.collect()
            if not self.lockstep and not self.shadow:
                arm_vehicles(self, armed=True)  # every vehicle acknowledges, or ArmRefused: nothing starts
            if not self.lockstep and cfg.realtime.operator_channel:
                from .control_channel import ControlServer

                self.control = ControlServer(self.run_dir)
            if not self.lockstep:
                self._loop_thread = threading.get_ident()
                watcher = threading.Thread(target=self._watch_stalls, args=(self._stall_stop,), daemon=True)
                watcher.start()
                self._schedule_realtime()
                self.gc_watch = GcWatch()
                self.gc_watch.start(freeze=cfg.realtime.gc_freeze, collect=False)  # collected before arming
            else:
                # No deadline, but the same cost: a full collection walks every object the libraries
                # and the run's set-up left (≈ 150 000, 40–70 ms here). Frozen as they are (no
                # collection first: its pause would only come earlier), the run's own collections
                # walk what the loop allocated.
                self.gc_watch = GcWatch()
                self.gc_watch.start(freeze=True, collect=False)
            if not self.lockstep and cfg.realtime.spawn_fleet:
                late = self.clock.now()
                if late > 0:
                    self.log.event(late, "late_start", level=3, late_s=round(late, 3))
                self._drain_until(0.0)
                if not self.aborted:
                    self.clock.sleep_until(0.0)
            elif not self.lockstep:
                self._drain_reports(self.clock.now())  # what arrived while arming and scheduling
            # With a spawned fleet the tick grid starts at the shared t = 0 exactly (the fleet's fault
            # schedule and FDD reports run on it), as in lockstep; measured before: 4–9 ms late.
            t_start = 0.0 if not self.lockstep and cfg.realtime.spawn_fleet else self.clock.now()
            gc_watch = self.gc_watch
            assert gc_watch is not None  # started above, in either mode
            self.begin_loop(t_start)
            self.log.declare(self._log_channels())
            # t_start_s: the loop's origin at full precision (an event's t_s is rounded to 1 µs), for replay
            self.log.event(t_start, "start", mode=cfg.mode, experiment=cfg.experiment, t_start_s=t_start)
            k = -1
            self.in_loop = self.loop_started = True
            # Real time: after the experiment the leader lands (descent at 0.3 m/s), then everything is
            # stopped (disarmed); at most `land_budget` more ticks. Lockstep runs end at duration_s.
            land_budget = (
                0 if self.lockstep else round((cfg.trajectory.takeoff_height_m / 0.3 + 5.0) * cfg.inner_rate_hz)
            )
            while k + 1 < n_ticks + land_budget:
                k += 1
                if self.stop_requested is not None:  # a tick boundary: nothing is half-written
                    raise Terminated(self.stop_requested)
                if self.aborted:
                    break
                if k >= n_ticks and self.landing_since is None:
                    self.begin_landing(self.clock.now())
                if self.world is not None:
                    self.world.advance(steps)
                else:
                    deadline = t_start + (k + 1) * self.inner_dt
                    due = self._wait_for_tick(deadline)
                    late_s = self.clock.now() - due
                    self.lateness_ms.append(late_s * 1e3)
                    behind_s = self.clock.now() - deadline
                    if behind_s > self.inner_dt:  # missed whole periods: skip them, never run a burst
                        skipped = int(behind_s / self.inner_dt)
                        self._overrun(deadline, due, late_s, skipped)
                        k += skipped
                    elif late_s * 1e3 > cfg.realtime.overrun_warn_ms:
                        self._overrun(deadline, due, late_s, 0)
                now = self.clock.now()
                w0 = self.wall.now()
                cpu0 = time.thread_time()
                ru0 = None if self.lockstep else resource.getrusage(resource.RUSAGE_THREAD)
                gc0 = gc_watch.total_ms
                self._tick_started = (k, w0)
                self._last_tick_start = now
                self._operator(now)
                if self.aborted:
                    break
                frame = self._tick(k, now)
                self._tick_started = (k, None)
                out_wall, out_clock = self._commands_out
                total_ms = (self.wall.now() - w0) * 1e3
                commands_ms = (out_wall - w0) * 1e3
                self.tick_ms.append(commands_ms)
                self.tick_total_ms.append(total_ms)
                if total_ms > self._slowest[0][0]:
                    cpu_ms = (time.thread_time() - cpu0) * 1e3
                    usage = _usage_since(ru0)
                    usage["gc_ms"] = round(gc_watch.total_ms - gc0, 3)  # the collector's pauses in it
                    # where the time went: up to the last command sent, or after it (records, reports)
                    usage["to_commands_ms"] = round(commands_ms, 3)
                    heapq.heapreplace(self._slowest, (total_ms, cpu_ms, k, now, usage))
                if frame is not None and not self.lockstep:
                    # end to end: the datagram's arrival (stamped by the driver) → this tick's commands sent
                    self.e2e_ms.append((out_clock - frame.t_s) * 1e3)
                if self.progress is not None and k % 50 == 0:
                    self.progress(now, cfg.duration_s)
        except PreflightRefused:
            reason = "exit"
            raise
        except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM/SIGHUP (ground_station.termination)
            reason = "operator"
            self.log.event(self.clock.now(), "interrupted", level=3, signal=getattr(exc, "signal_name", "SIGINT"))
            raise
        except Exception as exc:
            reason = "error"
            self.log.event(self.clock.now(), "error", level=4, message=repr(exc))
            raise
        finally:
            self.shutting_down, self.in_loop = True, False
            if not self.aborted:
                self.stop_all(reason)
            self._repeat_stops_at_exit()
            if self.liveview is not None:
                self.liveview.flush()  # the view shows the final state (rate limits would hold it back)
            if self.world is not None:
                self.world.advance(1)  # the vehicles read their stop commands
            elif self.fleet:
                self.clock.sleep_until(self.clock.now() + 0.2)  # let the stop commands arrive
            self._confirm_stops_at_exit()
            if not self.lockstep and not self.shadow:
                arm_vehicles(self, armed=False)  # after the landing and the stops
            for tr in self.transports.values():
                tr.close()
            if self.scheduling is not None:
                restore_scheduling(self.scheduling)
            if self.gc_watch is not None:
                self.gc_watch.stop()
            self._stall_stop.set()
            self.mocap.close()
            self._stop_fleet()
            if self.control is not None:
                self.control.close()
            if self.locks is not None:
                self.locks.release()
            self.wall_time_s = self.wall.now() - wall0
            from .results import write_results

            self.series.finish()
            self.timing.finish()
            try:
                summary = write_results(self)
            finally:
                self.series.store.remove()
                self.log.close()  # also when the results cannot be written: the log keeps its summary
        return summary


def _describe(cmd: Command) -> str:
    if isinstance(cmd, MotorPwmCommand):
        return "pwm " + " ".join(f"{p:.4f}" for p in cmd.pwm)
    if isinstance(cmd, WheelSpeedCommand):
        return f"wheels R {cmd.right_radps:+.2f} L {cmd.left_radps:+.2f} rad/s"
    return f"STOP ({cmd.reason})"


def mocap_payload(frame: MocapFrame) -> dict[str, Any]:
    return {
        "t_s": frame.t_s,
        "frame_number": frame.frame_number,
        "latency_s": frame.latency_s,
        "bodies": [
            {"id": b.body_id, "pos_m": b.pos_m, "quat_xyzw": b.quat_xyzw, "valid": b.tracking_valid,
             "mean_error_m": b.mean_error_m, "name": b.name}
            for b in frame.bodies
        ],
    }  # fmt: skip


def report_payload(msg: LinkReport) -> dict[str, Any]:
    if isinstance(msg, FaultReport):
        return {"type": "fault", "t_s": msg.t_s, "gamma": list(msg.gamma), "seq": msg.seq}
    if isinstance(msg, Heartbeat):
        return {"type": "heartbeat", "t_s": msg.t_s, "seq": msg.seq}
    if isinstance(msg, StopAck):
        return {"type": "stop_ack", "t_s": msg.t_s, "reason": msg.reason, "seq": msg.seq}
    if isinstance(msg, ArmAck):
        return {"type": "arm_ack", "t_s": msg.t_s, "armed": msg.armed, "accepted": msg.accepted, "seq": msg.seq}
    return {"type": "telemetry", "t_s": msg.t_s, "values": [list(kv) for kv in msg.values]}


def _as_uav(e: BodyEstimate) -> uavc.UavEstimate:
    """A rigid body's estimate as the UAV controller takes it."""
    return uavc.UavEstimate(e.pos_m, e.vel_mps, e.euler_rad, e.euler_rate_radps)


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def default_run_dir(cfg: ExperimentConfig) -> Path:
    """``<outputs.dir>/<experiment>-<UTC time>``, with ``-2``, ``-3``, … if runs started in the same second."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    base = Path(cfg.outputs.dir) / f"{cfg.experiment}-{stamp}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path
