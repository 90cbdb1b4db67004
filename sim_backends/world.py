"""The simulated fleet for lockstep runs: physics, on-board behaviour, the wire, and a mocap sampler.

A :class:`SimWorld` owns one :class:`~sim_backends.quadrotor.QuadrotorBackend` (all UAVs) and one
:class:`~sim_backends.unicycle.UnicycleBackend` (all UGVs), vectorised across vehicles. Each
simulated vehicle listens on its own :class:`~drivers.loopback.LoopbackPort` and behaves like the
real one: it applies the latest command, obeys stop (a UGV brakes; a UAV runs an on-board landing
failsafe), stops by itself when commands stop arriving (watchdog), emulates its on-board FDD
(reports γ after a detection delay, with noise), and sends heartbeats. With ``require_arm`` (the
real-time fleet) a vehicle starts disarmed and ignores setpoints until an arm request arms it; it
answers every arm request with an :class:`~ground_station.messages.ArmAck` (refused: arming after a
latched stop, disarming a UAV in the air). Lockstep worlds start armed, as before.

The world knows only physics and the wire: it never imports the loop or the controllers.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from drivers.loopback import LoopbackPort
from ground_station.clock import SimClock
from ground_station.messages import (
    ArmAck,
    ArmCommand,
    FaultReport,
    Heartbeat,
    MocapFrame,
    MotorPwmCommand,
    RigidBodyPose,
    StopAck,
    StopCommand,
    Telemetry,
    WheelSpeedCommand,
    slot_setters,
)
from ground_station.params import QuadrotorParams, UnicycleParams

from .kernels import mocap_sample
from .kernels import warm_up as warm_up_kernels
from .quadrotor import QuadrotorBackend
from .unicycle import UnicycleBackend


@dataclass(frozen=True, slots=True)
class SimVehicleSpec:
    name: str
    kind: Literal["uav", "ugv"]
    body_id: int
    pose0: tuple[float, float, float, float]  # x_m, y_m, z_m, heading_rad
    quad: QuadrotorParams | None = None
    ugv: UnicycleParams | None = None


@dataclass(frozen=True, slots=True)
class MocapSimSpec:
    rate_hz: float
    noise_pos_m: float
    noise_rot_rad: float
    latency_s: float
    dropout_prob: float
    outages: tuple[tuple[int, float, float], ...] = ()  # (body_id, start_s, end_s): body not tracked


@dataclass(frozen=True, slots=True)
class FddSimSpec:
    """On-board FDD emulation: γ estimate reported after ``detection_delay_s``, Gaussian noise."""

    detection_delay_s: float = 0.5
    noise_std: float = 0.01
    report_rate_hz: float = 10.0
    heartbeat_rate_hz: float = 1.0


@dataclass(frozen=True, slots=True)
class ScheduledFault:
    t_s: float
    vehicle: str
    gamma: tuple[float, ...]


@dataclass(slots=True)
class _Onboard:
    """Per-vehicle on-board state (the vehicle's own computer)."""

    last_cmd_t: float = -math.inf
    stopped: bool = False
    latched: bool = False  # a stop with a latching reason: setpoints ignored until an arm request lifts it
    latch_reason: str = ""  # that stop's reason (estop/exit/error: never lifted, the run is over for it)
    armed: bool = True  # False: setpoints are ignored (counted in ignored_disarmed)
    ignored_disarmed: int = 0
    gamma_true: tuple[float, ...] = ()
    gamma_change_t: float = -math.inf
    gamma_reported: tuple[float, ...] = ()
    hb_seq: int = 0
    fault_seq: int = 0
    next_hb_t: float = -math.inf
    next_fault_t: float = -math.inf
    link_up: bool = True
    miswired: tuple[tuple[float, str], ...] = ()  # (from t_s, "swapped" or "reversed") wheel wiring faults
    battery: BatterySpec | None = None
    next_battery_t: float = -math.inf


_TIME_EPS_S = 1e-9  # float tolerance of schedule comparisons (times are multiples of the physics step)
# How much earlier than its next event the on-board schedule is looked at: far above _TIME_EPS_S and the
# rounding of the event times (≈ 1e-14 s), far below the physics step.
_DUE_MARGIN_S = 1e-6


def next_on_grid(now_s: float, period_s: float) -> float:
    """The first multiple of ``period_s`` after ``now_s`` (t = 0 is the run's, shared with the ground
    station in real time). Periodic on-board messages are scheduled on this grid rather than
    ``now + period``: a period that is not a multiple of the step at which the world is advanced
    would otherwise drift (10 Hz reports on a 5 ms tick came every 100 or 105 ms), and a real-time
    fleet process would report in the phase of its launch instead of the run's."""
    return (math.floor(now_s / period_s + 1e-6) + 1) * period_s


@dataclass(frozen=True, slots=True)
class BatterySpec:
    """A simulated battery: ``start_v`` falling by ``drain_v_per_s``, and by ``drop_v`` more from
    ``drop_at_s`` on (a dead cell); reported every 1/``rate_hz`` s."""

    vehicle: str
    start_v: float
    drain_v_per_s: float = 0.0
    rate_hz: float = 2.0
    drop_at_s: float | None = None
    drop_v: float = 0.0

    def volts(self, t_s: float) -> float:
        v = self.start_v - self.drain_v_per_s * max(t_s, 0.0)
        if self.drop_at_s is not None and t_s >= self.drop_at_s - _TIME_EPS_S:
            v -= self.drop_v
        return max(v, 0.0)


_LATCHING = {"estop", "fault", "exit", "error", "link_loss", "geofence", "battery"}
_FINAL = {"estop", "exit", "error"}  # latched stops that no arm request lifts
log = logging.getLogger(__name__)

_NO_ROWS_3 = np.zeros((0, 3))
_NO_ROWS_16 = np.zeros((0, 16))
# Largest team whose mocap frames are sampled by the compiled kernel and built from its rows (numpy beyond):
# in practice every team (21 / 51 / 101 / 201 bodies: 53 / 107 / 199 / 379 µs a frame against 255 / 303 /
# 408 / 616 µs with numpy; 2026-12-15); the numpy path is the reference of the tests and the naive benchmark.
_MOCAP_SCALAR_MAX_N = 1_000_000


FrameBuilder = Callable[[float, int, float, list[int], list[list[float]], list[bool], list[str]], MocapFrame]
"""``(t_s, frame_number, latency_s, body ids, poses, tracking flags, names) -> frame``; a pose row is the
position then the quaternion (x, y, z, w)."""


def _frame_builder() -> FrameBuilder:
    """A builder of a :class:`MocapFrame` and its :class:`RigidBodyPose` bodies from the sampled rows (the
    bodies' mean error 0), ≈ 2× cheaper than calling the classes (≈ 0.5 µs a body against ≈ 1 µs).

    The slots are set directly (:func:`ground_station.messages.slot_setters`) while both classes still have the
    expected fields and no ``__post_init__``; otherwise the classes are called.
    """
    pose_slots = slot_setters(
        RigidBodyPose, ("body_id", "pos_m", "quat_xyzw", "tracking_valid", "mean_error_m", "name")
    )
    frame_slots = slot_setters(MocapFrame, ("t_s", "frame_number", "bodies", "latency_s"))
    if pose_slots is None or frame_slots is None:

        def build_by_classes(
            t_s: float, number: int, latency_s: float, ids: list[int], poses: list[list[float]], valid: list[bool],
            names: list[str],
        ) -> MocapFrame:  # fmt: skip
            bodies = tuple(
                RigidBodyPose(b, (p[0], p[1], p[2]), (p[3], p[4], p[5], p[6]), ok, 0.0, name)
                for b, p, ok, name in zip(ids, poses, valid, names, strict=True)
            )
            return MocapFrame(t_s, number, bodies, latency_s)

        return build_by_classes
    s_id, s_pos, s_quat, s_valid, s_err, s_name = pose_slots
    s_t, s_number, s_bodies, s_latency = frame_slots
    new = object.__new__

    def build(
        t_s: float, number: int, latency_s: float, ids: list[int], poses: list[list[float]], valid: list[bool],
        names: list[str],
    ) -> MocapFrame:  # fmt: skip
        bodies = []
        for b, p, ok, name in zip(ids, poses, valid, names, strict=True):
            pose = new(RigidBodyPose)
            s_id(pose, b)
            s_pos(pose, (p[0], p[1], p[2]))
            s_quat(pose, (p[3], p[4], p[5], p[6]))
            s_valid(pose, ok)
            s_err(pose, 0.0)
            s_name(pose, name)
            bodies.append(pose)
        frame = new(MocapFrame)
        s_t(frame, t_s)
        s_number(frame, number)
        s_bodies(frame, tuple(bodies))
        s_latency(frame, latency_s)
        return frame

    return build


_make_frame = _frame_builder()


@dataclass
class SimWorld:
    specs: list[SimVehicleSpec]
    ports: dict[str, LoopbackPort]
    clock: SimClock
    mocap: MocapSimSpec
    fdd: FddSimSpec = FddSimSpec()
    faults: tuple[ScheduledFault, ...] = ()
    link_outages: tuple[tuple[str, float, float], ...] = ()  # (vehicle, start_s, end_s): radio cut
    miswired: tuple[tuple[str, float, str], ...] = ()  # (vehicle, t_s, "swapped"/"reversed"): from t_s on
    batteries: tuple[BatterySpec, ...] = ()  # simulated batteries reported as Telemetry battery_v
    seed: int = 0
    watchdog_s: float = 0.5
    require_arm: bool = False  # vehicles start disarmed and need an ArmCommand (real-time fleet)
    _pending: deque[MocapFrame] = field(default_factory=deque)

    def __post_init__(self) -> None:
        warm_up_kernels()  # compiled (or loaded from numba's cache) now, never inside a run's loop
        self.rng = np.random.default_rng(self.seed)
        self.uavs = [s for s in self.specs if s.kind == "uav"]
        self.ugvs = [s for s in self.specs if s.kind == "ugv"]
        self.uav_index = {s.name: i for i, s in enumerate(self.uavs)}
        self.ugv_index = {s.name: i for i, s in enumerate(self.ugvs)}
        self.quad: QuadrotorBackend | None = None
        if self.uavs:
            qp = self.uavs[0].quad or QuadrotorParams()
            self.quad = QuadrotorBackend(
                qp,
                np.array([[s.pose0[0], s.pose0[1], s.pose0[2]] for s in self.uavs]),
                np.array([s.pose0[3] for s in self.uavs]),
            )
        self.ground: UnicycleBackend | None = None
        if self.ugvs:
            self.ground = UnicycleBackend(
                [s.ugv or UnicycleParams() for s in self.ugvs],
                np.array([[s.pose0[0], s.pose0[1], s.pose0[3]] for s in self.ugvs]),
            )
        self.onboard = {
            s.name: _Onboard(
                gamma_true=(0.0,) * (4 if s.kind == "uav" else 2),
                gamma_reported=(0.0,) * (4 if s.kind == "uav" else 2),
                armed=not self.require_arm,
            )
            for s in self.specs
        }
        for name, t_s, kind in self.miswired:
            self.onboard[name].miswired += ((t_s, kind),)
        for b in self.batteries:
            self.onboard[b.vehicle].battery = b
        self._faults = sorted(self.faults, key=lambda f: f.t_s)
        self._fault_i = 0
        self._fdd_due_t = -math.inf  # see _fdd_and_heartbeats
        self._mocap_div = max(1, round(1.0 / (self.mocap.rate_hz * self.clock.step_s)))
        self._frame_no = 0
        self._body_ids = np.array([s.body_id for s in self.specs])
        self.frames_sampled = 0

    # ------------------------------------------------------------------ vehicle side of the wire
    @cached_property
    def _vehicle_ends(self) -> list[tuple[SimVehicleSpec, LoopbackPort | None, _Onboard]]:
        """(spec, port, on-board state) of every vehicle, in spec order."""
        return [(s, self.ports.get(s.name), self.onboard[s.name]) for s in self.specs]

    @cached_property
    def _command_ends(self) -> list[tuple[SimVehicleSpec, LoopbackPort | None, _Onboard, int | None, int | None]]:
        """:attr:`_vehicle_ends` with each vehicle's row in its backend: (…, UGV row, UAV row), the row
        None for the other kind (and for a vehicle whose backend is missing): its setpoints are ignored."""
        ground_row = self.ugv_index if self.ground is not None else {}
        quad_row = self.uav_index if self.quad is not None else {}
        return [
            (s, port, ob, ground_row.get(s.name) if s.kind == "ugv" else None,
             quad_row.get(s.name) if s.kind == "uav" else None)
            for s, port, ob in self._vehicle_ends
        ]  # fmt: skip

    def _receive(self, now: float) -> None:
        ground, quad, watchdog_s = self.ground, self.quad, self.watchdog_s
        for s, port, ob, ugv_row, uav_row in self._command_ends:
            got = port.receive() if port is not None else []
            if got and not ob.link_up:
                got = []  # the radio is cut: what arrives meanwhile is lost, never delivered after the cut
            for cmd in got:
                ob.last_cmd_t = now
                if isinstance(cmd, ArmCommand):
                    assert port is not None
                    self._arm(s, ob, cmd, now, port)
                elif isinstance(cmd, StopCommand):
                    if not ob.stopped or not ob.latched:
                        log.info("vehicle %s: stop (%s) received at t=%.4f", s.name, cmd.reason, now)
                    ob.stopped = True
                    # the first latching reason is kept, but a final one (e-stop, the end) always wins
                    if cmd.reason in _LATCHING and (not ob.latched or cmd.reason in _FINAL):
                        ob.latched, ob.latch_reason = True, cmd.reason
                    ob.armed = ob.armed and cmd.reason != "estop"  # an e-stop is a forced disarm
                    self._apply_stop(s)
                    assert port is not None
                    port.send(StopAck(s.name, now, cmd.reason, cmd.seq))  # confirmed, as a vehicle should
                elif ob.latched:
                    continue
                elif not ob.armed:
                    ob.ignored_disarmed += 1
                elif isinstance(cmd, WheelSpeedCommand) and ugv_row is not None and ground is not None:
                    ob.stopped = False
                    right, left = cmd.right_radps, cmd.left_radps
                    for t_s, kind in ob.miswired:
                        if now + _TIME_EPS_S >= t_s:
                            right, left = (left, right) if kind == "swapped" else (-right, -left)
                    ground.set_wheels(ugv_row, right, left)
                elif isinstance(cmd, MotorPwmCommand) and uav_row is not None and quad is not None:
                    ob.stopped = False
                    quad.set_pwm(uav_row, cmd.pwm)
            # watchdog: a real vehicle stops by itself when its commands stop arriving
            if not ob.stopped and now - ob.last_cmd_t > watchdog_s and ob.last_cmd_t > -math.inf:
                ob.stopped = True
                self._apply_stop(s)

    def _arm(self, s: SimVehicleSpec, ob: _Onboard, cmd: ArmCommand, now: float, port: LoopbackPort) -> None:
        """Arm or disarm on request and answer with an ArmAck. Arming lifts a latched stop (the
        operator's ``rejoin``), but not an e-stop's or the end's (the run is over for this vehicle:
        refused). Refused too: disarming a UAV in the air (it must land first). A request for the
        state the vehicle is already in is accepted (requests are repeated until answered)."""
        if cmd.armed and ob.latched and ob.latch_reason not in _FINAL:
            # the operator takes the vehicle back (rejoin): its latched stop is lifted, it may drive again
            ok = True
            ob.latched, ob.latch_reason = False, ""
        elif cmd.armed == ob.armed:
            ok = True
        elif cmd.armed:
            ok = not ob.latched
        else:
            ok = not (s.kind == "uav" and self.quad is not None and self.quad.state[self.uav_index[s.name], 2] > 0.05)
            if ok:
                ob.stopped = True  # motors off, wheels at rest
                self._apply_stop(s)
        if ok:
            ob.armed = cmd.armed
        log.info("vehicle %s: %s request %s at t=%.4f", s.name, "arm" if cmd.armed else "disarm",
                 "accepted" if ok else "refused", now)  # fmt: skip
        port.send(ArmAck(s.name, now, ob.armed, ok, cmd.seq))

    def _apply_stop(self, s: SimVehicleSpec) -> None:
        if s.kind == "ugv" and self.ground is not None:
            self.ground.stop(self.ugv_index[s.name])

    def _failsafe_land(self) -> None:
        """On-board landing for stopped UAVs: level attitude, descend at 0.3 m/s, motors off on the ground."""
        if self.quad is None:
            return
        quad = self.quad
        p = quad.params
        for s in self.uavs:
            if not self.onboard[s.name].stopped:
                continue
            i = self.uav_index[s.name]
            x = quad.state[i].tolist()  # [pos(3), vel(3), euler(3), euler rate(3), motor level(4)]
            if x[2] <= 0.02:
                quad.set_pwm(i, (p.pwm_min,) * 4)
                continue
            roll, pitch = x[6], x[7]
            rr, pr, yr = x[9], x[10], x[11]
            u_phi = p.jxx_kgm2 * (-16.0 * roll - 8.0 * rr)
            u_theta = p.jyy_kgm2 * (-16.0 * pitch - 8.0 * pr)
            u_psi = p.jzz_kgm2 * (-4.0 * yr)
            vz_err = -0.3 - x[5]
            uz = p.mass_kg * (p.gravity_mps2 + 2.0 * vz_err) / max(math.cos(roll) * math.cos(pitch), 0.5)
            f12 = (uz + u_psi / p.k_yaw_nm) / 2
            f34 = (uz - u_psi / p.k_yaw_nm) / 2
            f1, f2 = (f12 + u_theta / p.arm_m) / 2, (f12 - u_theta / p.arm_m) / 2
            f3, f4 = (f34 + u_phi / p.arm_m) / 2, (f34 - u_phi / p.arm_m) / 2
            quad.set_pwm(i, tuple(f / p.k_thrust_n for f in (f1, f2, f3, f4)))

    def _fdd_and_heartbeats(self, now: float) -> None:
        """Apply the scheduled faults whose time has come; each vehicle with a link sends its due heartbeat,
        battery telemetry and FDD report (γ reported once the detection delay has passed, with noise).

        Most ticks nothing is due: before :attr:`_fdd_due_t` (taken after every pass, reset by a fault
        injection and a link change) it returns at once.
        """
        if now < self._fdd_due_t:
            return
        while self._fault_i < len(self._faults) and self._faults[self._fault_i].t_s <= now + 1e-12:
            f = self._faults[self._fault_i]
            self._fault_i += 1
            ob = self.onboard[f.vehicle]
            ob.gamma_true = f.gamma
            ob.gamma_change_t = now
            if f.vehicle in self.ugv_index and self.ground is not None:
                self.ground.set_loss(self.ugv_index[f.vehicle], f.gamma[0], f.gamma[1])
            elif f.vehicle in self.uav_index and self.quad is not None:  # its motors lose thrust
                self.quad.set_motor_effectiveness(self.uav_index[f.vehicle], [1.0 - g for g in f.gamma])
        for s, port, ob in self._vehicle_ends:
            if port is None or not ob.link_up:
                continue
            if now >= ob.next_hb_t - _TIME_EPS_S:
                port.send(Heartbeat(s.name, now, ob.hb_seq))
                ob.hb_seq += 1
                ob.next_hb_t = next_on_grid(now, 1.0 / self.fdd.heartbeat_rate_hz)
            if now - ob.gamma_change_t >= self.fdd.detection_delay_s - _TIME_EPS_S:
                ob.gamma_reported = ob.gamma_true
            if ob.battery is not None and now >= ob.next_battery_t - _TIME_EPS_S:
                port.send(Telemetry(s.name, now, (("battery_v", ob.battery.volts(now)),)))
                ob.next_battery_t = next_on_grid(now, 1.0 / ob.battery.rate_hz)
            if now >= ob.next_fault_t - _TIME_EPS_S:
                noisy = [
                    min(max(g + (self.rng.normal(0.0, self.fdd.noise_std) if g > 0 else 0.0), 0.0), 1.0)
                    for g in ob.gamma_reported
                ]
                port.send(FaultReport(s.name, now, tuple(noisy), ob.fault_seq))
                ob.fault_seq += 1
                ob.next_fault_t = next_on_grid(now, 1.0 / self.fdd.report_rate_hz)
        self._fdd_due_t = self._fdd_next_due()

    def _fdd_next_due(self) -> float:
        """A time before which :meth:`_fdd_and_heartbeats` has nothing to do: the earliest of the next
        scheduled fault, and of each linked vehicle's next heartbeat, battery telemetry, FDD report and
        (while its γ has not been reported) the end of its detection delay, less :data:`_DUE_MARGIN_S`
        (so a pass at that time makes each of its own comparisons as ever). A vehicle whose link is cut
        sends nothing until :meth:`set_link` restores it."""
        t = self._faults[self._fault_i].t_s if self._fault_i < len(self._faults) else math.inf
        for _, port, ob in self._vehicle_ends:
            if port is None or not ob.link_up:
                continue
            t = min(t, ob.next_hb_t, ob.next_fault_t)
            if ob.battery is not None:
                t = min(t, ob.next_battery_t)
            if ob.gamma_reported is not ob.gamma_true:
                t = min(t, ob.gamma_change_t + self.fdd.detection_delay_s)
        return t - _DUE_MARGIN_S

    def inject_fault(self, vehicle: str, gamma: tuple[float, ...]) -> None:
        """Apply a loss of effectiveness now (operator fault injection in experiments)."""
        now = self.clock.now()
        self._faults.insert(self._fault_i, ScheduledFault(now, vehicle, gamma))
        self._fdd_due_t = -math.inf

    def set_link(self, vehicle: str, up: bool) -> None:
        """Cut or restore a vehicle's radio (both directions), for link-loss experiments."""
        self.onboard[vehicle].link_up = up
        self._fdd_due_t = -math.inf  # a restored link's messages may be due
        port = self.ports.get(vehicle)
        medium = getattr(port, "medium", None)
        if medium is not None:  # loopback: the medium itself drops the datagrams
            medium.set_connected(port.channel_name, up)  # type: ignore[union-attr]

    # ------------------------------------------------------------------ physics and mocap
    def advance(self, n_steps: int) -> None:
        """Run ``n_steps`` physics steps, advancing the clock; commands are read at the start.

        The commands are held over the whole call, so each backend integrates the stretch up to the
        next mocap sample in one ``step_n`` call (the same result as single steps, to rounding); a UAV in
        its on-board landing failsafe is integrated step by step, since the failsafe sets its PWM at
        every physics step. A mocap frame is sampled whenever the clock reaches a multiple of the
        mocap period.
        """
        now = self.clock.now()
        for name, t0, t1 in self.link_outages:
            up = not (t0 <= now < t1)
            if up != self.onboard[name].link_up:
                self.set_link(name, up)
        self._receive(now)
        self._fdd_and_heartbeats(now)
        dt = self.clock.step_s
        div = self._mocap_div
        quad, ground = self.quad, self.ground
        landing = quad is not None and any(ob.stopped for ob in self._uav_onboard)
        left = n_steps
        while left > 0:
            k = min(left, div - self.clock.ticks % div)  # steps up to the next mocap sample (or the end)
            if quad is not None:
                if landing:
                    for _ in range(k):
                        self._failsafe_land()
                        quad.step(dt)
                else:
                    quad.step_n(dt, k)
            if ground is not None:
                ground.step_n(dt, k)
            self.clock.advance(k)
            left -= k
            if self.clock.ticks % div == 0:
                self._sample_mocap()

    @cached_property
    def _uav_onboard(self) -> list[_Onboard]:
        """The UAVs' on-board states, in backend order."""
        return [self.onboard[s.name] for s in self.uavs]

    @cached_property
    def _spec_row_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """:attr:`_spec_rows` as integer arrays (for :func:`sim_backends.kernels.mocap_sample`)."""
        uav_rows, ugv_rows = self._spec_rows
        return np.array(uav_rows, dtype=np.intp), np.array(ugv_rows, dtype=np.intp)

    @cached_property
    def _spec_rows(self) -> tuple[list[int], list[int]]:
        """Positions in ``specs`` of the UAVs (backend order) and of the UGVs (backend order)."""
        return (
            [k for k, s in enumerate(self.specs) if s.kind == "uav"],
            [k for k, s in enumerate(self.specs) if s.kind == "ugv"],
        )

    def true_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """True positions (n,3) and quaternions (n,4) of every vehicle, in spec order."""
        pos = np.zeros((len(self.specs), 3))
        quat = np.zeros((len(self.specs), 4))
        uav_rows, ugv_rows = self._spec_rows
        if self.quad is not None:
            p, q = self.quad.poses()
            pos[uav_rows], quat[uav_rows] = p, q
        if self.ground is not None:
            p, q = self.ground.poses()
            pos[ugv_rows], quat[ugv_rows] = p, q
        return pos, quat

    def _spec_pos(self, name: str) -> int:
        for k, s in enumerate(self.specs):
            if s.name == name:
                return k
        raise KeyError(name)

    def _sample_mocap(self) -> None:
        """Sample every vehicle's true pose with noise and dropouts into a frame released ``latency_s`` later.

        The random draws are, in order and shape, position noise ``(n, 3)``, rotation noise ``(n, 3)``
        and dropout uniforms ``(n,)`` (each only when enabled), so a seed gives the same stream as
        ever. Small teams perturb with the compiled sampler (both noises drawn as standard normals in one
        call, the same stream: see :attr:`_mocap_buffers`), large ones with numpy.
        """
        t = self.clock.now()
        n = len(self.specs)
        m = self.mocap
        rng = self.rng
        if n <= _MOCAP_SCALAR_MAX_N:
            uav_rows, ugv_rows = self._spec_row_arrays
            draws, z_pos, pos_sigma, z_rot, rot_sigma, out = self._mocap_buffers
            if draws is not None:
                rng.standard_normal(out=draws)
            mocap_sample(
                self.quad.state if self.quad is not None else _NO_ROWS_16,
                uav_rows,
                self.ground.pose if self.ground is not None else _NO_ROWS_3,
                ugv_rows,
                z_pos,
                pos_sigma,
                z_rot,
                rot_sigma,
                out,
            )
            poses = out.tolist()
        else:
            pa, qa = self.true_poses()
            if m.noise_pos_m > 0:
                pa = pa + rng.normal(0.0, m.noise_pos_m, size=(n, 3))
            if m.noise_rot_rad > 0:
                qa = _perturb(qa, rng.normal(0.0, m.noise_rot_rad, size=(n, 3)))
            poses = np.concatenate((pa, qa), axis=1).tolist()
        valid = [True] * n
        if m.dropout_prob > 0:
            valid = (rng.random(n) >= m.dropout_prob).tolist()
        body_ids = self._mocap_body_ids
        for body, t0, t1 in m.outages:
            if t0 <= t < t1:
                for k, b in enumerate(body_ids):
                    if b == body:
                        valid[k] = False
        self._frame_no += 1
        self.frames_sampled += 1
        # The frame is captured at t and reaches the ground station latency_s later.
        self._pending.append(
            _make_frame(t + m.latency_s, self._frame_no, m.latency_s, body_ids, poses, valid, self._names)
        )

    @cached_property
    def _mocap_buffers(self) -> tuple[np.ndarray | None, np.ndarray, float, np.ndarray, float, np.ndarray]:
        """The compiled sampler's arguments, reused by every frame: ``(draws, position noise, its σ,
        rotation noise, its σ, poses out)``. ``draws`` (None without noise) takes a frame's standard normal
        draws in one call: the position noise rows, then the rotation noise rows (each only when enabled:
        the order and shape of the draws as ever), of which the noise arrays are views (zero-row arrays
        when off). The poses (n, 7) are read out with ``tolist``, so their reuse is safe."""
        n, m = len(self.specs), self.mocap
        on_pos, on_rot = m.noise_pos_m > 0, m.noise_rot_rad > 0
        draws = np.empty((on_pos + on_rot, n, 3)) if on_pos or on_rot else None
        z_pos = draws[0] if draws is not None and on_pos else _NO_ROWS_3
        z_rot = draws[-1] if draws is not None and on_rot else _NO_ROWS_3
        return draws, z_pos, float(m.noise_pos_m), z_rot, float(m.noise_rot_rad), np.empty((n, 7))

    @cached_property
    def _names(self) -> list[str]:
        """Vehicle names in spec order."""
        return [s.name for s in self.specs]

    @cached_property
    def _mocap_body_ids(self) -> list[int]:
        """Rigid-body ids in spec order, as Python ints."""
        return [int(b) for b in self._body_ids]

    def released_frames(self, now_s: float) -> list[MocapFrame]:
        """Frames whose arrival time has come, oldest first (removed from the pending queue)."""
        out = []
        while self._pending and self._pending[0].t_s <= now_s + 1e-12:
            out.append(self._pending.popleft())
        return out


def _perturb(quat: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """Right-multiply unit quaternions (n,4, xyzw) by small rotations given as rotation vectors (n,3)."""
    ang = np.linalg.norm(rotvec, axis=1, keepdims=True)
    half = 0.5 * ang
    s = np.where(ang > 1e-12, np.sin(half) / np.maximum(ang, 1e-12), 0.5)
    dq = np.concatenate([rotvec * s, np.cos(half)], axis=1)
    x1, y1, z1, w1 = quat.T
    x2, y2, z2, w2 = dq.T
    out = np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=1,
    )
    result: np.ndarray = out / np.linalg.norm(out, axis=1, keepdims=True)
    return result
