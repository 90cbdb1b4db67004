"""Zenoh transport: ``zenoh://HOST:PORT?mode=peer|client|router&prefix=ftcc&connect=...&listen=...``.

Key expressions, per vehicle (``<prefix>`` defaults to ``ftcc``)::

    <prefix>/<vehicle>/cmd        ground → vehicle   commands (wire v1)
    <prefix>/<vehicle>/pose       ground → vehicle   mocap pose of the vehicle (pose v1, see below)
    <prefix>/<vehicle>/fault      vehicle → ground   FaultReport (wire v1)
    <prefix>/<vehicle>/telemetry  vehicle → ground   Telemetry (wire v1)
    <prefix>/<vehicle>/heartbeat  vehicle → ground   Heartbeat (wire v1)
    <prefix>/<vehicle>/armed      vehicle → ground   ArmAck, the answer to an ArmCommand (wire v1)
    <prefix>/<vehicle>/stopped    vehicle → ground   StopAck, the confirmation of a stop (wire v1)
    <prefix>/<vehicle>/alive      liveliness token of the vehicle (presence)
    <prefix>/<vehicle>/gs         liveliness token of the ground station's link to that vehicle

Payloads are the bytes of :class:`drivers.codec.WireCodec` (magic ``GS``, version byte, see
``docs/transports.md``); the Zenoh encoding is ``application/octet-stream;ftcc-wire/1``. A payload of
another version, or whose type does not match its key, is refused and counted.

Endpoints are explicit: ``connect`` and ``listen`` take ``tcp/127.0.0.1:7447``-style locators
(comma-separated or repeated); with neither, the session connects to ``tcp/HOST:PORT``. Multicast
scouting is off unless ``scouting=multicast``. One Zenoh session per process is shared by every
transport with the same mode and endpoints (reference-counted; closed with its last user).
Subscribers use ring-buffer handlers polled with ``try_recv`` — no Python runs on Zenoh's threads.
Publishers batch (``express`` off: express publishers lost up to 60 % of a 200-message burst here) and
use congestion control DROP, except stop and arm commands, fault reports and arm acks, which BLOCK.

Other options: ``lost_after=3``, ``heartbeat_s=1.0`` (the vehicle is lost after that many missed
heartbeats, or at once when its liveliness token disappears).
"""

from __future__ import annotations

import json
import logging
import re
import struct
from dataclasses import dataclass, replace
from typing import Any

import zenoh

from ground_station.messages import (
    ArmAck,
    ArmCommand,
    FaultReport,
    Heartbeat,
    LinkCommand,
    LinkReport,
    RigidBodyPose,
    StopAck,
    StopCommand,
    Telemetry,
)

from .base import DriverContext, DriverError, Liveness, Transport
from .codec import CodecContext, DecodeError, WireCodec
from .url import DriverUrl, DriverUrlError

log = logging.getLogger(__name__)

ENCODING = "application/octet-stream;ftcc-wire/1"
POSE_ENCODING = "application/octet-stream;ftcc-pose/1"
REPORT_LEAVES: dict[str, type[LinkReport]] = {
    "fault": FaultReport,
    "telemetry": Telemetry,
    "heartbeat": Heartbeat,
    "armed": ArmAck,
    "stopped": StopAck,
}
RING_CAPACITY = 1024
_BLOCK = zenoh.CongestionControl.BLOCK
MAX_SAMPLES_PER_POLL = 4096
_CHUNK_RE = re.compile(r"^[^/*$#?@\s]+$")

# pose v1, little-endian: magic b"GP" | version u8 (=1) | flags u8 (bit0 tracking valid) | body_id u32 |
#   t_s f64 | pos_m 3×f64 | quat_xyzw 4×f64                                                (76 bytes)
_POSE = struct.Struct("<2sBBId3d4d")
POSE_VERSION = 1


def encode_pose(t_s: float, pose: RigidBodyPose) -> bytes:
    return _POSE.pack(
        b"GP", POSE_VERSION, 1 if pose.tracking_valid else 0, pose.body_id, t_s, *pose.pos_m, *pose.quat_xyzw
    )


def decode_pose(data: bytes) -> tuple[float, RigidBodyPose]:
    if len(data) != _POSE.size:
        raise DecodeError(f"pose: {len(data)} bytes, expected {_POSE.size}")
    magic, ver, flags, body_id, t_s, x, y, z, qx, qy, qz, qw = _POSE.unpack(data)
    if magic != b"GP" or ver != POSE_VERSION:
        raise DecodeError(f"pose: bad magic {magic!r} or version {ver}")
    return t_s, RigidBodyPose(body_id, (x, y, z), (qx, qy, qz, qw), bool(flags & 1))


def check_chunk(name: str, what: str) -> str:
    if not _CHUNK_RE.match(name):
        raise DriverUrlError(f"zenoh: {what} {name!r} is not a valid key-expression chunk")
    return name


# ------------------------------------------------------------------------------------------ options


VEHICLE_END_PARAMS = ("vehicle_mode", "vehicle_connect", "vehicle_listen")
"""Parameters of a ``zenoh://`` URL for the simulated vehicle's end of the link
(``sim_backends.vehicle_links``), not the ground station's."""


@dataclass(frozen=True, slots=True)
class ZenohOptions:
    mode: str
    prefix: str
    connect: tuple[str, ...]
    listen: tuple[str, ...]
    multicast_scouting: bool
    lost_after: int
    heartbeat_s: float

    @classmethod
    def from_url(cls, url: DriverUrl) -> ZenohOptions:
        mode = url.param("mode", "peer") or "peer"
        if mode not in ("peer", "client", "router"):
            raise DriverUrlError(f"{url.raw!r}: zenoh mode is peer, client or router, not {mode!r}")
        prefix = url.param("prefix", "ftcc") or "ftcc"
        for chunk in prefix.split("/"):
            check_chunk(chunk, "prefix")

        connect, listen = url.endpoints("connect"), url.endpoints("listen")
        if not connect and not listen:
            if url.port is None:
                raise DriverUrlError(f"{url.raw!r}: zenoh needs HOST:PORT, connect= or listen=")
            connect = (f"tcp/{url.host or '127.0.0.1'}:{url.port}",)
        if mode == "client" and not connect:
            raise DriverUrlError(f"{url.raw!r}: a zenoh client needs connect= endpoints")
        if mode == "client" and listen:
            raise DriverUrlError(f"{url.raw!r}: a zenoh client does not listen")
        return cls(
            mode=mode,
            prefix=prefix,
            connect=connect,
            listen=listen,
            multicast_scouting=(url.param("scouting", "off") or "off") == "multicast",
            lost_after=url.param_int("lost_after", 3),
            heartbeat_s=url.param_float("heartbeat_s", 1.0),
        )

    @property
    def session_key(self) -> tuple[Any, ...]:
        return (self.mode, self.connect, self.listen, self.multicast_scouting)

    def config(self) -> zenoh.Config:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        return cfg

    def key(self, vehicle: str, leaf: str) -> str:
        return f"{self.prefix}/{vehicle}/{leaf}"


# ------------------------------------------------------------------------------------------ sessions


class _PooledSession:
    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.users = 0


_SESSIONS: dict[tuple[Any, ...], _PooledSession] = {}


def acquire_session(opts: ZenohOptions) -> zenoh.Session:
    """The process's session for these endpoints (opened on first use)."""
    pooled = _SESSIONS.get(opts.session_key)
    if pooled is None:
        try:
            session = zenoh.open(opts.config())
        except zenoh.ZError as exc:
            raise DriverError(f"zenoh: cannot open a {opts.mode} session {opts.session_key}: {exc}") from exc
        pooled = _SESSIONS[opts.session_key] = _PooledSession(session)
        log.info("zenoh: %s session open (connect %s, listen %s)", opts.mode, opts.connect, opts.listen)
    pooled.users += 1
    return pooled.session


def release_session(opts: ZenohOptions) -> None:
    pooled = _SESSIONS.get(opts.session_key)
    if pooled is None:
        return
    pooled.users -= 1
    if pooled.users <= 0:
        del _SESSIONS[opts.session_key]
        pooled.session.close()
        log.info("zenoh: %s session closed", opts.mode)


def open_session_count() -> int:
    return len(_SESSIONS)


def _undeclare(*entities: Any) -> None:
    for e in entities:
        if e is None:
            continue
        try:
            e.undeclare()
        except zenoh.ZError as exc:  # already gone with its session
            log.debug("zenoh: undeclare: %s", exc)


# ------------------------------------------------------------------------------------------ liveness


# ------------------------------------------------------------------------------------------ transport


class ZenohTransport(Transport):
    """Ground-station end of the Zenoh link to one vehicle."""

    scheme = "zenoh"

    @classmethod
    def check_url(cls, url: DriverUrl, codec: CodecContext) -> None:
        ZenohOptions.from_url(url)
        for key in VEHICLE_END_PARAMS:  # the simulated vehicle's end reads these
            url.param(key)

    def __init__(self, url: DriverUrl, vehicle: str, ctx: DriverContext) -> None:
        super().__init__(url, vehicle, ctx)
        self.options = ZenohOptions.from_url(url)
        check_chunk(vehicle, "vehicle name")
        codec_ctx = ctx.codec or CodecContext(vehicle, "ugv")
        self.codec = WireCodec(codec_ctx)
        self.liveness = Liveness(f"zenoh[{vehicle}]", self.options.heartbeat_s, self.options.lost_after)
        self.present: bool | None = None  # the vehicle's liveliness token: None until first seen
        self.ignored = 0
        self._session: zenoh.Session | None = None
        self._pub_cmd: zenoh.Publisher | None = None
        self._pub_pose: zenoh.Publisher | None = None
        self._sub: Any = None
        self._live_sub: Any = None
        self._token: zenoh.LivelinessToken | None = None
        self._cmd_key = self.options.key(vehicle, "cmd")

    def _open(self) -> None:
        o, v = self.options, self.vehicle
        self._session = s = acquire_session(o)
        try:
            self._pub_cmd = s.declare_publisher(o.key(v, "cmd"), encoding=zenoh.Encoding(ENCODING))
            self._pub_pose = s.declare_publisher(o.key(v, "pose"), encoding=zenoh.Encoding(POSE_ENCODING))
            self._sub = s.declare_subscriber(f"{o.prefix}/{v}/*", zenoh.handlers.RingChannel(RING_CAPACITY))
            self._live_sub = s.liveliness().declare_subscriber(
                o.key(v, "alive"), zenoh.handlers.RingChannel(64), history=True
            )
            self._token = s.liveliness().declare_token(o.key(v, "gs"))
        except zenoh.ZError as exc:
            self._release()
            raise DriverError(f"zenoh[{v}]: cannot declare keys under {o.prefix}/{v}: {exc}") from exc
        self.liveness.start(self.ctx.clock.now())
        log.info("zenoh[%s]: %s, keys %s/%s/*", v, o.mode, o.prefix, v)

    def _release(self) -> None:
        _undeclare(self._token, self._live_sub, self._sub, self._pub_pose, self._pub_cmd)
        self._token = self._live_sub = self._sub = self._pub_pose = self._pub_cmd = None
        if self._session is not None:
            self._session = None
            release_session(self.options)

    def _close(self) -> None:
        self._release()

    def _send(self, command: LinkCommand) -> None:
        pub = self._pub_cmd
        if pub is None:
            return
        data = self.codec.encode_command(command)
        try:
            if isinstance(command, StopCommand | ArmCommand) and self._session is not None:
                # A stop or an arm request must not be dropped by congestion control (setpoints may:
                # the next one follows).
                self._session.put(self._cmd_key, data, encoding=ENCODING, congestion_control=_BLOCK)
            else:
                pub.put(data)
        except zenoh.ZError as exc:
            self.stats.dropped += 1
            self.stats.last_error = f"put: {exc}"

    def send_raw(self, data: bytes) -> None:
        """Publish bytes as they are on the command key (fault injection in tests)."""
        if self._pub_cmd is not None:
            self._pub_cmd.put(data)

    def send_pose(self, t_s: float, pose: RigidBodyPose) -> None:
        """Forward the vehicle's mocap pose (pose v1 payload on ``<prefix>/<vehicle>/pose``)."""
        if self._pub_pose is None:
            raise DriverError(f"zenoh[{self.vehicle}]: send_pose on a link that is not open")
        self._pub_pose.put(encode_pose(t_s, pose))

    def _poll(self) -> list[LinkReport]:
        out: list[LinkReport] = []
        sub, live = self._sub, self._live_sub
        if sub is None or live is None:
            return out
        now = self.ctx.clock.now()
        for _ in range(MAX_SAMPLES_PER_POLL):
            ev = live.try_recv()
            if ev is None:
                break
            self.present = ev.kind == zenoh.SampleKind.PUT
            if self.present:
                self.liveness.beat(now)
            log.info("zenoh[%s]: vehicle token %s", self.vehicle, "present" if self.present else "gone")
        for _ in range(MAX_SAMPLES_PER_POLL):
            sample = sub.try_recv()
            if sample is None:
                break
            leaf = str(sample.key_expr).rsplit("/", 1)[-1]
            expected = REPORT_LEAVES.get(leaf)
            if expected is None:
                if leaf not in ("cmd", "pose"):
                    self.ignored += 1
                continue
            try:
                report = self.codec.decode_report(sample.payload.to_bytes())
                if not isinstance(report, expected):
                    raise DecodeError(f"zenoh: a {type(report).__name__} on the {leaf!r} key")
            except DecodeError as exc:
                self.stats.decode_errors += 1
                self.stats.last_error = str(exc)
                continue
            if isinstance(report, Heartbeat):
                self.liveness.beat(now)
            out.append(replace(report, t_s=now))
        self.liveness.update(now, self.present is not False)
        return out

    def link_alive(self, now_s: float) -> bool:
        """True while heartbeats arrive and the vehicle's liveliness token (once seen) is present."""
        return self.present is not False and self.liveness.alive(now_s)

    @property
    def lost(self) -> bool:
        return self.liveness.lost
