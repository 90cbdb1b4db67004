"""Codecs turn messages into the bytes of one protocol and back.

A :class:`Codec` is built per vehicle (it may need a system id or CAN node id) and is used on both
ends: the ground station encodes commands and decodes reports; a simulated vehicle does the
reverse. ``decode_*`` raise :class:`DecodeError` with a reason; callers count and drop.
"""

from __future__ import annotations

import struct
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from ground_station.messages import (
    STOP_REASONS,
    ArmAck,
    ArmCommand,
    FaultReport,
    Heartbeat,
    LinkCommand,
    LinkReport,
    MotorPwmCommand,
    StopAck,
    StopCommand,
    Telemetry,
    WheelSpeedCommand,
    slot_setters,
)


class DecodeError(ValueError):
    """Bytes that are not a valid message of the protocol; the text says why."""


def _setpoint_builders() -> tuple[
    Callable[[str, float, tuple[float, float, float, float], int], MotorPwmCommand],
    Callable[[str, float, float, float, int], WheelSpeedCommand],
]:
    """Constructors of :class:`MotorPwmCommand` and :class:`WheelSpeedCommand` by :func:`slot_setters`
    (the classes themselves if they changed)."""
    pwm_slots = slot_setters(MotorPwmCommand, ("vehicle", "t_s", "pwm", "seq"))
    wheel_slots = slot_setters(WheelSpeedCommand, ("vehicle", "t_s", "right_radps", "left_radps", "seq"))
    if pwm_slots is None or wheel_slots is None:
        return MotorPwmCommand, WheelSpeedCommand
    p_vehicle, p_t, p_pwm, p_seq = pwm_slots
    w_vehicle, w_t, w_right, w_left, w_seq = wheel_slots
    new = object.__new__

    def pwm(vehicle: str, t_s: float, values: tuple[float, float, float, float], seq: int) -> MotorPwmCommand:
        cmd: MotorPwmCommand = new(MotorPwmCommand)
        p_vehicle(cmd, vehicle)
        p_t(cmd, t_s)
        p_pwm(cmd, values)
        p_seq(cmd, seq)
        return cmd

    def wheels(vehicle: str, t_s: float, right: float, left: float, seq: int) -> WheelSpeedCommand:
        cmd: WheelSpeedCommand = new(WheelSpeedCommand)
        w_vehicle(cmd, vehicle)
        w_t(cmd, t_s)
        w_right(cmd, right)
        w_left(cmd, left)
        w_seq(cmd, seq)
        return cmd

    return pwm, wheels


_make_pwm, _make_wheels = _setpoint_builders()


@dataclass(frozen=True, slots=True)
class CodecContext:
    """What a codec may need to know about the vehicle at the other end."""

    vehicle: str
    kind: str  # "uav" | "ugv"
    index: int = 0  # position of the vehicle in the config (0-based), for default ids


class Codec(ABC):
    name: ClassVar[str] = ""

    def __init__(self, ctx: CodecContext) -> None:
        self.ctx = ctx

    @abstractmethod
    def encode_command(self, cmd: LinkCommand) -> bytes: ...

    @abstractmethod
    def decode_command(self, data: bytes) -> LinkCommand: ...

    @abstractmethod
    def encode_report(self, msg: LinkReport) -> bytes: ...

    @abstractmethod
    def decode_report(self, data: bytes) -> LinkReport: ...


# ----------------------------------------------------------------------------------- wire v1
# The ground station's own compact binary encoding (used by the loopback medium and as the Zenoh
# payload). Documented in docs/wire-format.md. Little-endian:
#   header  : magic b"GS" | version u8 (=1) | type u8 | seq u32 | t_s f64          (16 bytes)
#   type 1  MotorPwm     : 4 × f32 pwm
#   type 2  WheelSpeed   : f32 right_radps | f32 left_radps
#   type 3  Stop         : u8 reason index
#   type 4  Arm          : u8 armed (1 arm, 0 disarm)
#   type 16 FaultReport  : u8 n | n × f32 gamma
#   type 17 Heartbeat    : (empty)
#   type 18 Telemetry    : u8 n | n × (u8 len | name utf-8 | f64 value)
#   type 19 ArmAck       : u8 armed | u8 accepted
#   type 20 StopAck      : u8 reason index (of the stop obeyed)

_HDR = struct.Struct("<2sBBId")
_MAGIC = b"GS"
WIRE_VERSION = 1
_PWM = struct.Struct("<4f")
_WHEEL = struct.Struct("<2f")
# The setpoints sent every tick, encoded in one pack of the whole datagram (header and body) and decoded
# in one unpack once its first four bytes (magic, version, type) and its length say what it is; every
# other datagram takes the general path (``_split``), which would decode these the same way.
_PWM_MSG = struct.Struct("<2sBBId4f")
_WHEEL_MSG = struct.Struct("<2sBBId2f")
_PWM_LEAD = _MAGIC + bytes((WIRE_VERSION, 1))
_WHEEL_LEAD = _MAGIC + bytes((WIRE_VERSION, 2))


class WireCodec(Codec):
    name = "wire"

    def _hdr(self, typ: int, seq: int, t_s: float) -> bytes:
        return _HDR.pack(_MAGIC, WIRE_VERSION, typ, seq & 0xFFFFFFFF, t_s)

    def _split(self, data: bytes) -> tuple[int, int, float, bytes]:
        if len(data) < _HDR.size:
            raise DecodeError(f"wire: {len(data)} bytes is shorter than the {_HDR.size}-byte header")
        magic, ver, typ, seq, t_s = _HDR.unpack_from(data)
        if magic != _MAGIC:
            raise DecodeError(f"wire: bad magic {magic!r}")
        if ver != WIRE_VERSION:
            raise DecodeError(f"wire: unsupported version {ver} (this build speaks {WIRE_VERSION})")
        return typ, seq, t_s, data[_HDR.size :]

    def encode_command(self, cmd: LinkCommand) -> bytes:
        if isinstance(cmd, MotorPwmCommand):
            return _PWM_MSG.pack(_MAGIC, WIRE_VERSION, 1, cmd.seq & 0xFFFFFFFF, cmd.t_s, *cmd.pwm)
        if isinstance(cmd, WheelSpeedCommand):
            return _WHEEL_MSG.pack(
                _MAGIC, WIRE_VERSION, 2, cmd.seq & 0xFFFFFFFF, cmd.t_s, cmd.right_radps, cmd.left_radps
            )
        if isinstance(cmd, ArmCommand):
            return self._hdr(4, cmd.seq, cmd.t_s) + bytes([1 if cmd.armed else 0])
        return self._hdr(3, cmd.seq, cmd.t_s) + bytes([STOP_REASONS.index(cmd.reason)])

    def decode_command(self, data: bytes) -> LinkCommand:
        size = len(data)
        if size == _PWM_MSG.size and data[:4] == _PWM_LEAD:
            _, _, _, seq, t_s, p0, p1, p2, p3 = _PWM_MSG.unpack(data)
            return _make_pwm(self.ctx.vehicle, t_s, (p0, p1, p2, p3), seq)
        if size == _WHEEL_MSG.size and data[:4] == _WHEEL_LEAD:
            _, _, _, seq, t_s, r, lft = _WHEEL_MSG.unpack(data)
            return _make_wheels(self.ctx.vehicle, t_s, r, lft, seq)
        typ, seq, t_s, body = self._split(data)
        v = self.ctx.vehicle
        if typ == 1 and len(body) == _PWM.size:
            p = _PWM.unpack(body)
            return MotorPwmCommand(v, t_s, (p[0], p[1], p[2], p[3]), seq)
        if typ == 2 and len(body) == _WHEEL.size:
            r, lft = _WHEEL.unpack(body)
            return WheelSpeedCommand(v, t_s, r, lft, seq)
        if typ == 3 and len(body) == 1 and body[0] < len(STOP_REASONS):
            return StopCommand(v, t_s, STOP_REASONS[body[0]], seq)
        if typ == 4 and len(body) == 1 and body[0] in (0, 1):
            return ArmCommand(v, t_s, body[0] == 1, seq)
        raise DecodeError(f"wire: type {typ} with a {len(body)}-byte body is not a command")

    def encode_report(self, msg: LinkReport) -> bytes:
        if isinstance(msg, ArmAck):
            return self._hdr(19, msg.seq, msg.t_s) + bytes([int(msg.armed), int(msg.accepted)])
        if isinstance(msg, StopAck):
            return self._hdr(20, msg.seq, msg.t_s) + bytes([STOP_REASONS.index(msg.reason)])
        if isinstance(msg, FaultReport):
            n = len(msg.gamma)
            return self._hdr(16, msg.seq, msg.t_s) + struct.pack(f"<B{n}f", n, *msg.gamma)
        if isinstance(msg, Heartbeat):
            return self._hdr(17, msg.seq, msg.t_s)
        out = bytearray(self._hdr(18, 0, msg.t_s))
        out.append(len(msg.values))
        for key, val in msg.values:
            kb = key.encode()
            out += bytes([len(kb)]) + kb + struct.pack("<d", val)
        return bytes(out)

    def decode_report(self, data: bytes) -> LinkReport:
        typ, seq, t_s, body = self._split(data)
        v = self.ctx.vehicle
        if typ == 19 and len(body) == 2 and body[0] in (0, 1) and body[1] in (0, 1):
            return ArmAck(v, t_s, body[0] == 1, body[1] == 1, seq)
        if typ == 20 and len(body) == 1 and body[0] < len(STOP_REASONS):
            return StopAck(v, t_s, STOP_REASONS[body[0]], seq)
        if typ == 16 and body and len(body) == 1 + 4 * body[0]:
            n = body[0]
            return FaultReport(v, t_s, struct.unpack_from(f"<{n}f", body, 1), seq)
        if typ == 17 and not body:
            return Heartbeat(v, t_s, seq)
        if typ == 18 and body:
            try:
                n, pos, vals = body[0], 1, []
                for _ in range(n):
                    ln = body[pos]
                    key = body[pos + 1 : pos + 1 + ln].decode()
                    (val,) = struct.unpack_from("<d", body, pos + 1 + ln)
                    vals.append((key, val))
                    pos += 1 + ln + 8
            except (IndexError, struct.error, UnicodeDecodeError) as exc:
                raise DecodeError(f"wire: truncated telemetry ({exc})") from exc
            if pos != len(body):
                raise DecodeError(f"wire: {len(body) - pos} trailing bytes after telemetry")
            return Telemetry(v, t_s, tuple(vals))
        raise DecodeError(f"wire: type {typ} with a {len(body)}-byte body is not a report")
