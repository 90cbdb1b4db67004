"""MAVLink 2 over UDP, TCP and serial lines: ``mavlink+udpout://HOST:PORT``,
``mavlink+udpin://HOST:PORT``, ``mavlink+tcp://HOST:PORT`` and ``mavlink+serial:///DEVICE?baud=N``.

* ``udpout`` sends to a fixed vehicle address (the vehicle listens on HOST:PORT); the socket is
  ``connect()``-ed, so the kernel only delivers datagrams from that address.
* ``udpin`` binds HOST:PORT (use 127.0.0.1, or the lab interface's address — never an empty host) and
  answers the address of the last datagram that carried a valid packet from the vehicle's sysid (a
  forged or unsigned packet never moves the return address).
* ``tcp`` connects to HOST:PORT (a vehicle or autopilot that listens, e.g. ArduPilot SITL's 5760, a
  WiFi telemetry bridge); a lost connection is retried every ``reconnect_s`` from the poll.
* ``tcpin`` listens on HOST:PORT (use 127.0.0.1 or the lab interface's address) for the vehicle to
  connect (a companion computer or bridge that dials in); a new connection replaces the old one.
* ``serial`` opens DEVICE (``/dev/ttyUSB0``, ``/dev/ttyACM0``, a telemetry radio) raw at ``baud``
  (default 57600) and locks it. The experiment is refused before it starts when its commands need
  more than 80 % of the line (:func:`serial_load`).

Streams are cut into packets by :class:`drivers.mavlink_stream.MavlinkFramer` (CRC-checked, noise
skipped byte by byte); writes never block the tick (see :mod:`drivers.mavlink_stream`).

Several vehicles may name one endpoint (the same mode and address, or the same serial device) with
different ``sysid=``: a fleet behind mavlink-router or MAVProxy on one UDP port, one TCP connection
to a bridge, one telemetry radio. They share one socket or stream, each packet read going to the
vehicle of its system id (:mod:`drivers.mavlink_endpoint`); ``udpin`` answers each vehicle at the
address its own packets came from.

Query options (all optional)::

    sysid=N           vehicle system id (default 1 + the vehicle's index in the config)
    gcs_sysid=255     our system id
    profile=NAME      setpoint message profile (see drivers.mavlink_codec and docs/transports.md)
    dialect=common    or ardupilotmega
    pwm_max, max_radps, wheel_radius_m, half_track_m   scaling of the setpoint profiles
    key_file=PATH     32-byte signing key (raw or 64 hex digits); or key=HEX
    link_id=N         signing link id (default the vehicle index)
    signing_state=PATH  where the last signing timestamp is kept (default next to key_file)
    lost_after=3      the vehicle is lost after this many missed heartbeats
    heartbeat_s=1.0   heartbeat period, both ways
    baud=57600        serial line speed
    rtscts=0          serial: 1 for hardware flow control (RTS/CTS), for a radio wired for it
    reconnect_s=1.0   tcp/serial: retry period after a lost connection
    connect_timeout_s=2.0  tcp: how long the first connection may take

Every packet sent and received is appended to ``<run_dir>/mavlink.tlog`` (8-byte big-endian
timestamp in µs of the run clock + the packet), readable by pymavlink's tlog reader and mavlogdump.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, replace
from pathlib import Path

from ground_station.messages import (
    Heartbeat,
    LinkCommand,
    LinkReport,
    MotorPwmCommand,
    RigidBodyPose,
    WheelSpeedCommand,
)

from .background_io import BackgroundSaver, BackgroundWriter, acquire_shared, release_shared
from .base import DriverContext, DriverError, Liveness, Transport
from .codec import CodecContext
from .mavlink_codec import MavlinkCodec, SigningConfig, SigningTimestampStore, Uplink, load_key
from .mavlink_endpoint import MavlinkEndpoint, acquire, release
from .mavlink_stream import SIGNATURE_LEN, baud_constant, dialect_crc_extra
from .url import DriverUrl, DriverUrlError

log = logging.getLogger(__name__)

_TS = struct.Struct(">Q")
MODES = ("udpout", "udpin", "tcp", "tcpin", "serial")
STREAM_MODES = ("tcp", "tcpin", "serial")
DEFAULT_BAUD = 57600  # a telemetry radio's usual rate


# ------------------------------------------------------------------------------------------ tlog


class TlogWriter:
    """Appends ``timestamp_us (>Q) + packet`` records to one tlog, shared by every link of the process
    that writes the same path (written by a background thread; the file closes with its last user)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: BackgroundWriter | None = acquire_shared(path)

    def write(self, t_s: float, packet: bytes) -> None:
        if self._file is not None:
            self._file.write(_TS.pack(max(0, round(t_s * 1e6))) + packet)

    def close(self) -> None:
        if self._file is not None:
            self._file = None
            release_shared(self.path)


# ------------------------------------------------------------------------------------------ liveness


# ------------------------------------------------------------------------------------------ options


@dataclass(frozen=True, slots=True)
class MavlinkOptions:
    mode: str  # "udpout" | "udpin" | "tcp" | "tcpin" | "serial"
    host: str
    port: int  # 0 for serial
    sysid: int
    gcs_sysid: int
    profile: str | None
    fault_format: str
    dialect: str
    pwm_max: float | None
    max_radps: float | None
    wheel_radius_m: float | None
    half_track_m: float | None
    key: bytes | None
    link_id: int
    signing_state: Path | None
    lost_after: int
    heartbeat_s: float
    path: str = ""  # serial device
    baud: int = DEFAULT_BAUD
    reconnect_s: float = 1.0
    connect_timeout_s: float = 2.0
    rtscts: bool = False

    @property
    def stream(self) -> bool:
        """A byte stream (tcp, tcpin, serial), not datagrams."""
        return self.mode in STREAM_MODES

    @property
    def where(self) -> str:
        return f"{self.path} at {self.baud} baud" if self.mode == "serial" else f"{self.host}:{self.port}"

    @classmethod
    def from_url(cls, url: DriverUrl, index: int) -> MavlinkOptions:
        mode = url.scheme.partition("+")[2]
        if mode not in MODES:
            raise DriverUrlError(f"{url.raw!r}: MAVLink transport is one of {', '.join('mavlink+' + m for m in MODES)}")
        baud = url.param_int("baud", DEFAULT_BAUD)
        if mode == "serial":
            if url.host or not url.path or url.path == "/":
                raise DriverUrlError(
                    f"{url.raw!r}: a serial URL names a device: mavlink+serial:///dev/ttyUSB0?baud=57600"
                )
            try:
                baud_constant(baud)
            except ValueError as exc:
                raise DriverUrlError(f"{url.raw!r}: {exc}") from exc
        elif url.port is None:
            raise DriverUrlError(f"{url.raw!r}: MAVLink URL needs a port")

        def opt_float(key: str) -> float | None:
            return None if url.param(key) is None else url.param_float(key, 0.0)

        key_file = url.param("key_file")
        key_hex = url.param("key")
        key: bytes | None = None
        try:
            if key_file:
                key = load_key(key_file)
            elif key_hex:
                key = load_key(key_hex)
        except ValueError as exc:
            raise DriverUrlError(f"{url.raw!r}: {exc}") from exc
        sysid = url.param_int("sysid", 1 + index)
        gcs_sysid = url.param_int("gcs_sysid", 255)
        link_id = url.param_int("link_id", index & 0xFF)
        state = url.param("signing_state")
        state_path: Path | None = Path(state) if state else None
        if state_path is None and key_file:
            state_path = Path(f"{key_file}.ts-{gcs_sysid}-{link_id}")
        return cls(
            mode=mode,
            host=url.host or "127.0.0.1",
            port=url.port or 0,
            sysid=sysid,
            gcs_sysid=gcs_sysid,
            profile=url.param("profile"),
            fault_format=url.param("fault", "debug_array") or "debug_array",
            dialect=url.param("dialect", "common") or "common",
            pwm_max=opt_float("pwm_max"),
            max_radps=opt_float("max_radps"),
            wheel_radius_m=opt_float("wheel_radius_m"),
            half_track_m=opt_float("half_track_m"),
            key=key,
            link_id=link_id,
            signing_state=state_path,
            lost_after=url.param_int("lost_after", 3),
            heartbeat_s=url.param_float("heartbeat_s", 1.0),
            path=url.path if mode == "serial" else "",
            baud=baud,
            reconnect_s=url.param_float("reconnect_s", 1.0),
            connect_timeout_s=url.param_float("connect_timeout_s", 2.0),
            rtscts=url.param_int("rtscts", 0) != 0,
        )

    def make_codec(self, ctx: CodecContext, *, state: Path | None = None) -> MavlinkCodec:
        signing = None
        if self.key is not None:
            store = SigningTimestampStore(state if state is not None else self.signing_state)
            signing = SigningConfig(self.key, self.link_id, store.initial())
        return MavlinkCodec(
            ctx,
            sysid=self.sysid,
            gcs_sysid=self.gcs_sysid,
            profile=self.profile,
            fault_format=self.fault_format,
            pwm_max=self.pwm_max,
            max_radps=self.max_radps,
            wheel_radius_m=self.wheel_radius_m,
            half_track_m=self.half_track_m,
            signing=signing,
            dialect=self.dialect,
        )


# ------------------------------------------------------------------------------------------ serial budget

SERIAL_MAX_LOAD = 0.8
"""The share of a serial line the ground station's traffic to one vehicle may take (headroom for
retransmitted stops, the arm requests, and a radio's own framing)."""


KEY_PARAMS = ("key", "key_file", "signing_state")


def without_key(url: DriverUrl) -> DriverUrl:
    """``url`` without its signing options, for what can be told from it before the key is read (a
    key file may be made after the config is checked)."""
    return replace(url, query=tuple(q for q in url.query if q[0] not in KEY_PARAMS))


def serial_load(raw_url: str, kind: str, index: int, command_rate_hz: float, pose_rate_hz: float = 0.0) -> float:
    """The share of a ``mavlink+serial`` line that the ground station's traffic to the vehicle takes:
    its setpoints at ``command_rate_hz``, forwarded poses at ``pose_rate_hz`` and heartbeats, as the
    codec packs them (signed: 13 bytes more a packet), over 10 bits a byte (8N1) at the line's baud.

    Raises :class:`DriverUrlError` for a URL that is not a valid serial one."""
    url = DriverUrl.parse(raw_url)
    if url.scheme != "mavlink+serial":
        raise DriverUrlError(f"{raw_url!r}: not a mavlink+serial URL")
    signed = any(k in KEY_PARAMS for k, _ in url.query)
    o = MavlinkOptions.from_url(without_key(url), index)  # sizes need no key
    codec = o.make_codec(CodecContext("budget", kind, index))
    sig = SIGNATURE_LEN if signed else 0
    if kind == "uav":
        cmd: LinkCommand = MotorPwmCommand("budget", 1.0, (0.01, 0.02, 0.03, 0.04))
    else:
        cmd = WheelSpeedCommand("budget", 1.0, 1.0, -1.0)
    per_cmd = sum(len(codec.pack_gcs(m)) + sig for m in codec.command_messages(cmd))
    pose = len(codec.pack_gcs(codec.pose_message(1.0, RigidBodyPose(1, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))))) + sig
    beat = len(codec.gcs_heartbeat()) + sig
    bytes_per_s = per_cmd * command_rate_hz + pose * pose_rate_hz + beat / o.heartbeat_s
    return bytes_per_s * 10.0 / o.baud


# ------------------------------------------------------------------------------------------ transport


class MavlinkTransport(Transport):
    """Ground-station end of a MAVLink 2 UDP link to one vehicle."""

    scheme = "mavlink+udpout"
    SIGNING_SAVE_PERIOD_S = 1.0

    @classmethod
    def check_url(cls, url: DriverUrl, codec: CodecContext) -> None:
        # the signing options are left out: a key file may be made after the config is checked (the
        # parameters are known, all the same)
        for key in KEY_PARAMS:
            url.param(key)
        try:
            MavlinkOptions.from_url(without_key(url), codec.index).make_codec(codec)
        except ValueError as exc:
            if isinstance(exc, DriverUrlError):
                raise
            raise DriverUrlError(f"{url.raw!r}: {exc}") from exc

    def __init__(self, url: DriverUrl, vehicle: str, ctx: DriverContext) -> None:
        super().__init__(url, vehicle, ctx)
        if ctx.codec is None:
            raise DriverError(f"MAVLink transport for {vehicle}: no codec context")
        self.options = MavlinkOptions.from_url(url, ctx.codec.index)
        try:
            self.codec = self.options.make_codec(ctx.codec)
        except ValueError as exc:
            raise DriverUrlError(f"{url.raw!r}: {exc}") from exc
        self._store = SigningTimestampStore(self.options.signing_state if self.options.key else None)
        self.liveness = Liveness(f"mavlink[{vehicle}]", self.options.heartbeat_s, self.options.lost_after)
        self._saver = BackgroundSaver(self._store.save)
        self._ep: MavlinkEndpoint | None = None
        self._ep_error = ""
        self._last_ep: MavlinkEndpoint | None = None
        self._stream_up = True  # as opened (open fails otherwise)
        self._down_since = 0.0
        self._tlog: TlogWriter | None = None
        self._next_heartbeat_s = 0.0
        self._next_save_s = 0.0
        self.signature_refusals = 0
        self.ignored = 0
        self.acks = 0

    # ------------------------------------------------------------------ lifetime

    @property
    def signed(self) -> bool:
        return self.codec.signing_enabled

    def _open(self) -> None:
        o = self.options
        try:
            self._ep = acquire("gcs", o, o.sysid, self.vehicle, lambda: dialect_crc_extra(self.codec.mod))
        except BaseException:
            self._saver.close()  # _close is not called for a driver that did not open
            raise
        self._stream_up = self._ep.connected  # tcpin: not until the vehicle connects
        self._sync_stats()
        if self.ctx.run_dir is not None:
            self._tlog = TlogWriter(Path(self.ctx.run_dir) / "mavlink.tlog")
        now = self.ctx.clock.now()
        self.liveness.start(now)
        self._next_heartbeat_s = now
        self._next_save_s = now + self.SIGNING_SAVE_PERIOD_S
        self._heartbeat_if_due(now)
        log.info(
            "mavlink[%s]: %s %s sysid %d profile %s%s%s",
            self.vehicle,
            o.mode,
            o.where,
            o.sysid,
            self.codec.profile,
            " signed" if self.signed else " UNSIGNED",
            f", sharing the endpoint with sysids {self._ep.members}" if self._ep.shared else "",
        )

    def _close(self) -> None:
        try:
            self._saver.close()  # a save in progress ends before the last one below
            if self.signed:
                self._store.save(self.codec.signing_timestamp)
        finally:
            if self._ep is not None:
                self._last_ep = self._ep  # for the summary, written after the links close
                release(self._ep, self.options.sysid)
                self._ep = None
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    @property
    def endpoint(self) -> MavlinkEndpoint | None:
        """The socket or stream this link uses, shared with the other vehicles on the same endpoint."""
        return self._ep

    def shared_link(self) -> dict[str, object] | None:
        """For ``summary.json``'s ``links``: the endpoint's key, vehicles and what it could not deliver
        (strangers' packets, malformed bytes, reads dropped for a link that did not poll: ``overflow``);
        None on an endpoint of its own."""
        ep = self._ep or self._last_ep
        if ep is None or len(ep.joined) < 2:
            return None
        return {"endpoint": ep.key, "sysids": sorted(ep.joined), "foreign_packets": dict(ep.foreign),
                "malformed": ep.malformed, "overflow": ep.overflow}  # fmt: skip

    def _sync_stats(self) -> None:
        """The connection's state, from the endpoint (its counters are the connection's, not ours)."""
        ep = self._ep
        if ep is None:
            return
        st, es = self.stats, ep.stats
        st.connected, st.disconnects, st.reconnects = es.connected, es.disconnects, es.reconnects
        if es.last_error != self._ep_error:
            self._ep_error = st.last_error = es.last_error

    # ------------------------------------------------------------------ I/O

    def _transmit(self, packets: list[bytes]) -> bool:
        if self._tlog is not None:
            now = self.ctx.clock.now()
            for p in packets:
                self._tlog.write(now, p)
        if self._ep is None:
            return False
        why = self._ep.send(b"".join(packets), self.options.sysid)
        if why is None:
            return True
        self._sync_stats()
        self.stats.dropped += 1
        self.stats.last_error = f"{self.options.mode}: {why}"
        return False

    def _send(self, command: LinkCommand) -> None:
        try:
            msgs = self.codec.command_messages(command)
        except ValueError as exc:
            raise DriverError(f"mavlink[{self.vehicle}]: {exc}") from exc
        self._transmit([self.codec.pack_gcs(m) for m in msgs])

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (fault injection in tests; not logged to the tlog)."""
        if self._ep is None:
            raise DriverError(f"mavlink[{self.vehicle}]: send_raw on a closed link")
        why = self._ep.send(data, self.options.sysid)
        if why is not None:
            self.stats.last_error = f"send_raw: {why}"

    def send_pose(self, t_s: float, pose: RigidBodyPose) -> None:
        """Forward the vehicle's mocap pose as ATT_POS_MOCAP (converted to NED, see the codec)."""
        if not self.is_open:
            raise DriverError(f"mavlink[{self.vehicle}]: send_pose on a link that is not open")
        self._transmit([self.codec.pack_gcs(self.codec.pose_message(t_s, pose))])

    def _heartbeat_if_due(self, now: float) -> None:
        """Our heartbeat once a period; on a shared endpoint once for each place it goes
        (:meth:`drivers.mavlink_endpoint.MavlinkEndpoint.heartbeat_duty`)."""
        if now + 1e-9 >= self._next_heartbeat_s:
            if self._ep is None or self._ep.heartbeat_duty(self.options.sysid):
                self._transmit([self.codec.gcs_heartbeat()])
            self._next_heartbeat_s = now + self.options.heartbeat_s

    def _poll(self) -> list[LinkReport]:
        ep = self._ep
        if ep is None:
            return []
        now = self.ctx.clock.now()
        out: list[LinkReport] = []
        got = ep.take(self.options.sysid)
        self._sync_stats()
        if ep.link is not None:
            if ep.connected != self._stream_up:
                self._stream_changed(now)
            errors = [e for r in got for e in r.errors]
            if errors:
                self._count_errors(errors)
            data = b"".join(r.data for r in got)
            if data:
                out = self._handle_uplink(self.codec.decode_uplink(data), now)
        else:
            for r in got:
                up = self.codec.decode_uplink(r.data)
                out.extend(self._handle_uplink(up, now))
                if (up.reports or up.acks or up.ignored) and not up.errors and r.addr is not None:
                    ep.heard(self.options.sysid, r.addr)  # only a valid (signed) packet moves the return address
        self._heartbeat_if_due(now)
        self.liveness.update(now)
        if self.signed and now >= self._next_save_s:
            self._saver.submit(self.codec.signing_timestamp)  # in a thread: a rename can stall for seconds
            self._next_save_s = now + self.SIGNING_SAVE_PERIOD_S
        # the tlog is written by its thread every BackgroundWriter.flush_s (0.1 s): not woken per poll
        return out

    def _stream_changed(self, now: float) -> None:
        """The connection went down (the vehicle is lost at once, as on CAN) or came up (our heartbeat
        goes at once); a ``link_lost`` / ``link_reconnected`` (``link_connected``: tcpin's first) event."""
        up = self._stream_up = self._ep is not None and self._ep.connected
        mode = self.options.mode
        if not up:
            self._down_since = now
            self.liveness.update(now, present=False)
            if self.ctx.events is not None:
                self.ctx.events(now, "link_lost", self.vehicle, level=3, transport=f"mavlink+{mode}",
                                cause=self.stats.last_error)  # fmt: skip
            return
        self._next_heartbeat_s = now
        if self.ctx.events is None:
            return
        if not self.stats.disconnects:  # tcpin: the vehicle's first connection
            self.ctx.events(now, "link_connected", self.vehicle, transport=f"mavlink+{mode}")
        else:
            self.ctx.events(now, "link_reconnected", self.vehicle, level=3, transport=f"mavlink+{mode}",
                            down_s=round(now - self._down_since, 3))  # fmt: skip

    def _count_errors(self, errors: list[str]) -> None:
        self.stats.decode_errors += len(errors)
        self.stats.last_error = errors[-1]
        self.signature_refusals += sum("refused" in e for e in errors)
        log.debug("mavlink[%s]: %s", self.vehicle, "; ".join(errors))

    def _handle_uplink(self, up: Uplink, now: float) -> list[LinkReport]:
        if self._tlog is not None:
            for p in up.packets:
                self._tlog.write(now, p)
        self.ignored += up.ignored
        self.acks += up.acks
        if up.errors:
            self._count_errors(up.errors)
        reports: list[LinkReport] = []
        for r in up.reports:
            if isinstance(r, Heartbeat):
                self.liveness.beat(now)
            reports.append(replace(r, t_s=now))
        return reports

    @property
    def noise_bytes(self) -> int:
        """TCP/serial: bytes skipped between packets (noise, cut packets; many: a wrong baud rate)."""
        return self._ep.noise_bytes if self._ep is not None else 0

    # ------------------------------------------------------------------ liveness

    def link_alive(self, now_s: float) -> bool:
        """True while the vehicle's heartbeats keep arriving (lost after ``lost_after`` missed ones) and,
        on TCP or a serial line, while the connection is up."""
        if self._ep is not None and not self._ep.connected:
            return False
        return self.liveness.alive(now_s)

    @property
    def lost(self) -> bool:
        return self.liveness.lost
