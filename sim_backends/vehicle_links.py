"""The vehicle end of every transport, for simulated vehicles (same shape as
:class:`drivers.loopback.LoopbackPort`): ``receive() -> list[Command]``, ``send(report)``, ``close()``.

:func:`make_vehicle_port` takes the *ground station's* URL for the vehicle and builds the matching
vehicle end:

=====================================  =====================================================
ground station                         vehicle
=====================================  =====================================================
``mavlink+udpout://H:P``               binds H:P, answers the ground station's address
``mavlink+udpin://H:P``                sends to H:P (the ground station binds it)
``mavlink+tcp://H:P``                  listens on H:P (one ground station at a time)
``mavlink+tcpin://H:P``                connects to H:P (the ground station listens), until it can
``mavlink+serial:///PATH``             a pseudo-terminal, its device linked at PATH
``can+socketcand://H:P?channel=C``     the same bus: its own socketcand connection to H:P
``can+socketcan://can0``               the same SocketCAN interface
``can+virtual://bus0``                 the same in-process virtual channel
``zenoh://…&listen=E``                 a peer connecting to E
``zenoh://…?mode=client&connect=E``    a client of the same router E
``zenoh://…?mode=peer&connect=E``      a peer listening on E
``loopback://name``                    the loopback medium's vehicle end (``medium=`` needed)
=====================================  =====================================================

The signing key, system id, node id, profile and the other query options are read from the same URL,
so both ends agree. Zenoh's ``vehicle_mode``, ``vehicle_connect`` and ``vehicle_listen`` options
override the mapping.

Times: a command's ``t_s`` is the one the protocol carries (the ground station's clock) when it
carries one; otherwise the port's ``clock`` at receipt (0.0 without a clock).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol

import zenoh

from drivers.base import DriverError, LinkStats
from drivers.can_codec import CanCodec, CanFrame
from drivers.can_link import CanOptions
from drivers.codec import CodecContext, DecodeError, WireCodec
from drivers.loopback import LoopbackMedium, LoopbackPort
from drivers.mavlink import Liveness, MavlinkOptions
from drivers.mavlink_codec import Downlink, SigningTimestampStore
from drivers.mavlink_endpoint import MavlinkEndpoint, acquire, release, split_packets
from drivers.mavlink_stream import dialect_crc_extra
from drivers.registry import make_codec
from drivers.url import DriverUrl, DriverUrlError
from drivers.zenoh_link import (
    ENCODING,
    RING_CAPACITY,
    ZenohOptions,
    acquire_session,
    check_chunk,
    decode_pose,
    release_session,
)
from ground_station.clock import Clock
from ground_station.messages import (
    ArmAck,
    FaultReport,
    Heartbeat,
    LinkCommand,
    LinkReport,
    RigidBodyPose,
    StopAck,
    Telemetry,
)

log = logging.getLogger(__name__)

MAX_PER_RECEIVE = 4096


class VehiclePort(Protocol):
    """What a simulated vehicle needs from its link."""

    stats: LinkStats

    def receive(self) -> list[LinkCommand]:
        """Every command received since the last call (valid ones only, arm requests too). Never blocks."""
        ...

    def send(self, msg: LinkReport) -> None:
        """Send one report (fault report, heartbeat, telemetry, arm ack)."""
        ...

    def close(self) -> None:
        """Release the link's sockets/sessions (idempotent)."""
        ...


def _now(clock: Clock | None) -> float:
    return clock.now() if clock is not None else 0.0


# ------------------------------------------------------------------------------------------ loopback


class LoopbackVehiclePort(LoopbackPort):
    """:class:`LoopbackPort` with the rest of the :class:`VehiclePort` shape."""

    def close(self) -> None:
        """Nothing to release: the medium belongs to the run."""

    def send_raw(self, data: bytes) -> None:
        self.medium.push_up(self.channel_name, data)


# ------------------------------------------------------------------------------------------ MAVLink


class MavlinkVehiclePort:
    """A simulated vehicle's MAVLink 2 end: UDP, TCP (either side) or a serial line (a pseudo-terminal);
    signed when the URL names a key."""

    def __init__(self, url: DriverUrl, vehicle: str, kind: str, index: int, clock: Clock | None = None) -> None:
        self.url = url
        self.vehicle = vehicle
        self.clock = clock
        self.options = o = MavlinkOptions.from_url(url, index)
        key_file = url.param("key_file")
        state = Path(f"{key_file}.ts-{o.sysid}-{o.link_id}") if key_file else None
        self._store = SigningTimestampStore(state if o.key is not None else None)
        try:
            self.codec = o.make_codec(CodecContext(vehicle, kind, index), state=state)
        except ValueError as exc:
            raise DriverUrlError(f"{url.raw!r}: {exc}") from exc
        self.stats = LinkStats()
        self.gs_liveness = Liveness(f"mavlink-vehicle[{vehicle}]", o.heartbeat_s, o.lost_after)
        self.gs_liveness.start(_now(clock))
        self.ignored = 0
        self.gcs_heartbeats = 0
        self.latest_pose: tuple[float, RigidBodyPose] | None = None
        self._ep: MavlinkEndpoint | None = acquire(
            "vehicle", o, o.sysid, f"vehicle {vehicle}", lambda: dialect_crc_extra(self.codec.mod)
        )

    @property
    def endpoint(self) -> MavlinkEndpoint:
        """The socket or stream of this vehicle's end (shared with the vehicles behind the same endpoint)."""
        if self._ep is None:
            raise DriverError(f"mavlink vehicle {self.vehicle}: the port is closed")
        return self._ep

    def _tx(self, data: bytes) -> bool:
        ep = self._ep
        if ep is None:
            raise DriverError(f"mavlink vehicle {self.vehicle}: send on a closed port")
        why = ep.send(data, self.options.sysid)
        if why is None:
            return True
        self.stats.dropped += 1
        self.stats.last_error = why
        return False

    def receive(self) -> list[LinkCommand]:
        out: list[LinkCommand] = []
        ep = self._ep
        if ep is None:
            return out
        now = _now(self.clock)
        shared = ep.shared
        got = ep.take(self.options.sysid)
        st, es = self.stats, ep.stats
        st.connected, st.disconnects, st.reconnects = es.connected, es.disconnects, es.reconnects
        for r in got:
            if r.errors:
                self._count_errors(r.errors)
            if r.addr is None:  # a stream: each packet on its own, as a datagram is (a bad one spoils no other)
                for _, p in split_packets(r.data)[0]:
                    self._handle(self.codec.decode_downlink(p, shared=shared), now, out, None)
            else:
                self._handle(self.codec.decode_downlink(r.data, shared=shared), now, out, r.addr)
        self.stats.received += len(out)
        return out

    def _count_errors(self, errors: list[str]) -> None:
        self.stats.decode_errors += len(errors)
        self.stats.last_error = errors[-1]

    def _handle(self, down: Downlink, now: float, out: list[LinkCommand], addr: tuple[str, int] | None) -> None:
        """Take one datagram (or one packet of a stream) from ``addr`` (None: a stream)."""
        if down.errors:
            self._count_errors(down.errors)
            return
        if addr is not None and self._ep is not None and (down.commands or down.gcs_heartbeats):
            self._ep.heard(self.options.sysid, addr)  # only a valid (signed, when signing) packet moves it
        self.ignored += down.ignored
        if down.poses:
            self.latest_pose = down.poses[-1]
        if down.gcs_heartbeats:
            self.gcs_heartbeats += down.gcs_heartbeats
            self.gs_liveness.beat(now)
        for cmd in down.commands:
            if cmd.t_s == 0.0 and self.clock is not None:
                cmd = replace(cmd, t_s=now)
            out.append(cmd)

    def send(self, msg: LinkReport) -> None:
        packets = [self.codec.pack_vehicle(x) for x in self.codec.report_messages(msg)]
        if packets and self._tx(b"".join(packets)):
            self.stats.sent += 1

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (fault injection in tests)."""
        self._tx(data)

    def gs_alive(self, now_s: float) -> bool:
        return self.gs_liveness.alive(now_s)

    def close(self) -> None:
        ep, self._ep = self._ep, None
        if ep is None:
            return
        try:
            if self.codec.signing_enabled:
                self._store.save(self.codec.signing_timestamp)
        finally:
            release(ep, self.options.sysid)


# ------------------------------------------------------------------------------------------ CAN


class CanVehiclePort:
    """A simulated vehicle's node on the CAN bus named by the ground station's URL (over socketcand,
    reconnected in the background when the broker or daemon restarts, as on the ground)."""

    def __init__(self, url: DriverUrl, vehicle: str, kind: str, index: int, clock: Clock | None = None) -> None:
        self.url = url
        self.vehicle = vehicle
        self.clock = clock
        self.options = o = CanOptions.from_url(url)
        try:
            self.codec = CanCodec(CodecContext(vehicle, kind, index), node=o.node, dbc=o.dbc)
        except ValueError as exc:
            raise DriverUrlError(f"{url.raw!r}: {exc}") from exc
        self.stats = LinkStats()
        self.gs_liveness = Liveness(f"can-vehicle[{vehicle}]", o.heartbeat_s, o.lost_after)
        self.gs_liveness.start(_now(clock))
        self.gcs_heartbeats = 0
        self.port = o.make_port(f"can-vehicle[{vehicle}]", self.stats, clock, accept_ids=self.codec.downlink_ids)
        try:
            self.port.open()
        except DriverError as exc:
            raise DriverError(f"can vehicle {vehicle}: cannot open {url.raw}: {exc.__cause__ or exc}") from exc
        self._open = True

    @property
    def ignored(self) -> int:
        return self.port.ignored

    def _tx(self, frames: list[CanFrame]) -> bool:
        if not self._open:
            raise DriverError(f"can vehicle {self.vehicle}: send on a closed port")
        return self.port.transmit(frames)

    def receive(self) -> list[LinkCommand]:
        out: list[LinkCommand] = []
        if not self._open:
            return out
        now = _now(self.clock)
        for cmd in self.port.receive(self.codec.is_downlink_for_me, lambda f: self.codec.command_from_frame(f, now)):
            if cmd is None:  # the ground station's heartbeat
                self.gcs_heartbeats += 1
                self.gs_liveness.beat(now)
            else:
                out.append(cmd)
        self.stats.received += len(out)
        return out

    def send(self, msg: LinkReport) -> None:
        frames = self.codec.report_frames(msg)
        if frames and self._tx(frames):
            self.stats.sent += 1

    def send_raw(self, frame: CanFrame) -> None:
        """Send one frame as it is (fault injection in tests)."""
        self._tx([frame])

    def gs_alive(self, now_s: float) -> bool:
        return self.port.connected and self.gs_liveness.alive(now_s)

    def close(self) -> None:
        if self._open:
            self._open = False
            self.port.close()


# ------------------------------------------------------------------------------------------ Zenoh


def vehicle_zenoh_options(url: DriverUrl) -> ZenohOptions:
    """The vehicle end's session options for the ground station's Zenoh URL."""
    g = ZenohOptions.from_url(url)

    def endpoints(key: str) -> tuple[str, ...] | None:
        return url.endpoints(key) or None

    mode = url.param("vehicle_mode")
    connect, listen = endpoints("vehicle_connect"), endpoints("vehicle_listen")
    if connect is None and listen is None:
        if g.listen:
            connect, listen = g.listen, ()
        elif g.mode == "client":
            connect, listen = g.connect, ()
        else:
            connect, listen = (), g.connect
    if mode is None:
        mode = "client" if g.mode == "client" else "peer"
    return replace(g, mode=mode, connect=connect or (), listen=listen or ())


class ZenohVehiclePort:
    """A simulated vehicle's Zenoh keys: subscribes to its commands and poses, publishes its reports,
    holds its liveliness token ``<prefix>/<vehicle>/alive``."""

    def __init__(self, url: DriverUrl, vehicle: str, kind: str, index: int, clock: Clock | None = None) -> None:
        self.url = url
        self.vehicle = check_chunk(vehicle, "vehicle name")
        self.clock = clock
        self.options = o = vehicle_zenoh_options(url)
        self.codec = WireCodec(CodecContext(vehicle, kind, index))
        self.stats = LinkStats()
        self.latest_pose: tuple[float, RigidBodyPose] | None = None
        self.gs_present: bool | None = None
        self._session: zenoh.Session | None = acquire_session(o)
        s = self._session
        self._entities: list[Any] = []
        try:
            enc = zenoh.Encoding(ENCODING)
            block = zenoh.CongestionControl.BLOCK  # a fault report must not be dropped under congestion
            self._pubs = {
                FaultReport: s.declare_publisher(o.key(vehicle, "fault"), encoding=enc, congestion_control=block),
                Telemetry: s.declare_publisher(o.key(vehicle, "telemetry"), encoding=enc),
                Heartbeat: s.declare_publisher(o.key(vehicle, "heartbeat"), encoding=enc),
                ArmAck: s.declare_publisher(o.key(vehicle, "armed"), encoding=enc, congestion_control=block),
                StopAck: s.declare_publisher(o.key(vehicle, "stopped"), encoding=enc, congestion_control=block),
            }
            self._entities.extend(self._pubs.values())
            self._cmd = s.declare_subscriber(o.key(vehicle, "cmd"), zenoh.handlers.RingChannel(RING_CAPACITY))
            self._pose = s.declare_subscriber(o.key(vehicle, "pose"), zenoh.handlers.RingChannel(16))
            self._gs = s.liveliness().declare_subscriber(
                o.key(vehicle, "gs"), zenoh.handlers.RingChannel(64), history=True
            )
            self._token = s.liveliness().declare_token(o.key(vehicle, "alive"))
            self._entities.extend([self._cmd, self._pose, self._gs, self._token])
        except zenoh.ZError as exc:
            self.close()
            raise DriverError(f"zenoh vehicle {vehicle}: cannot declare its keys: {exc}") from exc

    def receive(self) -> list[LinkCommand]:
        out: list[LinkCommand] = []
        if self._session is None:
            return out
        for _ in range(MAX_PER_RECEIVE):
            ev = self._gs.try_recv()
            if ev is None:
                break
            self.gs_present = ev.kind == zenoh.SampleKind.PUT
        for _ in range(MAX_PER_RECEIVE):
            sample = self._pose.try_recv()
            if sample is None:
                break
            try:
                self.latest_pose = decode_pose(sample.payload.to_bytes())
            except DecodeError as exc:
                self.stats.decode_errors += 1
                self.stats.last_error = str(exc)
        for _ in range(MAX_PER_RECEIVE):
            sample = self._cmd.try_recv()
            if sample is None:
                break
            try:
                out.append(self.codec.decode_command(sample.payload.to_bytes()))
            except DecodeError as exc:
                self.stats.decode_errors += 1
                self.stats.last_error = str(exc)
        self.stats.received += len(out)
        return out

    def send(self, msg: LinkReport) -> None:
        if self._session is None:
            raise DriverError(f"zenoh vehicle {self.vehicle}: send on a closed port")
        try:
            self._pubs[type(msg)].put(self.codec.encode_report(msg))
        except zenoh.ZError as exc:
            self.stats.dropped += 1
            self.stats.last_error = f"put: {exc}"
            return
        self.stats.sent += 1

    def send_raw(self, data: bytes, leaf: str = "fault") -> None:
        """Publish bytes as they are on one of the report keys (fault injection in tests)."""
        if self._session is None:
            raise DriverError(f"zenoh vehicle {self.vehicle}: send on a closed port")
        self._session.put(self.options.key(self.vehicle, leaf), data)

    def gs_alive(self) -> bool:
        return self.gs_present is True

    def close(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except zenoh.ZError as exc:
                log.debug("zenoh vehicle %s: undeclare: %s", self.vehicle, exc)
        self._entities.clear()
        release_session(self.options)


# ------------------------------------------------------------------------------------------ factory


def make_vehicle_port(
    url: str,
    vehicle: str,
    kind: str,
    index: int,
    *,
    clock: Clock | None = None,
    medium: LoopbackMedium | None = None,
) -> VehiclePort:
    """The vehicle end for the ground station's transport URL ``url`` (see the module docstring)."""
    u = DriverUrl.parse(url)
    if u.scheme.startswith("mavlink+"):
        return MavlinkVehiclePort(u, vehicle, kind, index, clock)
    if u.scheme.startswith("can+"):
        return CanVehiclePort(u, vehicle, kind, index, clock)
    if u.scheme == "zenoh":
        return ZenohVehiclePort(u, vehicle, kind, index, clock)
    if u.scheme == "loopback":
        if medium is None:
            raise DriverError(f"{url!r}: a loopback vehicle port needs the run's medium")
        codec = make_codec(u.param("codec", "wire") or "wire", CodecContext(vehicle, kind, index))
        return LoopbackVehiclePort(medium, u.host or vehicle, codec)
    raise DriverUrlError(f"{url!r}: no vehicle end for scheme {u.scheme!r}")
