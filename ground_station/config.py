"""Experiment configuration: YAML in, typed frozen objects out, checked once before anything starts.

Layering (Crazyswarm2 style): ``defaults.<kind>`` → ``vehicle_types.<type>`` → the vehicle's own keys,
deep-merged per vehicle before validation. Unknown keys, wrong types, out-of-range values and
inconsistent rates are refused with an error naming the exact path, for example
``vehicles[2].limits.wheel_speed_radps: must be > 0``.

``--set dotted.path=value`` overrides are applied to the raw YAML tree before layering; list items
are addressed by index (``vehicles[1].rigid_body_id=4``) or, for vehicles, by name
(``vehicles.f1.rigid_body_id=4``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from drivers.codec import CodecContext
from drivers.registry import check_url
from drivers.url import DriverUrl, DriverUrlError

from .params import QuadrotorParams, UnicycleParams

CONFIG_VERSION = 1
T = TypeVar("T")


class ConfigError(ValueError):
    """One or more problems in an experiment definition. ``issues`` holds ``(path, message)`` pairs."""

    def __init__(self, issues: Sequence[tuple[str, str]], source: str = "") -> None:
        self.issues = list(issues)
        self.source = source
        head = f"{source}: " if source else ""
        lines = [f"{p}: {m}" if p else m for p, m in self.issues]
        super().__init__(head + f"{len(lines)} problem(s)\n  " + "\n  ".join(lines))


class _Frozen(BaseModel):
    # strict: a number is a number (YAML ``true`` is not 1.0, ``"1"`` is not a body id), a flag is true or
    # false; only a pair (:data:`XY`) may come as the list YAML writes it
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


Pos = Annotated[float, Field(allow_inf_nan=False)]
PosF = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Unit = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
XY = Annotated[tuple[Pos, Pos], Field(strict=False)]
"""A point or an interval, ``[x, y]`` in YAML (a list: a strict tuple would refuse it)."""


# --------------------------------------------------------------------------------- vehicles


class InitialPose(_Frozen):
    """Where a vehicle stands at the start."""

    x_m: Pos = 0.0
    """Where the vehicle stands at the start, mocap frame [m] (simulated fleets start there; in the lab the
    pre-flight check wants it within ``realtime.preflight.max_start_offset_m``)."""
    y_m: Pos = 0.0
    """The same along y [m]."""
    z_m: NonNeg = 0.0
    """Height at the start [m] (0: on the ground)."""
    heading_deg: Pos = 0.0
    """Heading at the start [°], counter-clockwise from the mocap's x axis."""


class UavPhysical(_Frozen):
    """The quadrotor's model (paper Eqs. 2–4, Table 1): the simulator's, and the controller design's."""

    mass_kg: PosF = 1.4
    """Mass [kg] (paper Table 1)."""
    jxx_kgm2: PosF = 0.03
    """Moment of inertia about the body x axis [kg·m²]."""
    jyy_kgm2: PosF = 0.03
    """Moment of inertia about the body y axis [kg·m²]."""
    jzz_kgm2: PosF = 0.04
    """Moment of inertia about the body z axis [kg·m²]."""
    arm_m: PosF = 0.2
    """Distance from the centre to a motor [m]."""
    k_thrust_n: PosF = 120.0
    """Thrust per PWM unit of one motor, F = K·u [N] (the hover PWM is M g / 4K)."""
    k_yaw_nm: PosF = 4.0
    """Yaw torque per PWM unit [N·m]."""
    motor_bw_radps: PosF = 15.0
    """Motor bandwidth, first-order lag from PWM to thrust [rad/s]."""


class UavLimits(_Frozen):
    """What the leader may be commanded."""

    pwm_min: Unit = 0.0
    """Lowest motor command sent (every PWM command is clamped to [pwm_min, pwm_max])."""
    pwm_max: Annotated[float, Field(gt=0, le=1)] = 0.05
    """Highest motor command sent."""
    max_tilt_deg: Annotated[float, Field(gt=0, lt=60)] = 15.0
    """Roll and pitch references are limited to this [°]."""

    @model_validator(mode="after")
    def _order(self) -> UavLimits:
        if self.pwm_min >= self.pwm_max:
            raise ValueError(f"pwm_min ({self.pwm_min}) must be < pwm_max ({self.pwm_max})")
        return self


class UgvPhysical(_Frozen):
    """The ground robot's model (paper Eqs. 5–7)."""

    wheel_radius_m: PosF = 0.05
    """Wheel radius r [m] (paper Eq. 7)."""
    half_track_m: PosF = 0.12
    """Half the distance between the wheels, h [m]."""


class UgvLimits(_Frozen):
    """What a ground robot may be commanded."""

    wheel_speed_radps: PosF = 12.0
    """Every wheel-speed command is clamped to ±this [rad/s]; also the robot's top speed in the controllers."""
    safety_radius_m: PosF = 0.2
    """The robot's radius for collision avoidance [m]."""


class BatteryConfig(_Frozen):
    """A vehicle's battery limits (:mod:`ground_station.battery`), on the voltage it reports."""

    warn_v: PosF
    """Below this the operator is told (once)."""
    critical_v: PosF
    """Below this for ``confirm_s`` the vehicle is taken out: a ground robot stopped and removed, the leader landed."""
    confirm_s: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 1.0
    """How long the voltage must stay below ``critical_v`` before the vehicle is taken out [s]."""

    @model_validator(mode="after")
    def _order(self) -> BatteryConfig:
        if not self.warn_v > self.critical_v:
            raise ValueError(f"warn_v ({self.warn_v:g}) must be above critical_v ({self.critical_v:g})")
        return self


class _VehicleBase(_Frozen):
    name: Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_\-]{0,31}$")]
    """The vehicle's name: in the formation, the logs, the operator's commands."""
    type: str = ""
    """A key of ``vehicle_types``: its settings are layered under this vehicle's own."""
    enabled: bool = True
    """false: left out of the run (not simulated, not commanded, not in the formation)."""
    rigid_body_id: Annotated[int, Field(ge=0, le=65535)]
    """The Motive rigid body (streaming id) that tracks the vehicle."""
    rigid_body_name: str = ""
    """Take the rigid body of this name instead (Motive's asset name, matched on the stream's model
    definitions); "": by id."""
    transport: str
    """Where its commands go: a URL (``loopback://``, ``mavlink+udpout://host:port``, ``mavlink+udpin``,
    ``mavlink+tcp``, ``mavlink+tcpin``, ``mavlink+serial``, ``can+socketcand``, ``can+socketcan``,
    ``can+virtual``, ``zenoh``; ``docs/transports.md``)."""
    forward_mocap: bool = False
    """Send the vehicle its own mocap pose (MAVLink ATT_POS_MOCAP, Zenoh ``<prefix>/<vehicle>/pose``)."""
    initial_pose: InitialPose = InitialPose()
    battery: BatteryConfig | None = None
    """None: the vehicle's battery is not watched (its reported voltage is only logged)."""


class UavVehicleConfig(_VehicleBase):
    kind: Literal["uav"]
    """A quadrotor (the leader)."""
    physical: UavPhysical = UavPhysical()
    limits: UavLimits = UavLimits()

    @property
    def n_actuators(self) -> int:
        return 4

    def quadrotor_params(self) -> QuadrotorParams:
        return QuadrotorParams(**self.physical.model_dump(), pwm_min=self.limits.pwm_min, pwm_max=self.limits.pwm_max)


class UgvVehicleConfig(_VehicleBase):
    kind: Literal["ugv"]
    """A differential-drive ground robot (a follower)."""
    physical: UgvPhysical = UgvPhysical()
    limits: UgvLimits = UgvLimits()

    @property
    def n_actuators(self) -> int:
        return 2

    def unicycle_params(self) -> UnicycleParams:
        return UnicycleParams(
            wheel_radius_m=self.physical.wheel_radius_m,
            half_track_m=self.physical.half_track_m,
            wheel_speed_max_radps=self.limits.wheel_speed_radps,
            safety_radius_m=self.limits.safety_radius_m,
        )


VehicleConfig = Annotated[UavVehicleConfig | UgvVehicleConfig, Field(discriminator="kind")]


# --------------------------------------------------------------------------------- formation


class SlotConfig(_Frozen):
    """A slot around the leader, in the leader's frame."""

    distance_m: PosF
    """Distance from the leader [m] (paper: l)."""
    angle_deg: Annotated[float, Field(ge=-360, le=360)]
    """Bearing from the leader's heading [°], counter-clockwise (paper: ψ)."""


class FormationConfig(_Frozen):
    """The leader–follower formation: who leads, each follower's slot, the shapes re-assignment may use."""

    leader: str
    """The name of the vehicle the followers keep their slots around (a UAV)."""
    followers: dict[str, SlotConfig]
    """Follower name → its slot at the start."""
    heading: Literal["leader_yaw"] = "leader_yaw"
    """The slots turn with the leader's yaw (the only option)."""
    shapes: dict[int, list[SlotConfig]] = Field(default_factory=dict)
    """Number of active followers → the shape re-assignment chooses slots from (a list of that many slots);
    missing numbers use the built-in shapes for 1–6 followers."""

    @field_validator("shapes", mode="before")
    @classmethod
    def _count_keys(cls, v: Any) -> Any:
        """A follower count given as text (``--set formation.shapes.3=…`` names it in a path) is a number."""
        if isinstance(v, Mapping):
            return {int(k) if isinstance(k, str) and k.isdigit() else k: x for k, x in v.items()}
        return v


# --------------------------------------------------------------------------------- trajectory


class LinePath(_Frozen):
    type: Literal["line"]
    """Straight to ``end_m``."""
    end_m: XY
    """Where the line ends, [x, y] [m]."""
    speed_mps: PosF
    """Cruise speed [m/s] (trapezoidal profile with ``trajectory.accel_mps2``)."""


class CirclePath(_Frozen):
    type: Literal["circle"]
    """Straight to the nearest point of the circle, then ``laps`` turns."""
    center_m: XY
    """The circle's centre, [x, y] [m]."""
    radius_m: PosF
    """Its radius [m]."""
    speed_mps: PosF
    """Cruise speed [m/s]."""
    laps: PosF = 1.0
    """Turns to fly (fractions allowed)."""
    direction: Literal["ccw", "cw"] = "ccw"
    """``ccw`` or ``cw`` seen from above."""


class WaypointPath(_Frozen):
    type: Literal["waypoints"]
    """A polyline through ``points_m``."""
    points_m: Annotated[list[XY], Field(min_length=1)]
    """The waypoints, [[x, y], …] [m]."""
    speed_mps: PosF
    """Cruise speed [m/s]."""
    loop: bool = False
    """Back to the first point at the end (a closed polyline)."""


class HoverPath(_Frozen):
    type: Literal["hover"]
    """Stay over the take-off point."""


class TrajectoryConfig(_Frozen):
    """The leader's reference: take-off, hover, then a planar path (``ground_station.trajectory``)."""

    takeoff_height_m: Annotated[float, Field(gt=0, le=5)] = 1.0
    """The leader's flight height [m] (a minimum-jerk climb)."""
    takeoff_start_s: NonNeg = 1.0
    """When the climb starts [s of mission time]."""
    takeoff_duration_s: PosF = 4.0
    """How long the climb takes [s]."""
    path_start_s: NonNeg = 8.0
    """When the path starts [s]; the leader hovers from the end of the climb until then."""
    accel_mps2: PosF = 0.05
    """Acceleration and braking of the path's trapezoidal speed profile [m/s²]."""
    yaw_deg: Pos = 0.0
    """The leader's yaw reference [°] (the formation turns with it)."""
    path: Annotated[LinePath | CirclePath | WaypointPath | HoverPath, Field(discriminator="type")]
    """The planar path after take-off: ``line``, ``circle``, ``waypoints`` or ``hover``."""

    @model_validator(mode="after")
    def _phases(self) -> TrajectoryConfig:
        if self.path_start_s < self.takeoff_start_s + self.takeoff_duration_s:
            raise ValueError(
                f"path_start_s ({self.path_start_s}) must be >= takeoff_start_s + takeoff_duration_s "
                f"({self.takeoff_start_s + self.takeoff_duration_s})"
            )
        return self


# --------------------------------------------------------------------------------- controller


class EstimatorConfig(_Frozen):
    """The pose tracker (an alpha–beta filter per rigid body) and its outlier gate."""

    alpha: Annotated[float, Field(gt=0, le=1)] = 0.6
    """Position gain of the alpha–beta tracker (1: take each measurement as it is)."""
    beta: Annotated[float, Field(gt=0, le=2)] = 0.15
    """Velocity gain of the tracker."""
    gate_m: PosF | None = 0.3
    """Innovation gate: a rigid body's measurement this far [m] from where the tracker predicts it is
    an outlier (a swapped or ghost marker), refused and counted (``summary.json`` → ``mocap`` →
    ``outliers``); the body ages as if unseen (hold after ``mocap_hold_s``) until a measurement fits
    again, or 0.25 s have passed, after which the next one is taken as it is. None: no gate."""
    gate_deg: PosF | None = 30.0
    """The same for the orientation: turned by more than this [°] about any axis."""


class ControllerConfig(_Frozen):
    """The controllers: rates, the UAV's sliding mode + LQR, the followers' MPC and feedback linearisation."""

    rate_hz: PosF = 50.0
    """The control rate [Hz]: supervisor, MPC, feedback linearisation, wheel commands, the UAV's outer loop
    (paper: 50 Hz)."""
    uav_inner_multiple: Annotated[int, Field(ge=1, le=20)] = 4
    """The UAV's inner loop (sliding mode, motor PWM) and the loop's tick run this many times faster than
    ``rate_hz``."""
    uav: dict[str, Any] = Field(default_factory=dict)
    """The UAV controller's gains (section ``controller.uav``)."""
    mpc: dict[str, Any] = Field(default_factory=dict)
    """The formation MPC's settings (section ``controller.mpc``)."""
    xi_min_mps: PosF = 0.02
    """Feedback linearisation: the lowest forward speed ξ used to invert the model [m/s] (the linearisation is
    singular at 0)."""
    estimator: EstimatorConfig = EstimatorConfig()


# --------------------------------------------------------------------------------- simulation


class Outage(_Frozen):
    """A time window during which something is lost (a rigid body for the mocap, or a radio link)."""

    vehicle: str
    """The vehicle concerned."""
    start_s: NonNeg
    """From [s]."""
    end_s: NonNeg
    """Until [s] (after ``start_s``)."""

    @model_validator(mode="after")
    def _order(self) -> Outage:
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be > start_s ({self.start_s})")
        return self


class MocapSimConfig(_Frozen):
    """The simulated motion capture (noise, latency, dropouts)."""

    rate_hz: PosF = 200.0
    """Frames per second of the simulated mocap."""
    noise_pos_m: NonNeg = 0.0002
    """Standard deviation of the position noise [m]."""
    noise_rot_deg: NonNeg = 0.05
    """Standard deviation of the orientation noise [°]."""
    latency_s: NonNeg = 0.004
    """A frame is delivered this long after the poses it holds were taken [s]."""
    dropout_prob: Annotated[float, Field(ge=0, lt=1)] = 0.0
    """Probability that a body is missing from a frame (independent draws)."""
    outages: list[Outage] = Field(default_factory=list)
    """Windows in which a rigid body is not tracked at all."""


class FddSimConfig(_Frozen):
    """The simulated vehicles' on-board FDD (paper Assumption 1) and heartbeats."""

    detection_delay_s: NonNeg = 0.5
    """A fault's γ is reported this long after it happens [s] (paper Assumption 1)."""
    noise_std: NonNeg = 0.01
    """Standard deviation of the reported γ's noise."""
    report_rate_hz: PosF = 10.0
    """FDD reports per second."""
    heartbeat_rate_hz: PosF = 1.0
    """Heartbeats per second."""


class FaultEvent(_Frozen):
    t_s: NonNeg
    """When the fault happens [s]."""
    vehicle: str
    """The vehicle that has it."""
    gamma: Annotated[list[Unit], Field(min_length=1)]
    """Loss of effectiveness per actuator, 0 (healthy) to 1 (dead): 4 values for a UAV's motors, 2 for a UGV's
    wheels (right, left)."""


class MiswiredWheels(_Frozen):
    """From ``t_s`` on, the simulated robot's motors are wired wrong: ``swapped`` — the right wheel
    runs the left command and the left wheel the right one (motors plugged into each other's driver);
    ``reversed`` — both wheels turn the other way (motor polarity, or a rigid body defined with the
    robot turned around). Its actuators work, so its FDD reports nothing; a reversed robot drives away
    from its slot. What a geofence is for."""

    vehicle: str
    """The robot concerned."""
    t_s: NonNeg = 0.0
    """From when [s]."""
    kind: Literal["swapped", "reversed"] = "reversed"
    """``swapped`` or ``reversed`` (above)."""


class BatterySim(_Frozen):
    """A simulated vehicle's battery: reported (``Telemetry`` ``battery_v``) at ``rate_hz`` from the
    start, falling linearly from ``start_v``; ``drop_v``/``drop_at_s``: a sudden fall (a dead cell)."""

    vehicle: str
    """The vehicle whose battery is simulated."""
    start_v: PosF = 12.4
    """Voltage at the start [V]."""
    drain_v_per_s: NonNeg = 0.0
    """Linear fall [V/s]."""
    rate_hz: PosF = 2.0
    """Telemetry reports per second."""
    drop_at_s: NonNeg | None = None
    """When the sudden fall happens [s] (null: none)."""
    drop_v: NonNeg = 0.0
    """How far it falls [V]."""


class SimulationConfig(_Frozen):
    """The simulated fleet (lockstep runs, and the loopback testbed's child processes)."""

    physics_rate_hz: PosF = 1000.0
    """Integration rate of the simulated vehicles [Hz] (a multiple of the loop's rate)."""
    mocap: MocapSimConfig = MocapSimConfig()
    """The simulated motion capture."""
    fdd: FddSimConfig = FddSimConfig()
    """The simulated on-board FDD and heartbeats."""
    faults: list[FaultEvent] = Field(default_factory=list)
    """Actuator faults to inject (the paper's cases)."""
    link_outages: list[Outage] = Field(default_factory=list)
    """Radio cuts (both ways): nothing the vehicle sends reaches the ground station, and what arrives
    for it meanwhile is lost (never delivered after the cut)."""
    miswired: list[MiswiredWheels] = Field(default_factory=list)
    """Robots whose motors are wired wrong (no FDD report)."""
    batteries: list[BatterySim] = Field(default_factory=list)
    """Simulated batteries (telemetry)."""
    watchdog_s: PosF = 0.5
    """A simulated vehicle stops by itself when no command has arrived for this long [s] (a UAV lands)."""


class CollisionConfig(_Frozen):
    """Collision avoidance between ground robots (:mod:`ground_station.ftcc.collision`).

    Default: the CBF safety filter alone (``cbf: true, impedance: false``), the option with no
    collision and the most reached formations in the fault campaign (``docs/campaign.md``); the
    paper's impedance scheme (§3.2) guarantees nothing and is kept, explicitly, by the paper configs.
    """

    impedance: bool = False
    """The paper's impedance scheme (§3.2) on the followers' references."""
    cbf: bool = True
    """The control-barrier-function safety filter on the followers' commands."""
    impedance_settings: dict[str, Any] = Field(default_factory=dict)
    """Its settings (section ``ftcc.collision.impedance_settings``)."""
    cbf_settings: dict[str, Any] = Field(default_factory=dict)
    """The filter's settings (section ``ftcc.collision.cbf_settings``)."""


class ReplannerConfig(_Frozen):
    """The trajectory re-planner after a non-severe fault (paper §3.1.2)."""

    mode: Literal["timescale", "paper"] = "timescale"
    """After a non-severe fault: ``timescale`` travels the same path slower (ṡ = 1 − γ); ``paper`` scales the
    reference by (1 − γ) as Eq. 18 is written (the path shrinks toward the origin)."""


class FtccConfig(_Frozen):
    """Fault-tolerant cooperative control (paper Sect. 3) and vehicle-loss handling."""

    enabled: bool = True
    """false: no supervisor decisions (faults are logged, nothing is re-assigned or re-planned); a robot
    whose pose is stale still holds still, and one lost (pose or link past its timeout) is still stopped."""
    assignment_cost: Literal["distance", "squared_distance"] = "squared_distance"
    """What the optimal slot assignment minimises over the survivors: the sum of distances or of squared
    distances to the new slots."""
    replanner: ReplannerConfig = ReplannerConfig()
    collision: CollisionConfig = CollisionConfig()
    supervisor: dict[str, Any] = Field(default_factory=dict)
    """Decision thresholds and timeouts (section ``ftcc.supervisor``)."""


class MocapConfig(_Frozen):
    """The mocap driver."""

    source: str = "sim://"
    """Where the poses come from: ``sim://`` (the simulator), ``natnet://…`` (OptiTrack Motive;
    ``docs/natnet.md``), ``replay://…`` (a capture or a run's log)."""


class PreflightConfig(_Frozen):
    """Real-time runs: the go/no-go check before the loop starts (``ground_station.preflight``)."""

    enabled: bool | None = None
    """None: on in the lab (no spawned fleet), off for simulated fleets unless asked."""
    window_s: PosF = 1.5
    """How long the go/no-go check watches the mocap and the links before the run [s]."""
    min_mocap_rate_hz: PosF = 80.0
    """Every configured rigid body must be seen at least this often [Hz]."""
    max_jump_m: PosF = 0.1
    """No step larger than this between consecutive frames of a body [m]."""
    max_age_s: PosF = 0.2
    """Every body's last frame younger than this at the end of the window [s]."""
    max_start_offset_m: PosF = 0.3
    """Each vehicle must stand within this distance (on the ground) of its ``initial_pose``."""


class SchedulingConfig(_Frozen):
    """Real-time runs: the OS scheduling of the loop thread and the mocap receive thread
    (``ground_station.rt_priority``). ``fifo`` (the default, as ros2_control) runs them before every
    normal process; without the permission the run goes on under the normal policy, with a warning."""

    policy: Literal["fifo", "rr", "other"] = "fifo"
    """The loop's scheduling policy: ``fifo``, ``rr`` (real-time) or ``other`` (normal)."""
    priority: Annotated[int, Field(ge=1, le=99)] = 50
    """Its real-time priority (1–99)."""
    other_threads: bool = True
    """The process's other threads (links, log writers) under the same policy one priority lower:
    they take the interpreter lock too, and one put aside by the scheduler while holding it would
    keep the loop waiting (``ground_station.rt_priority.apply_scheduling``)."""
    fleet_priority: Annotated[int, Field(ge=1, le=99)] | None = 40
    """Loopback testbed: the spawned fleet's processes (they stand for the vehicles and Motive, which
    have CPUs of their own) under ``policy`` at this priority, below the ground station's; None:
    normal policy (measured: starved by other load, their mocap stream lagged and the run failed)."""
    switch_interval_ms: PosF | None = 0.5
    """CPython's thread switch interval for the run (None: the interpreter's 5 ms): the longest a
    woken real-time thread waits for the interpreter lock held by another thread of the process."""
    cpus: list[Annotated[int, Field(ge=0)]] | None = None
    """The CPUs every thread of the ground station runs on from the loop's start (threads started
    later inherit them; ``summary.json`` → ``loop.scheduling.cpus``); None: wherever the OS puts
    them. On a lab PC: a core or two kept free of other work (``isolcpus=``, or ``taskset`` for the
    rest), so that the loop's caches stay warm between ticks. A CPU this process may not use refuses
    the run before anything starts."""
    fleet_cpus: list[Annotated[int, Field(ge=0)]] | None = None
    """Loopback testbed: the CPUs of the spawned fleet's processes (e.g. the ones ``cpus`` leaves)."""

    @model_validator(mode="after")
    def _cpu_lists(self) -> SchedulingConfig:
        for name in ("cpus", "fleet_cpus"):
            v = getattr(self, name)
            if v is not None and (not v or len(set(v)) != len(v)):
                raise ValueError(f"{name}: a non-empty list of distinct CPU numbers, got {v}")
        return self


class RealtimeConfig(_Frozen):
    """Real-time runs. With ``spawn_fleet`` the simulated fleet runs as a child process behind the
    real transports and serves NatNet on 127.0.0.1 (``natnet_port``); without it (the lab) the
    vehicles and Motive are real."""

    spawn_fleet: bool = False
    """Start the simulated fleet in child processes behind the real transports (loopback testbed); false: the
    lab."""
    natnet_port: Annotated[int, Field(ge=1024, le=65535)] = 15510
    """With ``spawn_fleet``: the UDP port of the NatNet emulator's command channel on 127.0.0.1."""
    natnet_version: Literal["3.0", "3.1", "4.0", "4.1", "4.2"] = "3.1"
    """With ``spawn_fleet``: the NatNet version the emulator speaks."""
    natnet_multicast: bool = False
    """With ``spawn_fleet``: the emulator sends frames to the multicast group on the loopback interface instead
    of unicast."""
    startup_timeout_s: PosF = 20.0
    """The spawned fleet must be ready within this [s], or the run is refused."""
    start_delay_s: PosF = 6.0
    """With spawn_fleet: t = 0 (loop, mission and the fleet's fault schedule) is this long after launch."""
    overrun_warn_ms: PosF = 2.0
    """A tick later than this is an overrun: counted, and an event [ms]."""
    tick_sync: Literal["mocap", "clock"] = "mocap"
    """``mocap``: each tick runs on the arrival of the mocap frame due for it (within ±½ period of its
    time on the fixed grid; without a frame, at the end of that window), so a frame's commands leave
    within one compute time of its arrival. ``clock``: ticks on the fixed grid, whatever the frames do.
    Sources that do not push frames (sim, replay) always tick on the clock."""
    scheduling: SchedulingConfig = SchedulingConfig()
    gc_freeze: bool = True
    """Move every object alive when the loop starts out of the garbage collector's reach
    (``gc.freeze()``), so that its collections during the run walk only the run's own objects
    (``ground_station.gc_pauses``; the pauses are in ``summary.json`` ``loop.gc``)."""
    preflight: PreflightConfig = PreflightConfig()
    shadow: bool = False
    """Compute and log every command from the live mocap, send none (the safe first step with new code)."""
    operator_channel: bool = True
    """Listen for ``ground-station ctl`` commands (e-stop, land, pause, resume, inject) on 127.0.0.1."""
    fleet_groups: list[list[str]] = Field(default_factory=list)
    """Vehicles simulated in processes of their own (one process per group); the rest share the main one."""
    pose_feed_port: Annotated[int, Field(ge=1024, le=65535)] = 15520
    """With ``fleet_groups``: the UDP port on 127.0.0.1 on which the main fleet process, which serves
    NatNet for every body, takes the true poses the group processes send it."""


class GeofenceConfig(_Frozen):
    """The lab's flight and driving volume (:mod:`ground_station.geofence`): a vehicle whose tracked
    position leaves it is stopped (a ground robot, removed from the formation) or landed (the
    leader); the followers' references are held ``margin_m`` inside it, and a config whose leader path,
    take-off height or formation slots leave that inner box is refused."""

    x_m: XY
    """[min, max] along the mocap's x axis [m]."""
    y_m: XY
    """[min, max] along the mocap's y axis [m]."""
    z_max_m: PosF
    """Ceiling for the UAV [m]."""
    margin_m: NonNeg = 0.2
    """The soft layer: references are held this far inside; leader path and slots must keep it."""
    confirm_s: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0
    """A vehicle is acted on once its tracked position has stayed outside this long (0: at the first
    control tick outside). Against a mocap glitch (a swapped marker for a frame) stopping a robot, at
    the cost of the distance it drives meanwhile."""

    @model_validator(mode="after")
    def _box(self) -> GeofenceConfig:
        from .geofence import Geofence

        Geofence.from_config(self)  # raises ValueError naming the bound
        return self


class SafetyConfig(_Frozen):
    """What the loop does to make sure a stop arrives, and when the run's record cannot be kept;
    the geofence."""

    stop_repeat_s: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] = 0.25
    """A stop command is sent again at every control tick for this long after the first (a datagram
    or frame can be lost; vehicles latch a stop, so a repeat changes nothing on one that got it). At
    the end of a run, on an error and on an abort, every stop is repeated once a control period for
    this long before the links close (real time; in lockstep, whose loopback loses nothing, the final
    stops go once). 0: each stop is sent once."""
    on_write_failure: Literal["abort", "continue"] = "abort"
    """A run file that cannot be written (a full disk, an I/O error in a background writer): ``abort``
    stops every vehicle (the UAV lands) and ends the run at the next control tick, since its record is
    incomplete from then on; ``continue`` flies on with a level-4 event (once a file) and the failure
    in ``summary.json``. In lockstep a failed write raises in the loop (the error path: all stopped)."""
    geofence: GeofenceConfig | None = None
    """None: no fence (a simulation); a lab's config should always have one."""


class OutputsConfig(_Frozen):
    """What a run writes into its directory."""

    dir: str = "runs"
    """Where run directories are made (``<dir>/<experiment>-<UTC time>``)."""
    mcap: bool = True
    """Write ``log.mcap`` (what ``replay`` and ``recover`` read)."""
    figures: bool = True
    """Draw the figures."""
    report: bool = True
    """Write ``report.html``."""
    metrics_window_s: PosF = 10.0
    """The summary's steady-state metrics cover the run's last this many seconds."""


class ExperimentConfig(_Frozen):
    version: Literal[1] = 1
    """The config format's version."""
    experiment: Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")]
    """The experiment's name (it names the run directory)."""
    description: str = ""
    """One line for people."""
    mode: Literal["lockstep", "realtime"] = "lockstep"
    """``lockstep``: simulation as fast as the machine goes; ``realtime``: the wall clock (the lab, or the
    loopback testbed with ``realtime.spawn_fleet``)."""
    seed: Annotated[int, Field(ge=0)] = 0
    """Every simulated random draw comes from it: the same seed, the same numbers."""
    duration_s: PosF
    """How long the experiment runs [s] (a real-time run then lands and stops)."""
    vehicles: Annotated[list[VehicleConfig], Field(min_length=1)]
    """The vehicles (section ``vehicles[]``)."""
    formation: FormationConfig
    trajectory: TrajectoryConfig
    controller: ControllerConfig = ControllerConfig()
    simulation: SimulationConfig = SimulationConfig()
    ftcc: FtccConfig = FtccConfig()
    mocap: MocapConfig = MocapConfig()
    realtime: RealtimeConfig = RealtimeConfig()
    safety: SafetyConfig = SafetyConfig()
    outputs: OutputsConfig = OutputsConfig()

    # ------------------------------------------------------------------ helpers
    def vehicle(self, name: str) -> VehicleConfig:
        for v in self.vehicles:
            if v.name == name:
                return v
        raise KeyError(name)

    @property
    def leader(self) -> VehicleConfig:
        return self.vehicle(self.formation.leader)

    @property
    def followers(self) -> list[VehicleConfig]:
        return [v for v in self.vehicles if v.name in self.formation.followers and v.enabled]

    @property
    def inner_rate_hz(self) -> float:
        return self.controller.rate_hz * self.controller.uav_inner_multiple

    def physics_steps_per_inner(self) -> int:
        return round(self.simulation.physics_rate_hz / self.inner_rate_hz)


# --------------------------------------------------------------------------------- loading


def _fmt_loc(loc: Sequence[int | str]) -> str:
    out = ""
    prev: int | str | None = None
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif (isinstance(prev, int) and part in ("uav", "ugv")) or part.startswith(("function-", "tagged-union")):
            pass
        elif part in ("line", "circle", "waypoints", "hover") and out.endswith("path"):
            continue
        else:
            out += ("." if out else "") + part
        prev = part
    return out


_GT = re.compile(r"Input should be greater than (?P<v>\S+)")
_GE = re.compile(r"Input should be greater than or equal to (?P<v>\S+)")
_LT = re.compile(r"Input should be less than (?P<v>\S+)")
_LE = re.compile(r"Input should be less than or equal to (?P<v>\S+)")


_WANTED = {
    "int_type": "an integer",
    "float_type": "a number",
    "bool_type": "true or false",
    "string_type": "text",
    "list_type": "a list",
    "tuple_type": "a list",
    "dict_type": "a mapping",
    "model_type": "a mapping",
}
"""Pydantic's strict type errors, as the experiment's author reads them."""


def _fmt_msg(err: Mapping[str, Any]) -> str:
    msg = str(err.get("msg", ""))
    typ = err.get("type", "")
    if typ == "extra_forbidden":
        return "unknown key"
    if typ == "missing":
        return "required key is missing"
    wanted = _WANTED.get(typ)
    if wanted is not None:
        return f"must be {wanted} (got {err.get('input')!r})"
    for rx, op in ((_GE, ">="), (_LE, "<="), (_GT, ">"), (_LT, "<")):
        m = rx.fullmatch(msg)
        if m:
            return f"must be {op} {m.group('v')}"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    inp = err.get("input")
    if typ.endswith("_type") or typ.endswith("_parsing"):
        return f"{msg} (got {inp!r})"
    return msg


def _deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _layer_vehicles(raw: dict[str, Any], issues: list[tuple[str, str]]) -> dict[str, Any]:
    defaults = raw.pop("defaults", {}) or {}
    types = raw.pop("vehicle_types", {}) or {}
    if not isinstance(defaults, Mapping):
        issues.append(("defaults", "must be a mapping of kind → settings"))
        defaults = {}
    if not isinstance(types, Mapping):
        issues.append(("vehicle_types", "must be a mapping of type name → settings"))
        types = {}
    for k in defaults:
        if k not in ("uav", "ugv"):
            issues.append((f"defaults.{k}", "unknown vehicle kind (expected uav or ugv)"))
    vehicles = raw.get("vehicles")
    if not isinstance(vehicles, list):
        return raw
    merged: list[Any] = []
    for i, v in enumerate(vehicles):
        if not isinstance(v, Mapping):
            merged.append(v)
            continue
        layer: dict[str, Any] = {}
        tname = v.get("type")
        if tname is not None:
            t = types.get(tname)
            if t is None:
                issues.append((f"vehicles[{i}].type", f"unknown vehicle type {tname!r}"))
                t = {}
            layer = _deep_merge(layer, t)
        kind = v.get("kind", layer.get("kind"))
        if kind in defaults and isinstance(defaults[kind], Mapping):
            layer = _deep_merge(defaults[kind], layer)
        merged.append(_deep_merge(layer, v))
    raw["vehicles"] = merged
    return raw


_SEG = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def _override_value(path: str, value_s: str) -> Any:
    """An override's value, parsed as YAML (``8``, ``true``, ``[1, 2]``, ``{vehicle: f1, t_s: 3}``)."""
    try:
        return parse_yaml(value_s)
    except yaml.YAMLError as exc:
        why = " ".join(str(exc).split())
        raise ConfigError([(path, f"value {value_s!r} is not valid YAML ({why})")], "--set") from None


def apply_overrides(raw: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``dotted.path=value`` overrides to a raw YAML tree (values parsed as YAML scalars)."""
    out = copy.deepcopy(raw)
    for ov in overrides:
        path, sep, value_s = ov.partition("=")
        if not sep or not path:
            raise ConfigError([(ov, "override must look like dotted.path=value")], "--set")
        parts: list[str | int] = [
            m.group(1) if m.group(1) is not None else int(m.group(2)) for m in _SEG.finditer(path)
        ]
        node: Any = out
        for j, part in enumerate(parts):
            last = j == len(parts) - 1
            if isinstance(node, list) and isinstance(part, str):
                idx = next((k for k, it in enumerate(node) if isinstance(it, Mapping) and it.get("name") == part), None)
                if idx is None:
                    raise ConfigError([(path, f"no list item named {part!r}")], "--set")
                part = idx
            if isinstance(node, list):
                assert isinstance(part, int)
                if part >= len(node):
                    raise ConfigError([(path, f"index {part} out of range ({len(node)} items)")], "--set")
                if last:
                    node[part] = _override_value(path, value_s)
                else:
                    node = node[part]
            elif isinstance(node, dict):
                if last:
                    node[part] = _override_value(path, value_s)
                else:
                    node = node.setdefault(part, {})
            else:
                raise ConfigError([(path, "path goes through a value that is not a mapping or list")], "--set")
    return out


def command_rate_hz(cfg: ExperimentConfig, v: VehicleConfig) -> float:
    """How often ``v`` gets a setpoint: the UAV inner rate for the leader, the control rate for a UGV."""
    return cfg.inner_rate_hz if v.kind == "uav" else cfg.controller.rate_hz


def mavlink_endpoints(cfg: ExperimentConfig) -> dict[str, list[int]]:
    """Enabled vehicles (indices) by the MAVLink endpoint their transport names
    (``drivers.mavlink_endpoint.endpoint_key``); URLs that do not parse are left out (reported elsewhere)."""
    from drivers.mavlink import MavlinkOptions, without_key
    from drivers.mavlink_endpoint import endpoint_key

    out: dict[str, list[int]] = {}
    for i, v in enumerate(cfg.vehicles):
        if not (v.enabled and v.transport.startswith("mavlink+")):
            continue
        try:
            o = MavlinkOptions.from_url(without_key(DriverUrl.parse(v.transport)), i)
        except (DriverUrlError, ValueError):
            continue
        out.setdefault(endpoint_key(o), []).append(i)
    return out


def _key_of(raw_url: str) -> tuple[str | None, str | None]:
    u = DriverUrl.parse(raw_url)
    return u.param("key_file"), u.param("key")


def serial_line_load(cfg: ExperimentConfig, i: int) -> float:
    """The share of vehicle ``i``'s serial line (``mavlink+serial``) its traffic takes: setpoints
    (:func:`command_rate_hz`), forwarded poses (at the control rate), heartbeats
    (``drivers.mavlink.serial_load``)."""
    from drivers.mavlink import serial_load

    v = cfg.vehicles[i]
    poses_hz = cfg.controller.rate_hz if v.forward_mocap else 0.0
    return serial_load(v.transport, v.kind, i, command_rate_hz(cfg, v), poses_hz)


def _serial_budget(cfg: ExperimentConfig, line: list[int]) -> list[tuple[str, str]]:
    """A serial line must carry its vehicles' traffic with headroom (``drivers.mavlink.SERIAL_MAX_LOAD``);
    vehicles sharing one line (one radio) share its budget."""
    from drivers.mavlink import SERIAL_MAX_LOAD

    try:
        loads = [serial_line_load(cfg, i) for i in line]
    except (DriverUrlError, ValueError) as exc:
        return [(f"vehicles[{line[0]}].transport", str(exc))]
    if sum(loads) <= SERIAL_MAX_LOAD:
        return []
    parts = [f"{cfg.vehicles[i].name}'s commands at {command_rate_hz(cfg, cfg.vehicles[i]):g} Hz" for i in line]
    total = f"{100 * sum(loads):.0f} %"
    if len(line) == 1:
        what = f"the serial line is too slow: {parts[0]} need {total} of it"
    else:
        shares = " + ".join(f"{p} {100 * x:.0f} %" for p, x in zip(parts, loads, strict=True))
        names = ", ".join(cfg.vehicles[i].name for i in line)
        what = f"the serial line shared by {names} is too slow: {shares} need {total} of it"
    why = f"{what} (at most {100 * SERIAL_MAX_LOAD:.0f} %); raise baud= or lower the rate"
    return [(f"vehicles[{line[-1]}].transport", why)]


def _shared_endpoints(cfg: ExperimentConfig) -> list[tuple[str, str]]:
    """Vehicles behind one MAVLink endpoint (``drivers.mavlink_endpoint``): distinct system ids, the
    same way of opening it and one signing key, no message that names no target (forwarded poses, the
    ``bridge`` profile), and, for simulated vehicles (but behind ``udpin``), one fleet process."""
    from drivers.mavlink import MavlinkOptions, without_key
    from drivers.mavlink_codec import resolve_profile
    from drivers.mavlink_endpoint import link_options

    issues: list[tuple[str, str]] = []
    groups = {n: g for g, group in enumerate(cfg.realtime.fleet_groups) for n in group}
    for key, members in mavlink_endpoints(cfg).items():
        if len(members) < 2:
            continue
        names = ", ".join(cfg.vehicles[i].name for i in members)
        opts = [MavlinkOptions.from_url(without_key(DriverUrl.parse(cfg.vehicles[i].transport)), i) for i in members]
        first, first_key = opts[0], _key_of(cfg.vehicles[members[0]].transport)
        sysids: dict[int, str] = {}
        for i, o in zip(members, opts, strict=True):
            v = cfg.vehicles[i]
            path = f"vehicles[{i}].transport"
            if o.sysid in sysids:
                issues.append((path, f"sysid {o.sysid} is also {sysids[o.sysid]}'s on {key} (shared by {names})"))
            sysids.setdefault(o.sysid, v.name)
            diff = [f"{k}=" for (k, a), (_, b) in zip(link_options(o), link_options(first), strict=True) if a != b]
            if _key_of(v.transport) != first_key:
                diff.append("one signing key (key_file= or key=)")
            if diff:
                issues.append((path, f"{key} is shared by {names}: they must agree on {', '.join(diff)}"))
            if v.forward_mocap:
                issues.append(
                    (
                        f"vehicles[{i}].forward_mocap",
                        f"ATT_POS_MOCAP names no target system: on {key}, shared by {names}, every vehicle "
                        f"would take {v.name}'s pose; give {v.name} a link of its own",
                    )
                )
            try:
                bridge = resolve_profile(v.kind, o.profile) == "bridge"
            except ValueError:
                bridge = False  # reported with the transport
            if bridge:
                why = f"profile=bridge (HIL_ACTUATOR_CONTROLS) names no target system: not on {key}, shared by {names}"
                issues.append((path, why))
        # the simulated vehicles' end is one socket, connection or terminal per process; only udpin's
        # ground station answers each of several (its vehicles dial in from their own sockets)
        one_end = first.mode != "udpin"
        if one_end and len({groups.get(cfg.vehicles[i].name) for i in members}) > 1:
            issues.append(
                (
                    f"vehicles[{members[-1]}].transport",
                    f"simulated vehicles behind {key} ({names}) share one end: put them in the same "
                    "realtime.fleet_groups entry",
                )
            )
    return issues


def _consistency(cfg: ExperimentConfig) -> list[tuple[str, str]]:
    issues: list[tuple[str, str]] = []
    names: dict[str, int] = {}
    bodies: dict[int, int] = {}
    loopbacks: dict[str, int] = {}
    for i, v in enumerate(cfg.vehicles):
        if v.name in names:
            issues.append(
                (f"vehicles[{i}].name", f"duplicate vehicle name {v.name!r} (also vehicles[{names[v.name]}])")
            )
        names.setdefault(v.name, i)
        if v.rigid_body_id in bodies:
            issues.append(
                (
                    f"vehicles[{i}].rigid_body_id",
                    f"rigid body {v.rigid_body_id} already used by vehicles[{bodies[v.rigid_body_id]}]",
                )
            )
        bodies.setdefault(v.rigid_body_id, i)
        if v.enabled and v.transport.startswith("loopback://"):  # one channel per vehicle (its host, or its name)
            with contextlib.suppress(DriverUrlError):  # a URL that does not parse is reported below
                channel = DriverUrl.parse(v.transport).host or v.name
                if channel in loopbacks:
                    why = f"loopback channel {channel!r} is vehicles[{loopbacks[channel]}]'s already"
                    issues.append((f"vehicles[{i}].transport", why))
                loopbacks.setdefault(channel, i)
        try:
            check_url("transport", v.transport, CodecContext(v.name, v.kind, i))
        except DriverUrlError as exc:
            issues.append((f"vehicles[{i}].transport", str(exc)))
    try:
        mocap_url = check_url("mocap", cfg.mocap.source)
    except DriverUrlError as exc:
        issues.append(("mocap.source", str(exc)))
    else:
        if cfg.mode == "realtime" and mocap_url.scheme == "sim":
            issues.append(("mocap.source", "sim:// works only in lockstep; real time needs natnet:// (or replay://)"))
        if cfg.mode == "lockstep" and mocap_url.scheme == "natnet":
            issues.append(("mocap.source", "natnet:// needs mode: realtime (--realtime)"))
    grouped: set[str] = set()
    for g, group in enumerate(cfg.realtime.fleet_groups):
        for j, name in enumerate(group):
            if name not in names:
                issues.append((f"realtime.fleet_groups[{g}][{j}]", f"no vehicle named {name!r}"))
            elif name in grouped:
                issues.append((f"realtime.fleet_groups[{g}][{j}]", f"{name!r} is already in another group"))
            grouped.add(name)
    for i, v in enumerate(cfg.vehicles):
        scheme = v.transport.split("://", 1)[0]
        if v.forward_mocap and not (scheme.startswith("mavlink+") or scheme == "zenoh"):
            issues.append((f"vehicles[{i}].forward_mocap", f"{scheme} cannot carry poses (mavlink or zenoh can)"))
        if cfg.mode == "realtime" and scheme == "loopback":
            issues.append((f"vehicles[{i}].transport", "loopback:// works only in lockstep; use mavlink/can/zenoh"))
    for key, members in mavlink_endpoints(cfg).items():
        if key.startswith("serial:"):
            issues += _serial_budget(cfg, members)
    issues += _shared_endpoints(cfg)
    issues += _unsafe_starts(cfg)
    f = cfg.formation
    if f.leader not in names:
        issues.append(("formation.leader", f"no vehicle named {f.leader!r}"))
    elif cfg.vehicles[names[f.leader]].kind != "uav":
        issues.append(
            ("formation.leader", f"{f.leader!r} is a {cfg.vehicles[names[f.leader]].kind}; the leader must be a uav")
        )
    elif not cfg.vehicles[names[f.leader]].enabled:
        issues.append(
            ("formation.leader", f"{f.leader!r} is disabled (vehicles[{names[f.leader]}].enabled): the team needs it")
        )
    taken: dict[tuple[float, float], str] = {}
    for fname, slot in f.followers.items():  # two robots sent to one place would collide there
        place = (round(slot.distance_m, 6), round(slot.angle_deg % 360.0, 6))
        if place in taken:
            issues.append((f"formation.followers.{fname}", f"the same slot as {taken[place]!r}"))
        taken.setdefault(place, fname)
    for fname in f.followers:
        if fname not in names:
            issues.append((f"formation.followers.{fname}", "no vehicle with this name"))
        elif cfg.vehicles[names[fname]].kind != "ugv":
            issues.append((f"formation.followers.{fname}", "followers must be ugv"))
    for n, shape in f.shapes.items():
        if n < 1:
            issues.append((f"formation.shapes.{n}", "follower count must be >= 1"))
        if len(shape) != n:
            issues.append((f"formation.shapes.{n}", f"has {len(shape)} slots; expected {n}"))
    # rates: integer ratios, checked once
    c, s = cfg.controller, cfg.simulation
    inner = cfg.inner_rate_hz
    if not _is_multiple(s.physics_rate_hz, inner):
        issues.append(
            (
                "simulation.physics_rate_hz",
                f"{s.physics_rate_hz} Hz is not an integer multiple of the UAV inner rate {inner} Hz "
                "(controller.rate_hz × controller.uav_inner_multiple)",
            )
        )
    if s.physics_rate_hz < 500:
        issues.append(("simulation.physics_rate_hz", "must be >= 500 Hz (quadrotor dynamics)"))
    if not _is_multiple(s.physics_rate_hz, s.mocap.rate_hz):
        issues.append(
            (
                "simulation.mocap.rate_hz",
                f"{s.mocap.rate_hz} Hz does not divide the physics rate {s.physics_rate_hz} Hz",
            )
        )
    if s.mocap.rate_hz < c.rate_hz:
        issues.append(
            ("simulation.mocap.rate_hz", f"{s.mocap.rate_hz} Hz is slower than the control rate {c.rate_hz} Hz")
        )
    if cfg.duration_s * c.rate_hz < 1:
        issues.append(("duration_s", "shorter than one control period"))
    for where, outs in (("simulation.mocap.outages", s.mocap.outages), ("simulation.link_outages", s.link_outages)):
        for i, o in enumerate(outs):
            if o.vehicle not in names:
                issues.append((f"{where}[{i}].vehicle", f"no vehicle named {o.vehicle!r}"))
    for i, b in enumerate(s.batteries):
        if b.vehicle not in names:
            issues.append((f"simulation.batteries[{i}].vehicle", f"no vehicle named {b.vehicle!r}"))
    for i, mw in enumerate(s.miswired):
        if mw.vehicle not in names:
            issues.append((f"simulation.miswired[{i}].vehicle", f"no vehicle named {mw.vehicle!r}"))
        elif cfg.vehicles[names[mw.vehicle]].kind != "ugv":
            issues.append((f"simulation.miswired[{i}].vehicle", f"{mw.vehicle!r} is not a ground robot"))
    for i, fe in enumerate(s.faults):
        if fe.vehicle not in names:
            issues.append((f"simulation.faults[{i}].vehicle", f"no vehicle named {fe.vehicle!r}"))
            continue
        v = cfg.vehicles[names[fe.vehicle]]
        n_act = v.n_actuators
        if len(fe.gamma) != n_act:
            issues.append(
                (
                    f"simulation.faults[{i}].gamma",
                    f"{v.kind} {v.name!r} has {n_act} actuators; got {len(fe.gamma)} values",
                )
            )
    # the free-form sections validated by the frozen settings they become, here and not only when the
    # run builds its controllers and coordinator: `validate` refuses what a run would
    ft = cfg.ftcc
    values = {
        "controller.uav": c.uav,
        "controller.mpc": {k: v for k, v in c.mpc.items() if k != "dt_s"},  # dt_s: checked below
        "ftcc.supervisor": ft.supervisor,
        "ftcc.collision.impedance_settings": ft.collision.impedance_settings,
        "ftcc.collision.cbf_settings": ft.collision.cbf_settings,
    }
    for path, cls in settings_sections().items():
        issues += _check_settings(path, values[path], cls)
    dt = c.mpc.get("dt_s")
    if dt is not None and (isinstance(dt, bool) or not isinstance(dt, int | float)):
        issues.append(("controller.mpc.dt_s", f"must be a number (got {dt!r})"))
    elif dt is not None and abs(float(dt) - 1.0 / c.rate_hz) > 1e-9:
        issues.append(
            ("controller.mpc.dt_s", f"must equal 1/controller.rate_hz = {1.0 / c.rate_hz} s (or be left out)")
        )
    if not issues:
        from .control.uav import design

        try:
            design(
                cfg.leader.quadrotor_params() if isinstance(cfg.leader, UavVehicleConfig) else QuadrotorParams(),
                uav_gains(cfg),
                1.0 / c.rate_hz,
                1.0 / cfg.inner_rate_hz,
            )
        except (ValueError, KeyError) as exc:
            issues.append(("controller.uav", str(exc)))
        issues += _geofence_issues(cfg)
    return issues


def _geofence_issues(cfg: ExperimentConfig) -> list[tuple[str, str]]:
    """What the geofence refuses before a run: a vehicle that starts outside it, a take-off above its
    ceiling less the margin, a leader path or a formation slot (of the followers' formation or of any
    shape in ``formation.shapes``, at the trajectory's heading) outside the soft box (the box less
    ``margin_m``, where the followers' references are held). The path is sampled every 2 cm, as far as
    the run can fly it in ``duration_s``."""
    fc = cfg.safety.geofence
    if fc is None:
        return []
    from .geofence import Geofence
    from .trajectory import LeaderTrajectory

    fence = Geofence.from_config(fc)
    where = f"safety.geofence ({fence.describe()}, margin {fence.margin_m:g} m)"
    issues: list[tuple[str, str]] = []
    for i, v in enumerate(cfg.vehicles):
        if v.enabled and (why := fence.breach(v.initial_pose.x_m, v.initial_pose.y_m)) is not None:
            issues.append((f"vehicles[{i}].initial_pose", f"{v.name!r} starts outside {where}: {why}"))
    h = cfg.trajectory.takeoff_height_m
    if h > fence.z_max_m - fence.margin_m:
        issues.append(("trajectory.takeoff_height_m", f"{h:g} m is above the ceiling of {where} less its margin"))
    lead = cfg.leader
    traj = LeaderTrajectory(cfg.trajectory, (lead.initial_pose.x_m, lead.initial_pose.y_m))
    # the part of the path the run can fly: mission time never runs ahead of the clock (the re-planner
    # and a pause only hold it back); the rest (a circle's 10 000th lap) is not the lab's business
    flown = traj.distance_at(cfg.duration_s)
    along = np.linspace(0.0, flown, max(2, math.ceil(flown / 0.02) + 1))
    path = np.array([traj.at_distance(d) for d in along])
    for d, (x, y) in zip(along, path, strict=True):
        if (why := fence.breach(float(x), float(y), inset_m=fence.margin_m)) is not None:
            issues.append(("trajectory.path", f"the leader's path leaves {where} {d:.2f} m along it: {why}"))
            break
    slots = [(f"formation.followers.{name}", s) for name, s in cfg.formation.followers.items()]
    for k, shape in cfg.formation.shapes.items():
        slots += [(f"formation.shapes.{k}[{j}]", s) for j, s in enumerate(shape)]
    yaw = math.radians(cfg.trajectory.yaw_deg)
    for key, slot in slots:
        ang = yaw + math.radians(slot.angle_deg)
        pts = path + slot.distance_m * np.array([math.cos(ang), math.sin(ang)])
        for x, y in pts:
            if (why := fence.breach(float(x), float(y), inset_m=fence.margin_m)) is not None:
                issues.append(
                    (key, f"this slot leaves {where} as the leader flies its path (at ({x:.2f}, {y:.2f}) m: {why})")
                )
                break
    return issues


def _unsafe_starts(cfg: ExperimentConfig) -> list[tuple[str, str]]:
    """Ground robots that start closer than their safety distance (the sum of their safety radii):
    no avoidance scheme can undo a start inside the safety distance, so it is refused."""
    issues: list[tuple[str, str]] = []
    ugvs = [(i, v) for i, v in enumerate(cfg.vehicles) if isinstance(v, UgvVehicleConfig) and v.enabled]
    for a, (i, vi) in enumerate(ugvs):
        for j, vj in ugvs[a + 1 :]:
            d = math.hypot(vj.initial_pose.x_m - vi.initial_pose.x_m, vj.initial_pose.y_m - vi.initial_pose.y_m)
            ds = vi.limits.safety_radius_m + vj.limits.safety_radius_m
            if d < ds:
                issues.append(
                    (
                        f"vehicles[{j}].initial_pose",
                        f"{vj.name!r} starts {d:.3f} m from {vi.name!r} (vehicles[{i}]); ground robots must "
                        f"start at least their safety distance {ds:.3f} m apart "
                        f"(safety radii {vi.limits.safety_radius_m:g} + {vj.limits.safety_radius_m:g} m)",
                    )
                )
    return issues


def uav_gains(cfg: ExperimentConfig) -> Any:
    """The leader's controller gains (:class:`ground_station.control.uav.UavGains`) from the config."""
    from .control.uav import UavGains

    return settings_from_dict(UavGains, cfg.controller.uav, "controller.uav", UavGains())


def supervisor_settings(cfg: ExperimentConfig) -> Any:
    """The supervisor's thresholds and timeouts (:class:`ground_station.ftcc.supervisor.SupervisorSettings`);
    its ``leader`` is the formation's unless set, so that the leader's own FDD reports count (a severe
    fault on its motors aborts the mission)."""
    from .ftcc.supervisor import SupervisorSettings

    s = settings_from_dict(SupervisorSettings, cfg.ftcc.supervisor, "ftcc.supervisor", SupervisorSettings())
    return s if s.leader is not None else dataclasses.replace(s, leader=cfg.formation.leader)


def mpc_settings(cfg: ExperimentConfig) -> Any:
    """The followers' MPC settings (:class:`ground_station.control.ugv.MpcSettings`), ``dt_s`` = control period."""
    from .control.ugv import MpcSettings

    base = MpcSettings(dt_s=1.0 / cfg.controller.rate_hz)
    return settings_from_dict(
        MpcSettings, {k: v for k, v in cfg.controller.mpc.items() if k != "dt_s"}, "controller.mpc", base
    )


def config_warnings(cfg: ExperimentConfig) -> list[tuple[str, str]]:
    """What a valid config schedules but its run will never see: faults, outages, miswirings and battery
    drops at or after ``duration_s`` (a run shortened with ``--set duration_s=…`` legitimately has
    them). ``validate`` and ``run`` print them; nothing is refused."""
    end = cfg.duration_s
    s = cfg.simulation
    when: list[tuple[str, float | None]] = [(f"simulation.faults[{i}].t_s", e.t_s) for i, e in enumerate(s.faults)]
    when += [(f"simulation.mocap.outages[{i}].start_s", o.start_s) for i, o in enumerate(s.mocap.outages)]
    when += [(f"simulation.link_outages[{i}].start_s", o.start_s) for i, o in enumerate(s.link_outages)]
    when += [(f"simulation.miswired[{i}].t_s", m.t_s) for i, m in enumerate(s.miswired)]
    when += [(f"simulation.batteries[{i}].drop_at_s", b.drop_at_s) for i, b in enumerate(s.batteries)]
    out = [
        (path, f"at {t:g} s, not before the end of the run (duration_s = {end:g} s): it never happens")
        for path, t in when
        if t is not None and t >= end
    ]
    hold: float = supervisor_settings(cfg).mocap_hold_s
    if cfg.mocap.source.startswith("sim:") and s.mocap.latency_s >= hold:
        out.append(
            (
                "simulation.mocap.latency_s",
                f"{s.mocap.latency_s:g} s is not below ftcc.supervisor.mocap_hold_s ({hold:g} s): every pose "
                "arrives too old to steer by, so every vehicle is held all the time",
            )
        )
    return out


def settings_sections() -> dict[str, type]:
    """The config's free-form mappings (``dict[str, Any]`` above) and the frozen settings dataclass each
    one becomes (:func:`settings_from_dict`): the loader checks them, the config reference lists their keys."""
    from .control.uav import UavGains
    from .control.ugv import MpcSettings
    from .ftcc.collision import CbfSettings, ImpedanceSettings
    from .ftcc.supervisor import SupervisorSettings

    return {
        "controller.uav": UavGains,
        "controller.mpc": MpcSettings,
        "ftcc.supervisor": SupervisorSettings,
        "ftcc.collision.impedance_settings": ImpedanceSettings,
        "ftcc.collision.cbf_settings": CbfSettings,
    }


def _is_multiple(big: float, small: float) -> bool:
    r = big / small
    return abs(r - round(r)) < 1e-9 and round(r) >= 1


def _numeric_field(cls: type, name: str) -> bool:
    """Whether settings field ``name`` of ``cls`` holds a number (``float | None``) rather than text."""
    import typing

    hint = typing.get_type_hints(cls).get(name)
    return any(a in (int, float) for a in typing.get_args(hint) or (hint,))


def settings_from_dict(cls: type[T], values: Mapping[str, Any], path: str, base: T | None = None) -> T:
    """Build a frozen settings dataclass from a YAML mapping, recursing into nested dataclasses.

    Raises :class:`ConfigError` naming ``path.key`` for unknown keys, wrong types or values the
    dataclass's own validation refuses.
    """
    if not isinstance(values, Mapping):
        raise ConfigError([(path, f"must be a mapping (got {values!r})")])
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    issues = [(f"{path}.{k}", f"unknown key (known: {', '.join(sorted(fields))})") for k in values if k not in fields]
    kwargs: dict[str, Any] = {}
    for k, v in values.items():
        if k not in fields:
            continue
        f = fields[k]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and not isinstance(default, type):
            try:
                nested_base = getattr(base, k) if base is not None else default
                kwargs[k] = settings_from_dict(type(default), v, f"{path}.{k}", nested_base)
            except ConfigError as exc:
                issues += exc.issues
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                issues.append((f"{path}.{k}", f"must be true or false (got {v!r})"))
            kwargs[k] = v
        elif default is None and not _numeric_field(cls, k):
            if v is not None and not isinstance(v, str):
                issues.append((f"{path}.{k}", f"must be text or null (got {v!r})"))
            kwargs[k] = v
        elif isinstance(default, (int, float)) or default is None:
            if v is None and default is None:
                pass  # a number or null (its meaning says what null does)
            elif isinstance(v, bool) or not isinstance(v, (int, float)):
                issues.append((f"{path}.{k}", f"must be a number (got {v!r})"))
            elif not math.isfinite(v):
                issues.append((f"{path}.{k}", "must be finite"))
            elif isinstance(default, int) and not isinstance(default, bool) and not isinstance(v, int):
                issues.append((f"{path}.{k}", f"must be an integer (got {v!r})"))
            kwargs[k] = float(v) if isinstance(default, float) and isinstance(v, int) else v
        else:
            kwargs[k] = tuple(v) if isinstance(v, list) else v
    if issues:
        raise ConfigError(issues)
    try:
        if base is not None:
            return dataclasses.replace(base, **kwargs)  # type: ignore[type-var]
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError([(path, str(exc))]) from None


def _check_settings(path: str, values: Mapping[str, Any], cls: type) -> list[tuple[str, str]]:
    try:
        settings_from_dict(cls, values, path, cls())
    except ConfigError as exc:
        return exc.issues
    return []


def load_config_dict(raw: Any, source: str = "", overrides: Sequence[str] = ()) -> ExperimentConfig:
    """Validate a raw YAML tree. Raises :class:`ConfigError` listing every problem with its path."""
    if not isinstance(raw, dict):
        raise ConfigError([("", "the experiment file must be a YAML mapping")], source)
    raw = apply_overrides(raw, overrides)
    issues: list[tuple[str, str]] = []
    raw = _layer_vehicles(raw, issues)
    try:
        cfg = ExperimentConfig.model_validate(raw)
    except ValidationError as exc:
        issues += [(_fmt_loc(e["loc"]), _fmt_msg(e)) for e in exc.errors()]
        raise ConfigError(issues, source) from None
    issues += _consistency(cfg)
    if issues:
        raise ConfigError(issues, source)
    return cfg


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key given twice in one mapping (PyYAML keeps the last silently:
    a second ``f1:`` under ``followers`` replaced the first)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str) -> Any:
    """YAML text as Python data, refusing duplicate keys (:class:`_UniqueKeyLoader`)."""
    return yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader: no arbitrary objects


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> ExperimentConfig:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError([("", f"cannot read file ({exc.strerror})")], str(p)) from None
    except UnicodeDecodeError as exc:
        why = f"not UTF-8 text (byte {exc.start}: {exc.reason}); save it as UTF-8"
        raise ConfigError([("", why)], str(p)) from None
    try:
        raw = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError([("", f"not valid YAML: {exc}")], str(p)) from None
    return load_config_dict(raw, str(p), overrides)
