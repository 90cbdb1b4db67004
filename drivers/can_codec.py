"""CAN codec: the frames of ``config/ftcc.dbc``, encoded and decoded with cantools.

Frame ids are the DBC's base ids plus the vehicle's node id in the low 4 bits (node 1..15, default
``1 + index``); see the DBC's comments and ``docs/transports.md``. Values are clamped to the signal
ranges before encoding (cantools refuses out-of-range values) and every clamp is counted.

For the loopback medium, which carries bytes, one message is serialised as::

    f64 t_s (little-endian)  |  repeated: u32 frame id (bit 31 = extended) | u8 dlc | dlc data bytes

A telemetry record with several values is several frames (Index 0..Count-1, same Seq); the
:class:`TelemetryAssembler` joins them back into one :class:`Telemetry`.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import cantools
from cantools.database.can import Database, Message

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
    StopReason,
    Telemetry,
    WheelSpeedCommand,
)

from .codec import Codec, CodecContext, DecodeError

log = logging.getLogger(__name__)

DBC_PATH = Path(__file__).resolve().parent.parent / "config" / "ftcc.dbc"
NODE_MASK = 0x00F
FUNCTION_MASK = 0x7F0
BROADCAST_NODE = 0
EXTENDED_FLAG = 0x8000_0000

ID_STOP = 0x080
ID_ARM = 0x090
ID_ARM_ACK = 0x0A0
ID_STOP_ACK = 0x0B0
ID_FAULT = 0x100
ID_WHEEL = 0x200
ID_PWM = 0x210
ID_TELEMETRY = 0x300
ID_HEARTBEAT = 0x700
ID_GS_HEARTBEAT = 0x710
DOWNLINK_IDS = (ID_STOP, ID_ARM, ID_WHEEL, ID_PWM, ID_GS_HEARTBEAT)
UPLINK_IDS = (ID_ARM_ACK, ID_STOP_ACK, ID_FAULT, ID_TELEMETRY, ID_HEARTBEAT)


_BLOB_HDR = struct.Struct("<d")
_FRAME_HDR = struct.Struct("<IB")

_DB_CACHE: dict[Path, Database] = {}


def load_dbc(path: Path | None = None) -> Database:
    """The repo's DBC (cached), with the node-id mask set so base ids match every node's frames."""
    p = (path or DBC_PATH).resolve()
    db = _DB_CACHE.get(p)
    if db is None:
        loaded = cantools.database.load_file(str(p), frame_id_mask=FUNCTION_MASK)
        if not isinstance(loaded, Database):
            raise TypeError(f"{p} is not a CAN database")
        db = _DB_CACHE[p] = loaded
    return db


@dataclass(frozen=True, slots=True)
class CanFrame:
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False

    @property
    def node(self) -> int:
        return self.arbitration_id & NODE_MASK

    @property
    def function(self) -> int:
        return self.arbitration_id & FUNCTION_MASK


def pack_frames(t_s: float, frames: list[CanFrame]) -> bytes:
    out = bytearray(_BLOB_HDR.pack(t_s))
    for f in frames:
        fid = f.arbitration_id | (EXTENDED_FLAG if f.is_extended_id else 0)
        out += _FRAME_HDR.pack(fid, len(f.data)) + f.data
    return bytes(out)


def unpack_frames(data: bytes) -> tuple[float, list[CanFrame]]:
    if len(data) < _BLOB_HDR.size + _FRAME_HDR.size:
        raise DecodeError(f"can: {len(data)} bytes is too short for a frame record")
    (t_s,) = _BLOB_HDR.unpack_from(data)
    pos, frames = _BLOB_HDR.size, []
    while pos < len(data):
        if pos + _FRAME_HDR.size > len(data):
            raise DecodeError("can: truncated frame header")
        fid, dlc = _FRAME_HDR.unpack_from(data, pos)
        pos += _FRAME_HDR.size
        if dlc > 64 or pos + dlc > len(data):
            raise DecodeError(f"can: frame dlc {dlc} runs past the record")
        ext = bool(fid & EXTENDED_FLAG)
        frames.append(CanFrame(fid & 0x1FFF_FFFF, bytes(data[pos : pos + dlc]), ext))
        pos += dlc
    return t_s, frames


@dataclass(slots=True)
class TelemetryAssembler:
    """Joins FTCC_Telemetry frames (Index 0..Count-1, same Seq) into one record."""

    seq: int = -1
    count: int = 0
    values: list[tuple[str, float]] = field(default_factory=list)
    incomplete: int = 0

    def feed(self, index: int, count: int, seq: int, key: str, value: float) -> list[tuple[str, float]] | None:
        if index == 0:
            if self.values:
                self.incomplete += 1
            self.seq, self.count, self.values = seq, count, []
        elif seq != self.seq or count != self.count or index != len(self.values):
            if self.values:
                self.incomplete += 1
            self.values = []
            return None
        self.values.append((key, value))
        if len(self.values) == self.count:
            done, self.values = self.values, []
            return done
        return None


class CanCodec(Codec):
    name: ClassVar[str] = "can"

    def __init__(self, ctx: CodecContext, *, node: int | None = None, dbc: Path | None = None) -> None:
        super().__init__(ctx)
        self.node = 1 + ctx.index if node is None else node
        if not 1 <= self.node <= 15:
            raise ValueError(f"CAN node id {self.node} for {ctx.vehicle} must be in 1..15")
        # the (standard) ids this node's two ends take from the bus: the predicates and the bus filters
        self.downlink_ids = frozenset([*(fn | self.node for fn in DOWNLINK_IDS), ID_STOP | BROADCAST_NODE])
        self.uplink_ids = frozenset(fn | self.node for fn in UPLINK_IDS)
        self.db = load_dbc(dbc)
        self._msgs: dict[int, Message] = {m.frame_id: m for m in self.db.messages}
        for base in (*DOWNLINK_IDS, *UPLINK_IDS):
            if base not in self._msgs:
                raise ValueError(f"{self.db} has no frame with base id 0x{base:03X}")
        key_sig = self._msgs[ID_TELEMETRY].get_signal_by_name("Key")
        choices: dict[Any, Any] = dict(key_sig.choices or {})
        self.telemetry_keys: dict[str, int] = {str(name): int(num) for num, name in choices.items() if int(num) != 0}
        self._key_names: dict[int, str] = {v: k for k, v in self.telemetry_keys.items()}
        self._assembler = TelemetryAssembler()
        self._telemetry_seq = 0
        self.clamped = 0
        self.skipped_keys = 0

    # --------------------------------------------------------------------------- frames

    def _encode(self, base: int, values: dict[str, Any], node: int | None = None) -> CanFrame:
        msg = self._msgs[base]
        for sig in msg.signals:
            v = values.get(sig.name, 0)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                lo = sig.minimum if sig.minimum is not None else v
                hi = sig.maximum if sig.maximum is not None else v
                if v != v:  # NaN
                    c: float = lo
                else:
                    c = min(max(v, lo), hi)
                if c != v:
                    self.clamped += 1
                    log.debug("%s: %s.%s = %r clamped to %r", self.ctx.vehicle, msg.name, sig.name, v, c)
                values[sig.name] = c
        # strict=False: every signal was clamped into its range just above, which is all strict checks
        # (13.6 → 5.8 µs a frame here: a real-time tick encodes one per CAN robot)
        data = msg.encode(values, scaling=True, strict=False)
        return CanFrame(base | (self.node if node is None else node), bytes(data))

    def _decode(self, frame: CanFrame) -> dict[str, Any]:
        msg = self._msgs.get(frame.function)
        if msg is None:
            raise DecodeError(f"can: no DBC frame for id 0x{frame.arbitration_id:03X}")
        try:
            decoded = msg.decode(frame.data, decode_choices=False, scaling=True)
            if not isinstance(decoded, dict):
                raise DecodeError(f"can: {msg.name} is a container frame")
            return decoded
        except Exception as exc:  # cantools raises its own DecodeError and assorted ValueErrors
            raise DecodeError(f"can: {msg.name} 0x{frame.arbitration_id:03X}: {exc}") from exc

    def command_frames(self, cmd: LinkCommand) -> list[CanFrame]:
        seq = cmd.seq & 0xFF
        if isinstance(cmd, ArmCommand):
            return [self._encode(ID_ARM, {"Armed": int(cmd.armed), "Seq": seq})]
        if isinstance(cmd, StopCommand):
            return [self._encode(ID_STOP, {"Reason": STOP_REASONS.index(cmd.reason), "Seq": seq})]
        if isinstance(cmd, WheelSpeedCommand):
            return [self._encode(ID_WHEEL, {"RightRadps": cmd.right_radps, "LeftRadps": cmd.left_radps, "Seq": seq})]
        values = {f"Pwm{i}": p for i, p in enumerate(cmd.pwm)}
        return [self._encode(ID_PWM, values)]

    def gs_heartbeat_frame(self, seq: int) -> CanFrame:
        return self._encode(ID_GS_HEARTBEAT, {"Seq": seq & 0xFF})

    def broadcast_stop_frame(self, reason: StopReason, seq: int = 0) -> CanFrame:
        return self._encode(ID_STOP, {"Reason": STOP_REASONS.index(reason), "Seq": seq & 0xFF}, node=BROADCAST_NODE)

    def report_frames(self, msg: LinkReport) -> list[CanFrame]:
        if isinstance(msg, ArmAck):
            return [
                self._encode(
                    ID_ARM_ACK, {"Armed": int(msg.armed), "Accepted": int(msg.accepted), "Seq": msg.seq & 0xFF}
                )
            ]
        if isinstance(msg, StopAck):
            return [self._encode(ID_STOP_ACK, {"Reason": STOP_REASONS.index(msg.reason), "Seq": msg.seq & 0xFF})]
        if isinstance(msg, FaultReport):
            n = len(msg.gamma)
            if not 1 <= n <= 4:
                raise ValueError(f"{self.ctx.vehicle}: FTCC_FaultReport holds 1..4 actuators, not {n}")
            values: dict[str, Any] = {f"Gamma{i}": (msg.gamma[i] if i < n else 0.0) for i in range(4)}
            values.update(Count=n, Seq=msg.seq & 0xFFF)
            return [self._encode(ID_FAULT, values)]
        if isinstance(msg, Heartbeat):
            return [self._encode(ID_HEARTBEAT, {"Seq": msg.seq & 0xFF, "State": 1})]
        known = []
        for key, value in msg.values:
            num = self.telemetry_keys.get(key)
            if num is None:
                self.skipped_keys += 1
                log.debug("%s: telemetry key %r has no FTCC_Telemetry Key code; skipped", self.ctx.vehicle, key)
                continue
            known.append((num, value))
        known = known[:15]
        seq = self._telemetry_seq = (self._telemetry_seq + 1) & 0xFF
        return [
            self._encode(ID_TELEMETRY, {"Index": i, "Count": len(known), "Key": num, "Value": value, "Seq": seq})
            for i, (num, value) in enumerate(known)
        ]

    def command_from_frame(self, frame: CanFrame, t_s: float) -> LinkCommand | None:
        """The command in a downlink frame for this node (None for a ground heartbeat)."""
        vals = self._decode(frame)
        v = self.ctx.vehicle
        fn = frame.function
        if fn == ID_STOP:
            r = int(vals["Reason"])
            if not 0 <= r < len(STOP_REASONS):
                raise DecodeError(f"can: FTCC_Stop reason {r} is not defined")
            return StopCommand(v, t_s, STOP_REASONS[r], int(vals["Seq"]))
        if fn == ID_ARM:
            return ArmCommand(v, t_s, int(vals["Armed"]) == 1, int(vals["Seq"]))
        if fn == ID_WHEEL:
            return WheelSpeedCommand(v, t_s, float(vals["RightRadps"]), float(vals["LeftRadps"]), int(vals["Seq"]))
        if fn == ID_PWM:
            p = tuple(float(vals[f"Pwm{i}"]) for i in range(4))
            return MotorPwmCommand(v, t_s, (p[0], p[1], p[2], p[3]))
        if fn == ID_GS_HEARTBEAT:
            return None
        raise DecodeError(f"can: 0x{frame.arbitration_id:03X} is not a downlink frame")

    def report_from_frame(self, frame: CanFrame, t_s: float) -> LinkReport | None:
        """The report in an uplink frame of this node (None while a telemetry record is incomplete)."""
        vals = self._decode(frame)
        v = self.ctx.vehicle
        fn = frame.function
        if fn == ID_ARM_ACK:
            return ArmAck(v, t_s, int(vals["Armed"]) == 1, int(vals["Accepted"]) == 1, int(vals["Seq"]))
        if fn == ID_STOP_ACK:
            r = int(vals["Reason"])
            if not 0 <= r < len(STOP_REASONS):
                raise DecodeError(f"can: FTCC_StopAck reason {r} is not 0..{len(STOP_REASONS) - 1}")
            return StopAck(v, t_s, STOP_REASONS[r], int(vals["Seq"]))
        if fn == ID_FAULT:
            n = int(vals["Count"])
            if not 1 <= n <= 4:
                raise DecodeError(f"can: FTCC_FaultReport count {n} is not 1..4")
            return FaultReport(v, t_s, tuple(float(vals[f"Gamma{i}"]) for i in range(n)), int(vals["Seq"]))
        if fn == ID_HEARTBEAT:
            return Heartbeat(v, t_s, int(vals["Seq"]))
        if fn == ID_TELEMETRY:
            idx, cnt, key = int(vals["Index"]), int(vals["Count"]), int(vals["Key"])
            if not 0 <= idx < cnt:
                raise DecodeError(f"can: FTCC_Telemetry index {idx} of {cnt}")
            name = self._key_names.get(key, f"key{key}")
            done = self._assembler.feed(idx, cnt, int(vals["Seq"]), name, float(vals["Value"]))
            return None if done is None else Telemetry(v, t_s, tuple(done))
        raise DecodeError(f"can: 0x{frame.arbitration_id:03X} is not an uplink frame")

    def is_downlink_for_me(self, frame: CanFrame) -> bool:
        return not frame.is_extended_id and frame.arbitration_id in self.downlink_ids

    def is_uplink_from_me(self, frame: CanFrame) -> bool:
        return not frame.is_extended_id and frame.arbitration_id in self.uplink_ids

    # --------------------------------------------------------------------------- Codec (bytes)

    def encode_command(self, cmd: LinkCommand) -> bytes:
        return pack_frames(cmd.t_s, self.command_frames(cmd))

    def decode_command(self, data: bytes) -> LinkCommand:
        t_s, frames = unpack_frames(data)
        cmds = []
        for f in frames:
            if not self.is_downlink_for_me(f):
                raise DecodeError(f"can: frame 0x{f.arbitration_id:03X} is not a command for node {self.node}")
            c = self.command_from_frame(f, t_s)
            if c is not None:
                cmds.append(c)
        if len(cmds) != 1:
            raise DecodeError(f"can: {len(cmds)} commands in the record, expected 1")
        return cmds[0]

    def encode_report(self, msg: LinkReport) -> bytes:
        return pack_frames(msg.t_s, self.report_frames(msg))

    def decode_report(self, data: bytes) -> LinkReport:
        t_s, frames = unpack_frames(data)
        out = []
        for f in frames:
            if not self.is_uplink_from_me(f):
                raise DecodeError(f"can: frame 0x{f.arbitration_id:03X} is not a report of node {self.node}")
            r = self.report_from_frame(f, t_s)
            if r is not None:
                out.append(r)
        if len(out) != 1:
            raise DecodeError(f"can: {len(out)} reports in the record, expected 1")
        return out[0]
