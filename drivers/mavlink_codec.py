"""MAVLink 2 codec (pymavlink, dialect ``common`` by default).

Maps the ground station's messages onto standard common-dialect messages; the mapping, and why, is in
``docs/transports.md``. Summary (``profile`` selects the setpoint message per vehicle):

========================  =========================================================================
MotorPwmCommand (UAV)     ``actuator_target`` (default, alias ``px4``): SET_ACTUATOR_CONTROL_TARGET
                          group 0, controls[0..3] = pwm / pwm_max ∈ [0, 1];
                          ``do_set_actuator``: COMMAND_LONG MAV_CMD_DO_SET_ACTUATOR, p1..p4 ∈ [-1, 1];
                          ``rc_override`` (alias ``ardupilot``): RC_CHANNELS_OVERRIDE ch1..4 in µs;
                          ``bridge`` (alias ``quanser``): HIL_ACTUATOR_CONTROLS, raw PWM units.
WheelSpeedCommand (UGV)   ``actuator_target`` (default): SET_ACTUATOR_CONTROL_TARGET group 0,
                          controls[0] = right / max_radps, controls[1] = left / max_radps;
                          ``velocity`` (aliases ``px4``, ``ardupilot``): SET_POSITION_TARGET_LOCAL_NED
                          body frame, vx and yaw_rate from the wheel speeds;
                          ``bridge`` (alias ``quanser``): HIL_ACTUATOR_CONTROLS, raw rad/s.
StopCommand               estop → MAV_CMD_COMPONENT_ARM_DISARM forced (21196); hold →
                          MAV_CMD_DO_PAUSE_CONTINUE(0); otherwise UAV → MAV_CMD_NAV_LAND,
                          UGV → MAV_CMD_COMPONENT_ARM_DISARM. param3 carries the reason index,
                          ``confirmation`` the repeat (0 first, 1, 2, … its repeats).
ArmCommand                MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1 arm / 0 disarm, param3 = NaN
                          (no stop reason: what tells a plain disarm from a UGV's stop).
ArmAck (vehicle → GS)     COMMAND_ACK of MAV_CMD_COMPONENT_ARM_DISARM, ACCEPTED or DENIED; the
                          ground station reads the first one after its request as the answer.
FaultReport               DEBUG_FLOAT_ARRAY name "FTCC_GAMMA", array_id = seq, data = [n, γ0..γn-1]
                          (``fault=named_value``: NAMED_VALUE_FLOAT "gamma0".."gammaN", decoded too).
Heartbeat                 HEARTBEAT (vehicle: QUADROTOR / GROUND_ROVER; ground: GCS), seq = packet seq.
Telemetry                 one NAMED_VALUE_FLOAT per value (same time_boot_ms, one datagram);
                          SYS_STATUS.voltage_battery is decoded as ``battery_v``.
========================  =========================================================================

One codec object serves one link and both of its ends. It owns three pymavlink ``MAVLink`` objects
sharing one signing state: a ground-station sender (sysid 255), a vehicle sender (the vehicle's sysid)
and a parser. With a signing key every outgoing packet is signed and every incoming packet must carry
a good signature with a fresh timestamp; anything else is refused (:class:`DecodeError`).
"""

from __future__ import annotations

import hashlib
import importlib
import logging
import math
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Final

from fastcrc.crc16 import mcrf4xx

# The MAVLink 2 switch must be set before pymavlink is imported anywhere (see ../shared/PLATFORM.md):
# mavutil otherwise starts in MAVLink 1 and silently drops the signing key on its first v2 packet.
os.environ["MAVLINK20"] = "1"

from ground_station.messages import (
    STOP_REASONS,
    ArmAck,
    ArmCommand,
    FaultReport,
    Heartbeat,
    LinkCommand,
    LinkReport,
    MotorPwmCommand,
    RigidBodyPose,
    StopAck,
    StopCommand,
    StopReason,
    Telemetry,
    WheelSpeedCommand,
)
from ground_station.params import QuadrotorParams, UnicycleParams

from .codec import Codec, CodecContext, DecodeError

log = logging.getLogger(__name__)

GCS_SYSID = 255
GCS_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER
VEHICLE_COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
FAULT_ARRAY_NAME = "FTCC_GAMMA"
FORCE_DISARM_MAGIC = 21196.0
DIALECTS = ("common", "ardupilotmega")
MAVLINK_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the signing timestamp epoch

UAV_PROFILES = ("actuator_target", "do_set_actuator", "rc_override", "bridge")
UGV_PROFILES = ("actuator_target", "velocity", "bridge")
_UAV_ALIASES = {"px4": "actuator_target", "ardupilot": "rc_override", "quanser": "bridge"}
_UGV_ALIASES = {"px4": "velocity", "ardupilot": "velocity", "quanser": "bridge"}
FAULT_FORMATS = ("debug_array", "named_value")

# SET_POSITION_TARGET_LOCAL_NED type_mask: ignore position, vz, accelerations and yaw (use vx, vy, yaw_rate)
_VELOCITY_TYPE_MASK = 0x1 | 0x2 | 0x4 | 0x20 | 0x40 | 0x80 | 0x100 | 0x400
_U16_MAX = 0xFFFF


def resolve_profile(kind: str, profile: str | None) -> str:
    """The canonical profile name for ``kind`` ("uav" | "ugv"); raises ValueError when unknown."""
    name = (profile or "actuator_target").lower()
    allowed: tuple[str, ...]
    if kind == "uav":
        name = _UAV_ALIASES.get(name, name)
        allowed = UAV_PROFILES
    else:
        name = _UGV_ALIASES.get(name, name)
        allowed = UGV_PROFILES
    if name not in allowed:
        raise ValueError(f"MAVLink profile {profile!r} is not one of {', '.join(allowed)} for a {kind}")
    return name


def load_dialect(name: str) -> Any:
    if name not in DIALECTS:
        raise ValueError(f"MAVLink dialect {name!r} is not one of {', '.join(DIALECTS)}")
    return importlib.import_module(f"pymavlink.dialects.v20.{name}")


# ------------------------------------------------------------------------------------------ signing


def load_key(spec: str) -> bytes:
    """A 32-byte signing key from ``spec``: 64 hex digits, or a file holding 32 raw bytes or 64 hex digits."""
    text = spec.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    path = Path(spec).expanduser()
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"MAVLink signing key {spec!r}: neither 64 hex digits nor a readable file ({exc})") from exc
    if len(raw) == 32:
        return raw
    stripped = raw.strip()
    if len(stripped) == 64:
        try:
            return bytes.fromhex(stripped.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    raise ValueError(f"MAVLink signing key file {path}: expected 32 raw bytes or 64 hex digits, got {len(raw)} bytes")


def wall_signing_timestamp() -> int:
    """Now in the signing protocol's units (10 µs since 2015-01-01 UTC).

    This is the one place the MAVLink code reads the wall clock: the signing protocol defines its
    timestamp on UTC so that a receiver can judge a new stream's freshness. Message timestamps use the
    run's clock.
    """
    return int((time.time() - MAVLINK_EPOCH_UNIX_S) * 100_000)


class SigningTimestampStore:
    """Persists the last outgoing signing timestamp so that it stays monotonic across restarts.

    ``initial()`` returns ``max(wall clock, last saved + margin)``; the margin covers the packets sent
    after the last periodic save of a process that crashed.
    """

    MARGIN = 200_000  # 2 s in 10 µs units

    def __init__(self, path: Path | None) -> None:
        self.path = path

    def load(self) -> int:
        if self.path is None:
            return 0
        try:
            return int(self.path.read_text().strip() or "0")
        except FileNotFoundError:
            return 0
        except (OSError, ValueError) as exc:
            log.warning("signing timestamp state %s unreadable (%s): starting from the wall clock", self.path, exc)
            return 0

    def initial(self) -> int:
        saved = self.load()
        return max(wall_signing_timestamp(), saved + self.MARGIN if saved else 0)

    def save(self, timestamp: int) -> None:
        if self.path is None:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(f"{timestamp}\n")
            os.replace(tmp, self.path)
        except OSError as exc:
            log.warning("cannot save signing timestamp to %s: %s", self.path, exc)


@dataclass(frozen=True, slots=True)
class SigningConfig:
    key: bytes
    link_id: int = 0
    initial_timestamp: int = 0  # 0: from the wall clock

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"MAVLink signing link_id {self.link_id} is not in 0..255")


def _safe_mavlink_class(mod: Any) -> Any:
    """The dialect's MAVLink class, verifying the signature *before* touching the replay window.

    pymavlink 2.4.50 stores a packet's timestamp as the stream's newest before it compares the
    signature, so one forged packet with a far-future timestamp would make every later genuine packet
    look replayed. Checking the HMAC first keeps forged packets from moving the window.
    """

    class SafeMAVLink(mod.MAVLink):
        def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
            key = self.signing.secret_key
            if key is None or len(msgbuf) < 13:
                return False
            if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
                return False
            ok: bool = super().check_signature(msgbuf, srcSystem, srcComponent)
            return ok

    return SafeMAVLink


# ------------------------------------------------------------------------------------------ fast packing

_V2_HEADER: Final = struct.Struct("<BBBBBBBHB")  # pymavlink's MAVLink_header.pack for MAVLink 2
_SIGNING_PREFIX: Final = struct.Struct("<BQ")  # link_id and the timestamp; the first 7 bytes are sent
_IFLAG_SIGNED: Final = 0x01  # MAVLINK_IFLAG_SIGNED


@dataclass(frozen=True, slots=True)
class FastPackSpec:
    """How one pymavlink message class is packed without pymavlink: the payload in wire order.

    ``fields`` are the expressions pymavlink's generated ``pack`` passes to ``unpacker.pack``, in the
    same order (``controls[0]``, ``controls[1]``, … for an array); ``payload`` evaluates exactly those
    on a message and packs them with the class's own ``struct.Struct``.
    """

    msgid: int
    crc_extra: bytes
    fields: tuple[str, ...]
    payload: Callable[[Any], bytes]


_FAST_SPECS: dict[type, FastPackSpec | None] = {}
_NO_SPEC: Final[Any] = object()


def fast_pack_spec(cls: type) -> FastPackSpec | None:
    """The cached :class:`FastPackSpec` of a pymavlink message class; None for a class the fast path
    leaves to pymavlink: one with a ``char`` field (pymavlink packs its ``_<name>_raw`` bytes), one whose
    wire format is not the one its field table describes, one that is not a dialect module's own
    generated class (a subclass), or a MAVLink 1 build."""
    try:
        return _FAST_SPECS[cls]
    except KeyError:
        pass
    spec = _build_fast_spec(cls)
    _FAST_SPECS[cls] = spec
    return spec


def _build_fast_spec(cls: Any) -> FastPackSpec | None:
    mod = importlib.import_module(cls.__module__)
    if not _is_generated(mod, cls):
        return None  # a subclass may pack otherwise
    if float(getattr(mod, "WIRE_PROTOCOL_VERSION", "1.0")) != 2.0:
        return None
    try:
        names: list[str] = list(cls.ordered_fieldnames)
        types = bytes(cls.native_format).decode("ascii")
        lengths: list[int] = list(cls.array_lengths)
        unpacker: struct.Struct = cls.unpacker
        msgid = int(cls.id)
        crc_extra = int(cls.crc_extra)
    except (AttributeError, TypeError, ValueError, UnicodeDecodeError):
        return None
    if not names or types[:1] != "<" or len(types) != len(names) + 1 or len(lengths) != len(names):
        return None
    if "c" in types or not all(n.isidentifier() for n in names) or not 0 <= msgid < 1 << 24:
        return None
    fmt = "<" + "".join(f"{n}{t}" if n else t for t, n in zip(types[1:], lengths, strict=True))
    if fmt != unpacker.format or not 0 <= crc_extra <= 255:
        return None
    fields = tuple(e for name, n in zip(names, lengths, strict=True) for e in _field_exprs(name, n))
    # The same expressions as pymavlink's generated pack, compiled once for this class.
    source = f"def payload(m, _pack=_pack):\n    return _pack({', '.join('m.' + e for e in fields)})\n"
    scope: dict[str, Any] = {"_pack": unpacker.pack}
    exec(compile(source, f"<fast pack {cls.__name__}>", "exec"), scope)
    return FastPackSpec(msgid, bytes([crc_extra]), fields, scope["payload"])


def _is_generated(mod: Any, cls: type) -> bool:
    """``cls`` is a dialect module's own generated message class, with its own ``pack``."""
    return getattr(mod, cls.__name__, None) is cls and "pack" in vars(cls)


def _field_exprs(name: str, n: int) -> list[str]:
    return [f"{name}[{i}]" for i in range(n)] if n else [name]


def fast_pack(mav: Any, msg: Any) -> bytes:
    """``msg.pack(mav)`` for MAVLink 2, the same bytes without pymavlink's generic packing.

    As pymavlink: the payload's trailing zeros cut (one byte kept), the header with ``mav.seq`` (not
    advanced: the caller does, as ``MAVLink.send`` would), the CRC with the class's CRC extra and, when
    ``mav.signing.sign_outgoing``, the signature with ``mav.signing.timestamp``, which then advances by
    one. Whatever the fast path does not handle goes to ``msg.pack(mav)``: a class without a
    :func:`fast_pack_spec`, a field value the payload cannot be packed from (pymavlink then raises what
    it raises, or packs it its own way), signing without a key. Unlike pymavlink it leaves the message's
    packing caches (``_header``, ``_payload``, ``_crc``, ``_msgbuf``) as they were: nothing reads them
    on a message sent.
    """
    spec = _FAST_SPECS.get(type(msg), _NO_SPEC)
    if spec is _NO_SPEC:
        spec = fast_pack_spec(type(msg))
    if spec is None:
        return _pymavlink_pack(mav, msg)
    signing = mav.signing
    signed = signing.sign_outgoing
    if signed and signing.secret_key is None:
        return _pymavlink_pack(mav, msg)
    try:
        payload = spec.payload(msg)
    except Exception:  # pymavlink's own pack then raises, or packs, whatever it does
        return _pymavlink_pack(mav, msg)
    body = payload.rstrip(b"\0") or payload[:1]
    msgid = spec.msgid
    header = _V2_HEADER.pack(
        253, len(body), _IFLAG_SIGNED if signed else 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
        msgid & 0xFFFF, msgid >> 16,
    )  # fmt: skip
    frame = header + body
    frame += mcrf4xx(frame[1:] + spec.crc_extra).to_bytes(2, "little")
    if not signed:
        return frame
    frame += _SIGNING_PREFIX.pack(signing.link_id, signing.timestamp)[:7]
    frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
    signing.timestamp += 1
    return frame


def _pymavlink_pack(mav: Any, msg: Any) -> bytes:
    buf: bytes = msg.pack(mav)
    return buf


# ------------------------------------------------------------------------------------------ parsing


@dataclass(slots=True)
class ParsedDatagram:
    """The result of parsing one datagram: good packets, and why the rest was refused."""

    messages: list[Any] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    packets: list[bytes] = field(default_factory=list)  # well-framed packets (valid CRC), for the tlog
    signature_refusals: int = 0


@dataclass(slots=True)
class Downlink:
    """What a vehicle got from one datagram."""

    commands: list[LinkCommand] = field(default_factory=list)
    poses: list[tuple[float, RigidBodyPose]] = field(default_factory=list)
    gcs_heartbeats: int = 0
    errors: list[str] = field(default_factory=list)
    ignored: int = 0
    packets: list[bytes] = field(default_factory=list)
    others: int = 0
    """Packets for another vehicle of a shared endpoint (``decode_downlink(..., shared=True)``)."""


@dataclass(slots=True)
class Uplink:
    """What the ground station got from one datagram."""

    reports: list[LinkReport] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    ignored: int = 0
    acks: int = 0
    packets: list[bytes] = field(default_factory=list)


def _clamp(x: float, lo: float, hi: float) -> float:
    if math.isnan(x):
        return lo
    return lo if x < lo else hi if x > hi else x


class MavlinkCodec(Codec):
    name: ClassVar[str] = "mavlink"

    def __init__(
        self,
        ctx: CodecContext,
        *,
        sysid: int | None = None,
        gcs_sysid: int = GCS_SYSID,
        profile: str | None = None,
        fault_format: str = "debug_array",
        pwm_max: float | None = None,
        max_radps: float | None = None,
        wheel_radius_m: float | None = None,
        half_track_m: float | None = None,
        signing: SigningConfig | None = None,
        dialect: str = "common",
        pymavlink_pack: bool = False,
    ) -> None:
        """``pymavlink_pack``: pack every outgoing message with pymavlink's own ``pack`` (the reference the
        fast path's bytes are tested and benchmarked against) instead of :func:`fast_pack`."""
        super().__init__(ctx)
        self.pymavlink_pack = pymavlink_pack
        self._packer: Callable[[Any, Any], bytes] = _pymavlink_pack if pymavlink_pack else fast_pack
        self.sysid = 1 + ctx.index if sysid is None else sysid
        if not 1 <= self.sysid <= 254 or self.sysid == gcs_sysid:
            raise ValueError(f"MAVLink sysid {self.sysid} for {ctx.vehicle} must be in 1..254 and not {gcs_sysid}")
        self.gcs_sysid = gcs_sysid
        self.kind = ctx.kind
        self.profile = resolve_profile(ctx.kind, profile)
        if fault_format not in FAULT_FORMATS:
            raise ValueError(f"MAVLink fault format {fault_format!r} is not one of {', '.join(FAULT_FORMATS)}")
        self.fault_format = fault_format
        quad, uni = QuadrotorParams(), UnicycleParams()
        self.pwm_max = quad.pwm_max if pwm_max is None else pwm_max
        self.max_radps = uni.wheel_speed_max_radps if max_radps is None else max_radps
        self.wheel_radius_m = uni.wheel_radius_m if wheel_radius_m is None else wheel_radius_m
        self.half_track_m = uni.half_track_m if half_track_m is None else half_track_m
        if self.pwm_max <= 0 or self.max_radps <= 0 or self.wheel_radius_m <= 0 or self.half_track_m <= 0:
            raise ValueError("MAVLink codec: pwm_max, max_radps, wheel_radius_m and half_track_m must be > 0")
        self.mod = load_dialect(dialect)
        cls = _safe_mavlink_class(self.mod)
        self._gcs = cls(None, srcSystem=gcs_sysid, srcComponent=GCS_COMPID)
        self._veh = cls(None, srcSystem=self.sysid, srcComponent=VEHICLE_COMPID)
        self._rx = cls(None)
        self._rx.robust_parsing = True
        self.signing_enabled = signing is not None
        shared = self._rx.signing
        if signing is not None:
            shared.secret_key = signing.key
            shared.link_id = signing.link_id
            shared.timestamp = signing.initial_timestamp or wall_signing_timestamp()
            shared.sign_outgoing = True
            shared.allow_unsigned_callback = None
        self._gcs.signing = shared
        self._veh.signing = shared
        self._named_gamma: dict[int, dict[int, float]] = {}  # time_boot_ms -> {index: gamma}
        # The arm request sent last (ground end) and not answered yet: COMMAND_ACK names the command only.
        self._arm_pending: bool | None = None
        self._stop_sent: StopReason | None = None  # the reason of the last stop sent (ground end)
        self.skipped_names = 0

    # --------------------------------------------------------------------------- low level

    @property
    def signing_timestamp(self) -> int:
        ts: int = self._rx.signing.timestamp
        return ts

    def _pack(self, mav: Any, msg: Any) -> bytes:
        if self.signing_enabled:
            # The spec's rule: the next timestamp is max(now, last + 1); pack() adds the + 1.
            mav.signing.timestamp = max(mav.signing.timestamp, wall_signing_timestamp())
        buf = self._packer(mav, msg)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def pack_gcs(self, msg: Any) -> bytes:
        """Serialise a pymavlink message as the ground station (sysid ``gcs_sysid``)."""
        return self._pack(self._gcs, msg)

    def pack_vehicle(self, msg: Any) -> bytes:
        """Serialise a pymavlink message as the vehicle (its sysid)."""
        return self._pack(self._veh, msg)

    def gcs_heartbeat(self) -> bytes:
        m = self.mod
        return self.pack_gcs(
            m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE, 3)
        )

    def command_ack(self, command: int, accepted: bool = True) -> bytes:
        """A COMMAND_ACK (ACCEPTED, or DENIED) from the vehicle to the ground station."""
        return self.pack_vehicle(self._ack_message(command, accepted))

    def _ack_message(self, command: int, accepted: bool, result_param2: int = 0) -> Any:
        m = self.mod
        result = m.MAV_RESULT_ACCEPTED if accepted else m.MAV_RESULT_DENIED
        return m.MAVLink_command_ack_message(command, result, 0, result_param2, self.gcs_sysid, GCS_COMPID)

    def stop_command(self, reason: StopReason) -> int:
        """The MAV_CMD a stop of ``reason`` is sent as (see :meth:`command_messages`)."""
        m = self.mod
        if reason == "estop":
            return int(m.MAV_CMD_COMPONENT_ARM_DISARM)
        if reason == "hold":
            return int(m.MAV_CMD_DO_PAUSE_CONTINUE)
        return int(m.MAV_CMD_NAV_LAND if self.kind == "uav" else m.MAV_CMD_COMPONENT_ARM_DISARM)

    def parse(self, data: bytes) -> ParsedDatagram:
        """Parse one datagram. Each datagram is framed on its own: a truncated packet never leaks
        into the next one."""
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = self.mod.HEADER_LEN_V1 + 2
        out = ParsedDatagram()
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises assorted errors on hostile input
            out.errors.append(f"mavlink: unparsable datagram ({type(exc).__name__}: {exc})")
            return out
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                reason = str(getattr(msg, "reason", "bad data"))
                if "signature" in reason.lower():
                    out.signature_refusals += 1
                    out.packets.append(bytes(msg.data))
                    out.errors.append("mavlink: refused packet (unsigned, wrong key or replayed)")
                else:
                    out.errors.append(f"mavlink: {reason}")
                continue
            out.packets.append(bytes(msg.get_msgbuf()))
            if msg.get_type() == "UNKNOWN" or msg.get_msgId() < 0:
                out.errors.append(f"mavlink: unknown message id {msg.get_msgId()}")
                continue
            out.messages.append(msg)
        if rx.buf_len() > 0:
            out.errors.append(f"mavlink: {rx.buf_len()} trailing bytes (truncated packet)")
        return out

    # --------------------------------------------------------------------------- commands

    def command_messages(self, cmd: LinkCommand) -> list[Any]:
        """The pymavlink message objects for one command (not yet packed)."""
        m = self.mod
        tgt, comp = self.sysid, VEHICLE_COMPID
        t_us = max(0, round(cmd.t_s * 1e6))
        if isinstance(cmd, ArmCommand):
            self._arm_pending = cmd.armed
            arm = 1.0 if cmd.armed else 0.0
            return [
                m.MAVLink_command_long_message(
                    tgt, comp, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, arm, 0, math.nan, 0, 0, 0, 0
                )
            ]
        if isinstance(cmd, StopCommand):
            self._stop_sent = cmd.reason
            reason = float(STOP_REASONS.index(cmd.reason))
            conf = min(max(cmd.repeat, 0), 255)  # COMMAND_LONG.confirmation: 0 first, then each retransmission
            command = self.stop_command(cmd.reason)
            force = FORCE_DISARM_MAGIC if cmd.reason == "estop" else 0.0  # a forced disarm: motors off now
            tail = 4 * [math.nan] if command == m.MAV_CMD_NAV_LAND else 4 * [0.0]  # NaN: land where it is
            return [m.MAVLink_command_long_message(tgt, comp, command, conf, 0.0, force, reason, *tail)]
        if isinstance(cmd, MotorPwmCommand):
            if self.kind != "uav":
                raise ValueError(f"{self.ctx.vehicle}: MotorPwmCommand for a {self.kind}")
            unit = [_clamp(p / self.pwm_max, 0.0, 1.0) for p in cmd.pwm]
            if self.profile == "actuator_target":
                return [m.MAVLink_set_actuator_control_target_message(t_us, 0, tgt, comp, [*unit, 0, 0, 0, 0])]
            if self.profile == "do_set_actuator":
                p = [2.0 * u - 1.0 for u in unit]
                return [
                    m.MAVLink_command_long_message(
                        tgt, comp, m.MAV_CMD_DO_SET_ACTUATOR, 0, p[0], p[1], p[2], p[3], math.nan, math.nan, 0
                    )
                ]
            if self.profile == "rc_override":
                us = [round(1000 + 1000 * u) for u in unit]
                return [m.MAVLink_rc_channels_override_message(tgt, comp, *us, *([_U16_MAX] * 4))]
            return [
                m.MAVLink_hil_actuator_controls_message(
                    t_us, [*cmd.pwm, *([0.0] * 12)], m.MAV_MODE_FLAG_SAFETY_ARMED, 0
                )
            ]
        if self.kind != "ugv":
            raise ValueError(f"{self.ctx.vehicle}: WheelSpeedCommand for a {self.kind}")
        if self.profile == "actuator_target":
            c = [
                _clamp(cmd.right_radps / self.max_radps, -1, 1),
                _clamp(cmd.left_radps / self.max_radps, -1, 1),
            ]
            return [m.MAVLink_set_actuator_control_target_message(t_us, 0, tgt, comp, [*c, 0, 0, 0, 0, 0, 0])]
        if self.profile == "velocity":
            r, h = self.wheel_radius_m, self.half_track_m
            v = r * (cmd.right_radps + cmd.left_radps) / 2.0
            omega_flu = r * (cmd.right_radps - cmd.left_radps) / (2.0 * h)
            return [
                m.MAVLink_set_position_target_local_ned_message(
                    (t_us // 1000) & 0xFFFFFFFF, tgt, comp, m.MAV_FRAME_BODY_NED, _VELOCITY_TYPE_MASK,
                    0, 0, 0, v, 0, 0, 0, 0, 0, 0, -omega_flu,
                )
            ]  # fmt: skip
        return [
            m.MAVLink_hil_actuator_controls_message(
                t_us, [cmd.right_radps, cmd.left_radps, *([0.0] * 14)], m.MAV_MODE_FLAG_SAFETY_ARMED, 0
            )
        ]

    def encode_command(self, cmd: LinkCommand) -> bytes:
        return b"".join(self.pack_gcs(msg) for msg in self.command_messages(cmd))

    def _command_from(self, msg: Any) -> LinkCommand | None:
        """The command a (ground-station-sent) message stands for; None when it maps to none."""
        m, v = self.mod, self.ctx.vehicle
        typ = msg.get_type()
        if typ == "COMMAND_LONG":
            cmd_id = msg.command
            ridx = int(msg.param3) if math.isfinite(msg.param3) and 0 <= msg.param3 < len(STOP_REASONS) else 0
            if cmd_id == m.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1:
                return ArmCommand(v, 0.0, True)
            if cmd_id == m.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 0 and math.isnan(msg.param3):
                return ArmCommand(v, 0.0, False)
            if cmd_id == m.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 0:
                reason: StopReason = "estop" if msg.param2 == FORCE_DISARM_MAGIC else STOP_REASONS[ridx]
                return StopCommand(v, 0.0, reason)
            if cmd_id == m.MAV_CMD_DO_PAUSE_CONTINUE and msg.param1 == 0:
                return StopCommand(v, 0.0, "hold")
            if cmd_id == m.MAV_CMD_NAV_LAND:
                return StopCommand(v, 0.0, STOP_REASONS[ridx])
            if cmd_id == m.MAV_CMD_DO_SET_ACTUATOR and self.kind == "uav" and msg.param7 == 0:
                p = [msg.param1, msg.param2, msg.param3, msg.param4]
                pwm = tuple(self.pwm_max * _clamp((x + 1.0) / 2.0, 0.0, 1.0) for x in p)
                return MotorPwmCommand(v, 0.0, (pwm[0], pwm[1], pwm[2], pwm[3]))
            return None
        if typ == "SET_ACTUATOR_CONTROL_TARGET" and msg.group_mlx == 0:
            t_s = msg.time_usec * 1e-6
            c = msg.controls
            if self.kind == "uav":
                pwm = tuple(self.pwm_max * _clamp(x, 0.0, 1.0) for x in c[:4])
                return MotorPwmCommand(v, t_s, (pwm[0], pwm[1], pwm[2], pwm[3]))
            return WheelSpeedCommand(v, t_s, c[0] * self.max_radps, c[1] * self.max_radps)
        if typ == "RC_CHANNELS_OVERRIDE" and self.kind == "uav":
            ch = [msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw]
            if any(x in (0, _U16_MAX) for x in ch):
                return None
            pwm = tuple(self.pwm_max * _clamp((x - 1000) / 1000.0, 0.0, 1.0) for x in ch)
            return MotorPwmCommand(v, 0.0, (pwm[0], pwm[1], pwm[2], pwm[3]))
        if typ == "HIL_ACTUATOR_CONTROLS":
            t_s = msg.time_usec * 1e-6
            c = msg.controls
            if self.kind == "uav":
                return MotorPwmCommand(v, t_s, (c[0], c[1], c[2], c[3]))
            return WheelSpeedCommand(v, t_s, c[0], c[1])
        if typ == "SET_POSITION_TARGET_LOCAL_NED" and self.kind == "ugv":
            if msg.coordinate_frame != m.MAV_FRAME_BODY_NED:
                return None
            r, h = self.wheel_radius_m, self.half_track_m
            omega_flu = -msg.yaw_rate
            right = (msg.vx + h * omega_flu) / r
            left = (msg.vx - h * omega_flu) / r
            return WheelSpeedCommand(v, msg.time_boot_ms * 1e-3, right, left)
        return None

    def decode_downlink(self, data: bytes, *, shared: bool = False) -> Downlink:
        """Everything a vehicle can use from one datagram (commands, ground heartbeats). ``shared``: the
        vehicle is one of several behind one endpoint, so packets for another system id are theirs
        (counted in ``others``), not errors."""
        parsed = self.parse(data)
        out = Downlink(errors=parsed.errors, packets=parsed.packets)
        for msg in parsed.messages:
            if msg.get_srcSystem() != self.gcs_sysid:
                out.errors.append(f"mavlink: packet from sysid {msg.get_srcSystem()}, expected the ground station")
                continue
            target = getattr(msg, "target_system", None)
            if target is not None and target not in (0, self.sysid):
                if shared:
                    out.others += 1
                else:
                    out.errors.append(f"mavlink: packet for sysid {target}, this vehicle is {self.sysid}")
                continue
            if msg.get_type() == "HEARTBEAT":
                out.gcs_heartbeats += 1
                continue
            if msg.get_type() == "ATT_POS_MOCAP":
                out.poses.append(self._pose_from(msg))
                continue
            cmd = self._command_from(msg)
            if cmd is None:
                out.ignored += 1
            else:
                out.commands.append(cmd)
        return out

    def pose_message(self, t_s: float, pose: RigidBodyPose) -> Any:
        """ATT_POS_MOCAP for the vehicle's own pose. Our world is x forward, y left, z up with a
        FLU body; MAVLink wants NED/FRD: a half turn about x, so y and z (and the quaternion's y and
        z) change sign. Covariance unknown: NaN in element 0, as the spec asks."""
        x, y, z = pose.pos_m
        qx, qy, qz, qw = pose.quat_xyzw
        cov = [math.nan] + [0.0] * 20
        return self.mod.MAVLink_att_pos_mocap_message(max(0, round(t_s * 1e6)), [qw, qx, -qy, -qz], x, -y, -z, cov)

    def _pose_from(self, msg: Any) -> tuple[float, RigidBodyPose]:
        qw, qx, qy, qz = msg.q
        pose = RigidBodyPose(self.sysid, (msg.x, -msg.y, -msg.z), (qx, -qy, -qz, qw))
        return msg.time_usec * 1e-6, pose

    def decode_command(self, data: bytes) -> LinkCommand:
        down = self.decode_downlink(data)
        if down.errors:
            raise DecodeError(down.errors[0])
        if len(down.commands) != 1:
            raise DecodeError(f"mavlink: {len(down.commands)} commands in the datagram, expected 1")
        return down.commands[0]

    # --------------------------------------------------------------------------- reports

    def report_messages(self, msg: LinkReport) -> list[Any]:
        m = self.mod
        if isinstance(msg, ArmAck):
            return [self._ack_message(m.MAV_CMD_COMPONENT_ARM_DISARM, msg.accepted)]
        if isinstance(msg, StopAck):
            # the stop's command, ACCEPTED; result_param2 = reason index + 1 (0: not given, as an autopilot acks)
            return [self._ack_message(self.stop_command(msg.reason), True, STOP_REASONS.index(msg.reason) + 1)]
        if isinstance(msg, FaultReport):
            if self.fault_format == "named_value":
                t_ms = max(0, round(msg.t_s * 1e3)) & 0xFFFFFFFF
                return [
                    m.MAVLink_named_value_float_message(t_ms, f"gamma{i}".encode(), g) for i, g in enumerate(msg.gamma)
                ]
            if len(msg.gamma) > 57:
                raise ValueError(f"{self.ctx.vehicle}: {len(msg.gamma)} actuators do not fit DEBUG_FLOAT_ARRAY")
            data = [float(len(msg.gamma)), *msg.gamma]
            data += [0.0] * (58 - len(data))
            t_us = max(0, round(msg.t_s * 1e6))
            return [m.MAVLink_debug_float_array_message(t_us, FAULT_ARRAY_NAME.encode(), msg.seq & 0xFFFF, data)]
        if isinstance(msg, Heartbeat):
            typ = m.MAV_TYPE_QUADROTOR if self.kind == "uav" else m.MAV_TYPE_GROUND_ROVER
            return [
                m.MAVLink_heartbeat_message(
                    typ, m.MAV_AUTOPILOT_GENERIC, m.MAV_MODE_FLAG_SAFETY_ARMED, 0, m.MAV_STATE_ACTIVE, 3
                )
            ]
        t_ms = max(0, round(msg.t_s * 1e3)) & 0xFFFFFFFF
        out = []
        for key, val in msg.values:
            name = key.encode()[:10]
            if len(key.encode()) > 10:
                self.skipped_names += 1
                log.warning(
                    "%s: telemetry name %r truncated to %r (NAMED_VALUE_FLOAT holds 10 bytes)",
                    self.ctx.vehicle,
                    key,
                    name,
                )
            out.append(m.MAVLink_named_value_float_message(t_ms, name, val))
        return out

    def encode_report(self, msg: LinkReport) -> bytes:
        return b"".join(self.pack_vehicle(x) for x in self.report_messages(msg))

    def _gamma_count(self) -> int:
        return 4 if self.kind == "uav" else 2

    def decode_uplink(self, data: bytes) -> Uplink:
        """Everything the ground station can use from one datagram (or the packets of one stream read),
        in the order it was sent. A run of NAMED_VALUE_FLOATs with one ``time_boot_ms`` and distinct
        names is one report (a telemetry set, or the parts of a ``gamma<i>`` fault report)."""
        parsed = self.parse(data)
        out = Uplink(errors=parsed.errors, packets=parsed.packets)
        v = self.ctx.vehicle
        named: list[tuple[int, str, float]] = []
        for msg in parsed.messages:
            if msg.get_srcSystem() != self.sysid:
                out.errors.append(f"mavlink: packet from sysid {msg.get_srcSystem()}, expected {self.sysid}")
                continue
            typ = msg.get_type()
            if typ == "NAMED_VALUE_FLOAT":
                name = msg.name.decode(errors="replace") if isinstance(msg.name, bytes) else str(msg.name)
                if named and (msg.time_boot_ms != named[0][0] or any(n == name for _, n, _ in named)):
                    self._named_run(named, out)
                named.append((msg.time_boot_ms, name, msg.value))
                continue
            if named:
                self._named_run(named, out)
            if typ == "HEARTBEAT":
                out.reports.append(Heartbeat(v, 0.0, msg.get_seq()))
            elif typ == "DEBUG_FLOAT_ARRAY" and msg.name == FAULT_ARRAY_NAME:
                d = msg.data
                n = int(d[0]) if d and math.isfinite(d[0]) else -1
                if not 0 < n < len(d) or d[0] != n:
                    out.errors.append(f"mavlink: {FAULT_ARRAY_NAME} with a bad actuator count {d[0] if d else None}")
                    continue
                out.reports.append(FaultReport(v, msg.time_usec * 1e-6, tuple(d[1 : 1 + n]), msg.array_id))
            elif typ == "SYS_STATUS" and msg.voltage_battery != _U16_MAX:
                out.reports.append(Telemetry(v, 0.0, (("battery_v", msg.voltage_battery * 1e-3),)))
            elif typ == "COMMAND_ACK":
                out.acks += 1
                report = self._ack_report(msg)
                if report is not None:
                    out.reports.append(report)
            else:
                out.ignored += 1
        if named:
            self._named_run(named, out)
        return out

    def _ack_report(self, msg: Any) -> ArmAck | StopAck | None:
        """What a COMMAND_ACK answers: the pending arm request (ArmAck), or a stop (StopAck: its
        command ACCEPTED; the reason from result_param2 = index + 1, else the last stop sent)."""
        m, v = self.mod, self.ctx.vehicle
        rp2 = int(msg.result_param2)
        stop_ids = (m.MAV_CMD_COMPONENT_ARM_DISARM, m.MAV_CMD_DO_PAUSE_CONTINUE, m.MAV_CMD_NAV_LAND)
        given = 1 <= rp2 <= len(STOP_REASONS)
        if msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM and self._arm_pending is not None and not given:
            accepted = msg.result == m.MAV_RESULT_ACCEPTED
            asked, self._arm_pending = self._arm_pending, None
            return ArmAck(v, 0.0, asked if accepted else not asked, accepted)
        if msg.command in stop_ids and msg.result == m.MAV_RESULT_ACCEPTED:
            reason: StopReason = STOP_REASONS[rp2 - 1] if given else (self._stop_sent or "exit")
            return StopAck(v, 0.0, reason)
        return None

    def _named_run(self, named: list[tuple[int, str, float]], out: Uplink) -> None:
        """One run of NAMED_VALUE_FLOATs (emptied): gamma parts towards a fault report, the rest one
        telemetry report."""
        telemetry: list[tuple[str, float]] = []
        for t_ms, name, value in named:
            if name.startswith("gamma") and name[5:].isdigit():
                report = self._named_gamma_part(t_ms, int(name[5:]), value)
                if report is not None:
                    out.reports.append(report)
            else:
                telemetry.append((name, value))
        if telemetry:
            out.reports.append(Telemetry(self.ctx.vehicle, named[0][0] * 1e-3, tuple(telemetry)))
        named.clear()

    def _named_gamma_part(self, t_ms: int, index: int, value: float) -> FaultReport | None:
        n = self._gamma_count()
        if index >= n:
            return None
        parts = self._named_gamma.setdefault(t_ms, {})
        parts[index] = value
        if len(self._named_gamma) > 8:  # forget incomplete old groups
            for old in sorted(self._named_gamma)[:-8]:
                del self._named_gamma[old]
        if len(parts) < n:
            return None
        del self._named_gamma[t_ms]
        return FaultReport(self.ctx.vehicle, t_ms * 1e-3, tuple(parts[i] for i in range(n)))

    def decode_report(self, data: bytes) -> LinkReport:
        up = self.decode_uplink(data)
        if up.errors:
            raise DecodeError(up.errors[0])
        if len(up.reports) != 1:
            raise DecodeError(f"mavlink: {len(up.reports)} reports in the datagram, expected 1")
        return up.reports[0]
