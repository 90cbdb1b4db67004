"""A NatNet server emulator on 127.0.0.1: simulated poses as real NatNet datagrams.

Two parts:

* :class:`NatNetEncoder` — builds NAT_FRAMEOFDATA, NAT_MODELDEF, NAT_SERVERINFO, NAT_RESPONSE, … for
  bitstream 2.5 → 4.2. It is written **independently of** :mod:`drivers.natnet.decoder` (no shared
  tables, structs or layout flags; its own scene types; sections written with back-patched sizes) so
  that decoding its output is a real test. It is cross-checked against the real captures in
  ``shared/data/natnet`` (re-encoding a decoded real frame gives the captured bytes).
* :class:`NatNetServerEmulator` — answers NAT_CONNECT (with NAT_SERVERINFO), NAT_REQUEST_MODELDEF,
  NAT_REQUEST (FrameRate, Bitstream, …), echo requests and keep-alives, and streams frames at a fixed
  rate by multicast or unicast.

Network safety: the emulator binds and sends only on 127.0.0.1. Multicast goes out with
``IP_MULTICAST_IF`` = 127.0.0.1 and TTL 0 (never leaves the host); unicast frames go only to clients
whose address is 127.0.0.1. Any other host is refused at construction.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import math
import select
import socket
import struct
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Final, Literal

from ground_station.clock import Clock, MonotonicClock

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

LOOPBACK: Final = "127.0.0.1"
DEFAULT_GROUP: Final = "239.255.42.99"

# Message ids, spelled out here on purpose (not imported from the decoder).
MSG_CONNECT, MSG_SERVERINFO, MSG_REQUEST, MSG_RESPONSE = 0, 1, 2, 3
MSG_REQUEST_MODELDEF, MSG_MODELDEF, MSG_REQUEST_FRAME, MSG_FRAME = 4, 5, 6, 7
MSG_MESSAGESTRING, MSG_DISCONNECT, MSG_KEEPALIVE = 8, 9, 10
MSG_ECHO_REQUEST, MSG_ECHO_RESPONSE, MSG_DISCOVERY, MSG_UNRECOGNIZED = 12, 13, 14, 100


def _version_tuple(version: str | tuple[int, ...]) -> tuple[int, int]:
    if isinstance(version, str):
        bits = version.split(".")
        return int(bits[0]), int(bits[1]) if len(bits) > 1 else 0
    return int(version[0]), int(version[1]) if len(version) > 1 else 0


# ============================================================================ scene (encoder input)


@dataclass(frozen=True, slots=True)
class EncRigidBody:
    """A rigid body to encode. ``markers`` (position, id, size) are written only before NatNet 3.0."""

    id: int
    pos: Vec3
    quat: Quat
    mean_error: float = 0.0
    valid: bool = True
    markers: tuple[tuple[Vec3, int, float], ...] = ()
    params: int | None = None  # explicit params word, overrides ``valid``


@dataclass(frozen=True, slots=True)
class EncLabeledMarker:
    model_id: int
    marker_id: int
    pos: Vec3
    size: float
    params: int = 0
    residual: float = 0.0


@dataclass(frozen=True, slots=True)
class EncAsset:
    id: int
    bodies: tuple[EncRigidBody, ...] = ()
    markers: tuple[tuple[int, Vec3, float, int, float], ...] = ()  # id, pos, size, params, residual


@dataclass(frozen=True, slots=True)
class SceneFrame:
    """Everything one NAT_FRAMEOFDATA can carry, as the encoder sees it."""

    frame_number: int
    rigid_bodies: tuple[EncRigidBody, ...] = ()
    marker_sets: tuple[tuple[str, tuple[Vec3, ...]], ...] = ()
    other_markers: tuple[Vec3, ...] = ()
    skeletons: tuple[tuple[int, tuple[EncRigidBody, ...]], ...] = ()
    assets: tuple[EncAsset, ...] = ()
    labeled_markers: tuple[EncLabeledMarker, ...] = ()
    force_plates: tuple[tuple[int, tuple[tuple[float, ...], ...]], ...] = ()
    devices: tuple[tuple[int, tuple[tuple[float, ...], ...]], ...] = ()
    legacy_latency: float = 0.0
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp: float = 0.0
    mid_exposure_ticks: int = 0
    data_received_ticks: int = 0
    transmit_ticks: int = 0
    precision_timestamp: tuple[int, int] | None = None  # 4.1+: (seconds, fraction)
    recording: bool = False
    models_changed: bool = False
    extra_params: int = 0  # other frame-param bits


@dataclass(frozen=True, slots=True)
class EncRigidBodyDef:
    name: str
    id: int
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)
    rotation_offset: Quat = (0.0, 0.0, 0.0, 1.0)  # written from 4.2 on
    marker_positions: tuple[Vec3, ...] = ()
    marker_labels: tuple[int, ...] | None = None  # default: zeros
    marker_names: tuple[str, ...] | None = None  # 4.0+; default: Marker1..n


@dataclass(frozen=True, slots=True)
class EncMarkerSetDef:
    name: str
    marker_names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class EncSkeletonDef:
    name: str
    id: int
    bones: tuple[EncRigidBodyDef, ...]


@dataclass(frozen=True, slots=True)
class EncForcePlateDef:
    id: int
    serial: str
    width: float = 0.6
    length: float = 0.4
    origin: Vec3 = (0.0, 0.0, 0.0)
    calibration: tuple[float, ...] = tuple(0.0 for _ in range(144))
    corners: tuple[Vec3, ...] = ((0.0, 0.0, 0.0),) * 4
    plate_type: int = 1
    channel_data_type: int = 0
    channels: tuple[str, ...] = ("Fz",)


@dataclass(frozen=True, slots=True)
class EncDeviceDef:
    id: int
    name: str
    serial: str
    device_type: int = 0
    channel_data_type: int = 0
    channels: tuple[str, ...] = ("ch0",)


@dataclass(frozen=True, slots=True)
class EncCameraDef:
    name: str
    pos: Vec3
    quat: Quat


@dataclass(frozen=True, slots=True)
class EncAssetDef:
    name: str
    asset_type: int
    id: int
    bodies: tuple[EncRigidBodyDef, ...] = ()
    markers: tuple[tuple[str, int, Vec3, float, int], ...] = ()  # name, id, pos, size, params


EncDescription = (
    EncMarkerSetDef | EncRigidBodyDef | EncSkeletonDef | EncForcePlateDef | EncDeviceDef | EncCameraDef | EncAssetDef
)


# ============================================================================ encoder


class _Buf:
    """Little-endian byte builder with back-patched int32 size slots."""

    def __init__(self) -> None:
        self.b = bytearray()

    def i32(self, v: int) -> None:
        self.b += struct.pack("<i", v)

    def u32(self, v: int) -> None:
        self.b += struct.pack("<I", v)

    def i16(self, v: int) -> None:
        self.b += struct.pack("<h", v)

    def u16(self, v: int) -> None:
        self.b += struct.pack("<H", v)

    def u64(self, v: int) -> None:
        self.b += struct.pack("<Q", v)

    def f32(self, *vs: float) -> None:
        for v in vs:
            self.b += struct.pack("<f", v)

    def f64(self, v: float) -> None:
        self.b += struct.pack("<d", v)

    def cstr(self, s: str) -> None:
        self.b += s.encode("utf-8") + b"\x00"

    def raw(self, data: bytes) -> None:
        self.b += data

    def size_slot(self) -> int:
        """Reserve an int32 to be filled by :meth:`close_slot` with the bytes written after it."""
        self.b += b"\x00\x00\x00\x00"
        return len(self.b)

    def close_slot(self, mark: int) -> None:
        self.b[mark - 4 : mark] = struct.pack("<i", len(self.b) - mark)


class NatNetEncoder:
    """Encodes NatNet server → client messages for one bitstream version (2.5 … 4.2)."""

    def __init__(self, version: str | tuple[int, ...] = "3.1") -> None:
        self.v = _version_tuple(version)
        if not (2, 5) <= self.v <= (4, 2):
            raise ValueError(f"NatNetEncoder: version {version} outside 2.5 … 4.2")

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _packet(msg_id: int, payload: bytes | bytearray) -> bytes:
        if len(payload) > 0xFFFF:
            raise ValueError(f"payload of {len(payload)} bytes does not fit a NatNet datagram")
        return struct.pack("<HH", msg_id, len(payload)) + bytes(payload)

    def _sections_sized(self) -> bool:
        return self.v >= (4, 1)

    def _open_section(self, w: _Buf, count: int) -> int | None:
        w.i32(count)
        return w.size_slot() if self._sections_sized() else None

    @staticmethod
    def _close_section(w: _Buf, mark: int | None) -> None:
        if mark is not None:
            w.close_slot(mark)

    def _rigid_body(self, w: _Buf, rb: EncRigidBody) -> None:
        w.i32(rb.id)
        w.f32(*rb.pos)
        w.f32(*rb.quat)
        if self.v < (3, 0):
            w.i32(len(rb.markers))
            for pos, _mid, _size in rb.markers:
                w.f32(*pos)
            for _pos, mid, _size in rb.markers:
                w.i32(mid)
            for _pos, _mid, size in rb.markers:
                w.f32(size)
        w.f32(rb.mean_error)
        if self.v >= (2, 6):
            w.i16(rb.params if rb.params is not None else (1 if rb.valid else 0))

    # ------------------------------------------------------------------ frames
    def frame(self, f: SceneFrame) -> bytes:
        w = _Buf()
        w.i32(f.frame_number)

        mark = self._open_section(w, len(f.marker_sets))
        for name, points in f.marker_sets:
            w.cstr(name)
            w.i32(len(points))
            for p in points:
                w.f32(*p)
        self._close_section(w, mark)

        mark = self._open_section(w, len(f.other_markers))
        for p in f.other_markers:
            w.f32(*p)
        self._close_section(w, mark)

        mark = self._open_section(w, len(f.rigid_bodies))
        for rb in f.rigid_bodies:
            self._rigid_body(w, rb)
        self._close_section(w, mark)

        if self.v >= (2, 1):
            mark = self._open_section(w, len(f.skeletons))
            for sk_id, bones in f.skeletons:
                w.i32(sk_id)
                w.i32(len(bones))
                for bone in bones:
                    self._rigid_body(w, bone)
            self._close_section(w, mark)

        if self.v >= (4, 1):
            mark = self._open_section(w, len(f.assets))
            for asset in f.assets:
                w.i32(asset.id)
                w.i32(len(asset.bodies))
                for rb in asset.bodies:
                    w.i32(rb.id)
                    w.f32(*rb.pos)
                    w.f32(*rb.quat)
                    w.f32(rb.mean_error)
                    w.i16(rb.params if rb.params is not None else (1 if rb.valid else 0))
                w.i32(len(asset.markers))
                for mk_id, pos, size, params, residual in asset.markers:
                    w.i32(mk_id)
                    w.f32(*pos)
                    w.f32(size)
                    w.i16(params)
                    w.f32(residual)
            self._close_section(w, mark)

        if self.v >= (2, 3):
            mark = self._open_section(w, len(f.labeled_markers))
            for lm in f.labeled_markers:
                w.i32((lm.model_id << 16) | lm.marker_id)
                w.f32(*lm.pos)
                w.f32(lm.size)
                if self.v >= (2, 6):
                    w.i16(lm.params)
                if self.v >= (3, 0):
                    w.f32(lm.residual)
            self._close_section(w, mark)

        for since, items in (((2, 9), f.force_plates), ((2, 11), f.devices)):
            if self.v < since:
                continue
            mark = self._open_section(w, len(items))
            for item_id, channels in items:
                w.i32(item_id)
                w.i32(len(channels))
                for samples in channels:
                    w.i32(len(samples))
                    w.f32(*samples)
            self._close_section(w, mark)

        if self.v < (3, 0):
            w.f32(f.legacy_latency)
        w.u32(f.timecode)
        w.u32(f.timecode_subframe)
        if self.v >= (2, 7):
            w.f64(f.timestamp)
        elif self.v >= (2, 6):
            w.f32(f.timestamp)
        if self.v >= (3, 0):
            w.u64(f.mid_exposure_ticks)
            w.u64(f.data_received_ticks)
            w.u64(f.transmit_ticks)
        if self.v >= (4, 1) and f.precision_timestamp is not None:
            w.u32(f.precision_timestamp[0])
            w.u32(f.precision_timestamp[1])
        if self.v >= (2, 6):
            params = f.extra_params
            if f.recording:
                params |= 0x01
            if f.models_changed:
                params |= 0x02
            w.i16(params)
        w.i32(0)  # end of data
        return self._packet(MSG_FRAME, w.b)

    # ------------------------------------------------------------------ model definitions
    def _rb_def(self, w: _Buf, d: EncRigidBodyDef) -> None:
        w.cstr(d.name)
        w.i32(d.id)
        w.i32(d.parent_id)
        w.f32(*d.offset)
        if self.v >= (4, 2):
            w.f32(*d.rotation_offset)
        if self.v >= (3, 0):
            n = len(d.marker_positions)
            w.i32(n)
            for p in d.marker_positions:
                w.f32(*p)
            labels = d.marker_labels if d.marker_labels is not None else (0,) * n
            for lab in labels:
                w.i32(lab)
            if self.v >= (4, 0):
                names = d.marker_names if d.marker_names is not None else tuple(f"Marker{i + 1}" for i in range(n))
                for name in names:
                    w.cstr(name)

    def modeldef(self, descriptions: Sequence[EncDescription]) -> bytes:
        w = _Buf()
        w.i32(len(descriptions))
        for d in descriptions:
            kind = {
                EncMarkerSetDef: 0,
                EncRigidBodyDef: 1,
                EncSkeletonDef: 2,
                EncForcePlateDef: 3,
                EncDeviceDef: 4,
                EncCameraDef: 5,
                EncAssetDef: 6,
            }[type(d)]
            w.i32(kind)
            mark = w.size_slot() if self.v >= (4, 1) else None
            if isinstance(d, EncMarkerSetDef):
                w.cstr(d.name)
                w.i32(len(d.marker_names))
                for name in d.marker_names:
                    w.cstr(name)
            elif isinstance(d, EncRigidBodyDef):
                self._rb_def(w, d)
            elif isinstance(d, EncSkeletonDef):
                w.cstr(d.name)
                w.i32(d.id)
                w.i32(len(d.bones))
                for bone in d.bones:
                    self._rb_def(w, bone)
            elif isinstance(d, EncForcePlateDef):
                w.i32(d.id)
                w.cstr(d.serial)
                w.f32(d.width, d.length)
                w.f32(*d.origin)
                w.f32(*d.calibration)
                for c in d.corners:
                    w.f32(*c)
                w.i32(d.plate_type)
                w.i32(d.channel_data_type)
                w.i32(len(d.channels))
                for name in d.channels:
                    w.cstr(name)
            elif isinstance(d, EncDeviceDef):
                w.i32(d.id)
                w.cstr(d.name)
                w.cstr(d.serial)
                w.i32(d.device_type)
                w.i32(d.channel_data_type)
                w.i32(len(d.channels))
                for name in d.channels:
                    w.cstr(name)
            elif isinstance(d, EncCameraDef):
                w.cstr(d.name)
                w.f32(*d.pos)
                w.f32(*d.quat)
            else:
                w.cstr(d.name)
                w.i32(d.asset_type)
                w.i32(d.id)
                w.i32(len(d.bodies))
                for body in d.bodies:
                    self._rb_def(w, body)
                w.i32(len(d.markers))
                for name, mk_id, pos, size, params in d.markers:
                    w.cstr(name)
                    w.i32(mk_id)
                    w.f32(*pos)
                    w.f32(size)
                    w.i16(params)
            if mark is not None:
                w.close_slot(mark)
        return self._packet(MSG_MODELDEF, w.b)

    # ------------------------------------------------------------------ other server messages
    @staticmethod
    def sender_block(name: str, app_version: tuple[int, int, int, int], natnet: tuple[int, int, int, int]) -> bytes:
        raw = name.encode("utf-8")[:255]
        return raw + b"\x00" * (256 - len(raw)) + bytes(app_version) + bytes(natnet)

    def server_info(
        self,
        app_name: str = "Motive",
        app_version: tuple[int, int, int, int] = (3, 1, 0, 0),
        clock_hz: int = 10_000_000,
        data_port: int = 1511,
        multicast: bool = True,
        group: str = DEFAULT_GROUP,
    ) -> bytes:
        natnet = (self.v[0], self.v[1], 0, 0)
        payload = self.sender_block(app_name, app_version, natnet)
        if self.v >= (3, 0):
            payload += struct.pack("<QHB", clock_hz, data_port, 1 if multicast else 0)
            payload += ipaddress.IPv4Address(group).packed
        return self._packet(MSG_SERVERINFO, payload)

    def response_int(self, value: int) -> bytes:
        return self._packet(MSG_RESPONSE, struct.pack("<i", value))

    def response_float(self, value: float) -> bytes:
        return self._packet(MSG_RESPONSE, struct.pack("<f", value))

    def response_text(self, text: str) -> bytes:
        return self._packet(MSG_RESPONSE, text.encode("utf-8") + b"\x00")

    def message_string(self, text: str) -> bytes:
        return self._packet(MSG_MESSAGESTRING, text.encode("utf-8") + b"\x00")

    def echo_response(self, client_ts: int, server_ticks: int) -> bytes:
        return self._packet(MSG_ECHO_RESPONSE, struct.pack("<QQ", client_ts, server_ticks))

    def unrecognized(self, app_name: str = "Motive") -> bytes:
        natnet = (self.v[0], self.v[1], 0, 0)
        return self._packet(MSG_UNRECOGNIZED, self.sender_block(app_name, (0, 0, 0, 0), natnet))


# ============================================================================ frame conversion (Y-up)


def _qmul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


_H = math.sqrt(0.5)
# Rotation taking world (z-up) coordinates to Motive's Y-up coordinates: -90° about x.
_WORLD_TO_YUP: Final[Quat] = (-_H, 0.0, 0.0, _H)
_WORLD_TO_YUP_INV: Final[Quat] = (_H, 0.0, 0.0, _H)


def world_to_yup(pos: Vec3, quat: Quat) -> tuple[Vec3, Quat]:
    """Express a z-up world pose the way Motive streams it with Y up (same physical pose)."""
    x, y, z = pos
    q = _qmul(_qmul(_WORLD_TO_YUP, quat), _WORLD_TO_YUP_INV)
    return (x, z, -y), q


# ============================================================================ emulator


@dataclass(frozen=True, slots=True)
class ServedBody:
    """A rigid body the emulator streams, in the ground station's world frame (z up)."""

    id: int
    name: str
    pos_m: Vec3
    quat_xyzw: Quat = (0.0, 0.0, 0.0, 1.0)
    mean_error_m: float = 0.0002
    tracking_valid: bool = True
    marker_offsets_m: tuple[Vec3, ...] = ((0.05, 0.0, 0.0), (-0.05, 0.0, 0.0), (0.0, 0.05, 0.01))


BodiesProvider = Callable[[float], Sequence[ServedBody]]
"""Called once per frame with the emulator's time in seconds; returns the bodies to stream."""


@dataclass(slots=True)
class EmulatorStats:
    connects: int = 0
    modeldef_requests: int = 0
    keepalives: int = 0
    requests: list[str] = field(default_factory=list)
    echo_requests: int = 0
    frames_sent: int = 0
    datagrams_in: int = 0
    refused: int = 0  # datagrams from non-loopback senders (ignored)


class NatNetServerEmulator:
    """Serves :class:`ServedBody` poses as NatNet ``version`` on 127.0.0.1.

    ``command_port=0`` picks a free port (read :attr:`command_port` after :meth:`start`). In multicast
    mode frames go to ``group:data_port`` on the loopback interface only; in unicast mode they go from
    the command socket to every client that sent NAT_CONNECT (and keeps sending keep-alives).
    """

    def __init__(
        self,
        version: str = "3.1",
        bodies: BodiesProvider | None = None,
        host: str = LOOPBACK,
        command_port: int = 0,
        data_port: int = 1511,
        multicast: bool = True,
        group: str = DEFAULT_GROUP,
        rate_hz: float = 120.0,
        clock_hz: int = 10_000_000,
        latency_s: float = 0.004,
        up_axis: Literal["z", "y"] = "z",
        precision_timestamps: bool = True,
        client_timeout_s: float = 10.0,
        models_changed_frames: int = 3,
        clock: Clock | None = None,
        app_name: str = "Motive",
    ) -> None:
        if host != LOOPBACK:
            raise ValueError(f"NatNetServerEmulator serves on {LOOPBACK} only (got {host!r})")
        if multicast and not ipaddress.IPv4Address(group).is_multicast:
            raise ValueError(f"{group!r} is not a multicast group")
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self.version = version
        self.encoder = NatNetEncoder(version)  # the streamed bitstream ("Bitstream,M.m" can change it)
        self._native = NatNetEncoder(version)  # the server's own NatNet version, for server info
        self._bodies = bodies or (lambda t: ())
        self.host = host
        self._command_port_req = command_port
        self.data_port = data_port
        self.multicast = multicast
        self.group = group
        self.rate_hz = rate_hz
        self.clock_hz = clock_hz
        self.latency_s = latency_s
        self.up_axis = up_axis
        self.precision_timestamps = precision_timestamps
        self.client_timeout_s = client_timeout_s
        self.models_changed_frames = models_changed_frames
        self.clock: Clock = clock or MonotonicClock()
        self.app_name = app_name
        self.stats = EmulatorStats()
        self.frame_number = 1000
        self._clients: dict[tuple[str, int], float] = {}
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._served_models: tuple[tuple[int, str], ...] | None = None
        self._changed_left = 0
        self._inject: list[bytes] = []
        self._paused = False
        self._history: dict[int, tuple[float, tuple[ServedBody, ...]]] = {}

    # ------------------------------------------------------------------ lifetime
    @property
    def command_port(self) -> int:
        if self._cmd is None:
            return self._command_port_req
        port: int = self._cmd.getsockname()[1]
        return port

    def start(self) -> NatNetServerEmulator:
        if self._thread is not None:
            return self
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            cmd.bind((self.host, self._command_port_req))
            if self.multicast:
                data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                try:
                    data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK))
                    data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
                    data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                    data.bind((LOOPBACK, 0))
                except OSError:
                    data.close()
                    raise
                self._data = data
        except OSError:
            cmd.close()
            raise
        self._cmd = cmd
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet-emulator", daemon=True)
        self._thread.start()
        log.info(
            "NatNet emulator %s on %s:%d (%s)",
            self.version,
            self.host,
            self.command_port,
            f"multicast {self.group}:{self.data_port} on loopback" if self.multicast else "unicast",
        )
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()
        self._cmd = self._data = None

    def __enter__(self) -> NatNetServerEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ test hooks
    def inject(self, datagram: bytes) -> None:
        """Send ``datagram`` as-is on the frame path before the next frame (e.g. a malformed one)."""
        with self._lock:
            self._inject.append(bytes(datagram))

    def mark_models_changed(self) -> None:
        """Set the "tracked models changed" bit on the next frames."""
        with self._lock:
            self._changed_left = max(1, self.models_changed_frames)

    def pause(self, paused: bool = True) -> None:
        """Stop (or resume) streaming frames; commands are still answered."""
        self._paused = paused

    def served(self, frame_number: int) -> tuple[float, tuple[ServedBody, ...]] | None:
        """(clock time it was sent, bodies) of a recently streamed frame, for tests."""
        with self._lock:
            return self._history.get(frame_number)

    @property
    def clients(self) -> list[tuple[str, int]]:
        with self._lock:
            return list(self._clients)

    # ------------------------------------------------------------------ model
    def descriptions(self, bodies: Sequence[ServedBody]) -> list[EncDescription]:
        out: list[EncDescription] = []
        for b in bodies:
            out.append(
                EncRigidBodyDef(
                    name=b.name,
                    id=b.id,
                    marker_positions=b.marker_offsets_m,
                    marker_names=tuple(f"{b.name}_{i + 1}" for i in range(len(b.marker_offsets_m))),
                )
            )
            out.append(EncMarkerSetDef(b.name, tuple(f"Marker{i + 1}" for i in range(len(b.marker_offsets_m)))))
        out.append(
            EncMarkerSetDef("all", tuple(f"{b.name}_{i + 1}" for b in bodies for i in range(len(b.marker_offsets_m))))
        )
        return out

    def _scene(self, t: float, bodies: Sequence[ServedBody]) -> SceneFrame:
        rbs = []
        for b in bodies:
            pos, quat = (b.pos_m, b.quat_xyzw) if self.up_axis == "z" else world_to_yup(b.pos_m, b.quat_xyzw)
            rbs.append(EncRigidBody(b.id, pos, quat, b.mean_error_m, b.tracking_valid))
        ticks = int(t * self.clock_hz)
        changed = False
        with self._lock:
            key = tuple((b.id, b.name) for b in bodies)
            if self._served_models is not None and key != self._served_models:
                self._changed_left = max(self._changed_left, self.models_changed_frames)
            self._served_models = key
            if self._changed_left > 0:
                changed = True
                self._changed_left -= 1
        precision = None
        if self.precision_timestamps and self.encoder.v >= (4, 1):
            precision = (int(t), int((t % 1.0) * 2**32) & 0xFFFFFFFF)
        return SceneFrame(
            frame_number=self.frame_number,
            rigid_bodies=tuple(rbs),
            timestamp=t,
            legacy_latency=t,
            mid_exposure_ticks=max(0, ticks - int(self.latency_s * self.clock_hz)),
            data_received_ticks=max(0, ticks - int(0.2 * self.latency_s * self.clock_hz)),
            transmit_ticks=ticks,
            precision_timestamp=precision,
            models_changed=changed,
        )

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        cmd = self._cmd
        assert cmd is not None
        period = 1.0 / self.rate_hz
        next_t = self.clock.now()
        while not self._stop.is_set():
            timeout = max(0.0, min(next_t - self.clock.now(), 0.05))
            try:
                readable, _, _ = select.select([cmd], [], [], timeout)
            except (OSError, ValueError):
                break
            if readable:
                try:
                    data, addr = cmd.recvfrom(65536)
                except OSError:
                    continue
                try:
                    self._handle(data, addr)
                except Exception:  # a bad request or provider must not stop the server
                    log.exception("NatNet emulator: error handling a datagram from %s:%d", *addr[:2])
                continue
            now = self.clock.now()
            if now >= next_t:
                try:
                    self._send_frame(now)
                except Exception:
                    log.exception("NatNet emulator: error sending a frame")
                next_t += period
                if next_t < now - period:  # fell behind (e.g. a paused debugger): resynchronise
                    next_t = now + period

    def _send(self, datagram: bytes, addr: tuple[str, int]) -> None:
        if addr[0] != LOOPBACK:  # network safety: only loopback peers
            self.stats.refused += 1
            return
        cmd = self._cmd
        if cmd is None:
            return
        with contextlib.suppress(OSError):
            cmd.sendto(datagram, addr)

    def _send_frame(self, now: float) -> None:
        with self._lock:
            injected, self._inject = self._inject, []
            for addr, seen in list(self._clients.items()):
                if now - seen > self.client_timeout_s:
                    del self._clients[addr]
            clients = list(self._clients)
        datagrams = list(injected)
        if not self._paused:
            try:
                bodies = list(self._bodies(now))
            except Exception:  # a faulty provider must not kill the server thread
                log.exception("NatNet emulator: bodies provider failed")
                bodies = []
            datagrams.append(self.encoder.frame(self._scene(now, bodies)))
            with self._lock:
                self._history[self.frame_number] = (now, tuple(bodies))
                if len(self._history) > 4096:
                    del self._history[next(iter(self._history))]
            self.frame_number += 1
            self.stats.frames_sent += 1
        for dg in datagrams:
            if self.multicast:
                if self._data is not None:
                    with contextlib.suppress(OSError):
                        self._data.sendto(dg, (self.group, self.data_port))
            else:
                for addr in clients:
                    self._send(dg, addr)

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        self.stats.datagrams_in += 1
        if addr[0] != LOOPBACK:
            self.stats.refused += 1
            return
        if len(data) < 4:
            return
        msg_id, size = struct.unpack("<HH", data[:4])
        payload = data[4 : 4 + size]
        enc = self.encoder
        now = self.clock.now()
        if msg_id in (MSG_CONNECT, MSG_DISCOVERY):
            if msg_id == MSG_CONNECT:
                self.stats.connects += 1
                with self._lock:
                    self._clients[addr] = now
            self._send(
                self._native.server_info(
                    self.app_name,
                    (3, 1, 0, 0),
                    self.clock_hz,
                    self.data_port,
                    self.multicast,
                    self.group,
                ),
                addr,
            )
        elif msg_id == MSG_KEEPALIVE:
            self.stats.keepalives += 1
            with self._lock:
                if addr in self._clients:
                    self._clients[addr] = now
        elif msg_id == MSG_DISCONNECT:
            with self._lock:
                self._clients.pop(addr, None)
        elif msg_id == MSG_REQUEST_MODELDEF:
            self.stats.modeldef_requests += 1
            try:
                bodies = list(self._bodies(now))
            except Exception:
                log.exception("NatNet emulator: bodies provider failed")
                bodies = []
            self._send(enc.modeldef(self.descriptions(bodies)), addr)
        elif msg_id == MSG_REQUEST:
            command = payload.split(b"\x00", 1)[0].decode("utf-8", "replace")
            self.stats.requests.append(command)
            self._send(self._answer(command), addr)
        elif msg_id == MSG_ECHO_REQUEST and len(payload) >= 8:
            self.stats.echo_requests += 1
            (client_ts,) = struct.unpack("<Q", payload[:8])
            self._send(enc.echo_response(client_ts, int(now * self.clock_hz)), addr)
        elif msg_id == MSG_REQUEST_FRAME:
            self._send(enc.frame(self._scene(now, list(self._bodies(now)))), addr)

    def _answer(self, command: str) -> bytes:
        enc = self.encoder
        name, _, arg = command.partition(",")
        if name == "FrameRate":
            return enc.response_float(self.rate_hz)
        if name == "AnalogSamplesPerMocapFrame":
            return enc.response_int(0)
        if name == "Bitstream" and not arg:
            return enc.response_text(f"Bitstream,{enc.v[0]}.{enc.v[1]}.0.0")
        if name == "Bitstream":
            try:
                new = NatNetEncoder(arg)
            except (ValueError, IndexError):
                return enc.response_int(1)
            if self.multicast or enc.v < (3, 0):
                return enc.response_int(1)  # Motive: unicast only
            self.encoder = new
            self.version = arg
            return new.response_int(0)
        if name in ("TimelinePlay", "TimelineStop", "LiveMode", "EditMode"):
            return enc.response_int(0)
        return enc.unrecognized(self.app_name)


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (UDP by default; TCP with ``SOCK_STREAM``), for
    tests and benchmarks."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((LOOPBACK, 0))
        port: int = s.getsockname()[1]
        return port


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (for tests)."""
    return free_port(socket.SOCK_DGRAM)
