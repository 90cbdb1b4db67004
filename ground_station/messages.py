"""Frozen messages that cross module boundaries.

Every message is an immutable, slotted dataclass. Units and frames are in the field names:
``pos_m`` (metres, world frame: x east/forward, y left, z up), ``quat_xyzw`` (unit quaternion,
body → world, scalar last), ``t_s`` (seconds on the ground station's :class:`~ground_station.clock.Clock`),
``*_radps`` (rad/s), ``*_mps`` (m/s). Never mutate a message: derive a new one with
:func:`dataclasses.replace`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Literal, get_args

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class RigidBodyPose:
    """One rigid body seen by the motion-capture system, in the ground station's world frame."""

    body_id: int
    pos_m: Vec3
    quat_xyzw: Quat
    tracking_valid: bool = True
    mean_error_m: float = 0.0
    name: str = ""


@dataclass(frozen=True, slots=True)
class MocapFrame:
    """All rigid bodies of one mocap frame.

    ``t_s`` is the ground-station clock time at which the frame arrived; ``capture_t_s`` is the
    clock time at which the cameras exposed it (``t_s - latency_s``).
    """

    t_s: float
    frame_number: int
    bodies: tuple[RigidBodyPose, ...]
    latency_s: float = 0.0

    @property
    def capture_t_s(self) -> float:
        return self.t_s - self.latency_s

    def body(self, body_id: int) -> RigidBodyPose | None:
        for b in self.bodies:
            if b.body_id == body_id:
                return b
        return None


# --------------------------------------------------------------------------- commands (ground → vehicle)


@dataclass(frozen=True, slots=True)
class MotorPwmCommand:
    """Per-motor PWM duty for a quadrotor (paper Eq. 4 input ``u_i``), already clamped to limits."""

    vehicle: str
    t_s: float
    pwm: tuple[float, float, float, float]
    seq: int = 0


@dataclass(frozen=True, slots=True)
class WheelSpeedCommand:
    """Right/left wheel angular-velocity setpoints for a differential-drive robot (paper Eq. 7)."""

    vehicle: str
    t_s: float
    right_radps: float
    left_radps: float
    seq: int = 0


StopReason = Literal[
    "exit", "error", "estop", "link_loss", "fault", "mocap_loss", "operator", "hold", "geofence", "battery"
]
STOP_REASONS: tuple[StopReason, ...] = get_args(StopReason)
"""Stop reasons in wire order: the codecs send a reason as its index here (append only, never reorder)."""


@dataclass(frozen=True, slots=True)
class StopCommand:
    """Stop now: a UGV brakes to zero wheel speed, a UAV lands (or cuts motors when on the ground)."""

    vehicle: str
    t_s: float
    reason: StopReason = "exit"
    seq: int = 0
    repeat: int = 0
    """0: the first stop of this vehicle's latest stop; 1, 2, …: its repeats (``safety.stop_repeat_s``;
    MAVLink carries it as ``COMMAND_LONG.confirmation``, which counts retransmissions)."""


Command = MotorPwmCommand | WheelSpeedCommand | StopCommand
"""What the control loop sends every tick (and on exit)."""


@dataclass(frozen=True, slots=True)
class ArmCommand:
    """Arm (``armed=True``: the motors may run) or disarm a vehicle. Real-time runs arm every vehicle
    after preflight and disarm them after the landing (:mod:`ground_station.arming`); a disarmed
    vehicle ignores motion commands. Sent by :meth:`drivers.base.Transport.arm`, never in a tick."""

    vehicle: str
    t_s: float
    armed: bool
    seq: int = 0


LinkCommand = Command | ArmCommand
"""Everything a link carries from the ground station to a vehicle."""


# --------------------------------------------------------------------------- reports (vehicle → ground)


@dataclass(frozen=True, slots=True)
class FaultReport:
    """A vehicle's on-board FDD estimate of the loss of effectiveness of each actuator (paper Eq. 14).

    ``gamma[i]`` ∈ [0, 1]: 0 healthy, 1 dead. For a UGV, actuator 0 is the right wheel, 1 the left.
    ``t_s`` is the vehicle's time of estimation on the shared clock.
    """

    vehicle: str
    t_s: float
    gamma: tuple[float, ...]
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Periodic liveness message from a vehicle (or from the ground station to a vehicle)."""

    vehicle: str
    t_s: float
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Telemetry:
    """Optional on-board state a vehicle reports (battery, actual wheel speed or motor level)."""

    vehicle: str
    t_s: float
    values: tuple[tuple[str, float], ...] = field(default_factory=tuple)


@dataclass(frozen=True, slots=True)
class StopAck:
    """A vehicle's confirmation that it received a :class:`StopCommand` and obeys it (``reason``: the
    stop's; ``seq``: the stop's repeat count or sequence where the protocol carries one). Handed to
    the loop, which records which stops were confirmed (``stop_confirmed`` / ``stop_unconfirmed``)."""

    vehicle: str
    t_s: float
    reason: StopReason = "exit"
    seq: int = 0


VehicleMessage = FaultReport | Heartbeat | Telemetry | StopAck


@dataclass(frozen=True, slots=True)
class ArmAck:
    """A vehicle's answer to an :class:`ArmCommand`: ``accepted`` whether it did what was asked,
    ``armed`` its arm state now. Consumed by the transport (:attr:`drivers.base.Transport.arm_ack`),
    never handed to the loop."""

    vehicle: str
    t_s: float
    armed: bool
    accepted: bool = True
    seq: int = 0


LinkReport = VehicleMessage | ArmAck
"""Everything a link carries from a vehicle to the ground station."""


def slot_setters(cls: type, expected: tuple[str, ...]) -> tuple[Callable[[object, object], None], ...] | None:
    """The slot setters of the fields of the frozen slotted message class ``cls``, in order, if its fields
    are still exactly ``expected`` and it has no ``__post_init__``; otherwise None (call the class).

    A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``; an instance made by
    ``object.__new__(cls)`` with every slot set by these (≈ 2× cheaper) compares equal to the class's
    own. For the messages built at every tick (decoded setpoints in :mod:`drivers.codec`, mocap frames in
    :mod:`sim_backends.world`).
    """
    if tuple(f.name for f in fields(cls)) != expected or hasattr(cls, "__post_init__"):
        return None
    return tuple(getattr(cls, n).__set__ for n in expected)
