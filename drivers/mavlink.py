"""MAVLink 2 over UDP: ``mavlink+udpout://HOST:PORT`` and ``mavlink+udpin://HOST:PORT``.

* ``udpout`` sends to a fixed vehicle address (the vehicle listens on HOST:PORT); the socket is
  ``connect()``-ed, so the kernel only delivers datagrams from that address.
* ``udpin`` binds HOST:PORT (use 127.0.0.1, or the lab interface's address — never an empty host) and
  answers the address of the last datagram that carried a valid packet from the vehicle's sysid (a
  forged or unsigned packet never moves the return address).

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

Every packet sent and received is appended to ``<run_dir>/mavlink.tlog`` (8-byte big-endian
timestamp in µs of the run clock + the packet), readable by pymavlink's tlog reader and mavlogdump.
"""

from __future__ import annotations

import logging
import socket
import struct
from dataclasses import dataclass, replace
from pathlib import Path

from ground_station.messages import Heartbeat, LinkCommand, LinkReport, RigidBodyPose

from .background_io import BackgroundSaver, BackgroundWriter, acquire_shared, release_shared
from .base import DriverContext, DriverError, Liveness, Transport
from .codec import CodecContext
from .mavlink_codec import MavlinkCodec, SigningConfig, SigningTimestampStore, load_key
from .url import DriverUrl, DriverUrlError

log = logging.getLogger(__name__)

_TS = struct.Struct(">Q")
MAX_DATAGRAM = 65535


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

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file = None
            release_shared(self.path)


# ------------------------------------------------------------------------------------------ liveness


# ------------------------------------------------------------------------------------------ options


@dataclass(frozen=True, slots=True)
class MavlinkOptions:
    mode: str  # "udpout" | "udpin"
    host: str
    port: int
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

    @classmethod
    def from_url(cls, url: DriverUrl, index: int) -> MavlinkOptions:
        mode = url.scheme.partition("+")[2]
        if mode not in ("udpout", "udpin"):
            raise DriverUrlError(f"{url.raw!r}: MAVLink transport is mavlink+udpout or mavlink+udpin")
        if url.port is None:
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
            port=url.port,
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


# ------------------------------------------------------------------------------------------ transport


class MavlinkTransport(Transport):
    """Ground-station end of a MAVLink 2 UDP link to one vehicle."""

    scheme = "mavlink+udpout"
    SIGNING_SAVE_PERIOD_S = 1.0
    MAX_DATAGRAMS_PER_POLL = 512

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
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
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
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            if o.mode == "udpout":
                sock.connect((o.host, o.port))
                self._peer = (o.host, o.port)
            else:
                sock.bind((o.host, o.port))
        except OSError as exc:
            sock.close()
            raise DriverError(f"mavlink[{self.vehicle}]: cannot open {o.mode} {o.host}:{o.port}: {exc}") from exc
        self._sock = sock
        if self.ctx.run_dir is not None:
            self._tlog = TlogWriter(Path(self.ctx.run_dir) / "mavlink.tlog")
        now = self.ctx.clock.now()
        self.liveness.start(now)
        self._next_heartbeat_s = now
        self._next_save_s = now + self.SIGNING_SAVE_PERIOD_S
        self._heartbeat_if_due(now)
        log.info(
            "mavlink[%s]: %s %s:%d sysid %d profile %s%s",
            self.vehicle,
            o.mode,
            o.host,
            o.port,
            o.sysid,
            self.codec.profile,
            " signed" if self.signed else " UNSIGNED",
        )

    def _close(self) -> None:
        try:
            self._saver.close()  # a save in progress ends before the last one below
            if self.signed:
                self._store.save(self.codec.signing_timestamp)
        finally:
            if self._sock is not None:
                self._sock.close()
                self._sock = None
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    # ------------------------------------------------------------------ I/O

    def _transmit(self, packets: list[bytes]) -> bool:
        sock = self._sock
        if sock is None:
            return False
        if self._tlog is not None:
            now = self.ctx.clock.now()
            for p in packets:
                self._tlog.write(now, p)
        data = b"".join(packets)
        try:
            if self.options.mode == "udpout":
                sock.send(data)
            elif self._peer is None:
                self.stats.dropped += 1
                self.stats.last_error = "udpin: no datagram from the vehicle yet, nowhere to send"
                return False
            else:
                sock.sendto(data, self._peer)
        except OSError as exc:  # full buffer, or ICMP port unreachable reported on a connected socket
            self.stats.dropped += 1
            self.stats.last_error = f"send: {exc}"
            return False
        return True

    def _send(self, command: LinkCommand) -> None:
        try:
            msgs = self.codec.command_messages(command)
        except ValueError as exc:
            raise DriverError(f"mavlink[{self.vehicle}]: {exc}") from exc
        self._transmit([self.codec.pack_gcs(m) for m in msgs])

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (fault injection in tests; not logged to the tlog)."""
        sock = self._sock
        if sock is None:
            raise DriverError(f"mavlink[{self.vehicle}]: send_raw on a closed link")
        try:
            if self.options.mode == "udpout":
                sock.send(data)
            elif self._peer is not None:
                sock.sendto(data, self._peer)
        except OSError as exc:
            self.stats.last_error = f"send_raw: {exc}"

    def send_pose(self, t_s: float, pose: RigidBodyPose) -> None:
        """Forward the vehicle's mocap pose as ATT_POS_MOCAP (converted to NED, see the codec)."""
        if not self.is_open:
            raise DriverError(f"mavlink[{self.vehicle}]: send_pose on a link that is not open")
        self._transmit([self.codec.pack_gcs(self.codec.pose_message(t_s, pose))])

    def _heartbeat_if_due(self, now: float) -> None:
        if now + 1e-9 >= self._next_heartbeat_s:
            self._transmit([self.codec.gcs_heartbeat()])
            self._next_heartbeat_s = now + self.options.heartbeat_s

    def _poll(self) -> list[LinkReport]:
        sock = self._sock
        out: list[LinkReport] = []
        if sock is None:
            return out
        now = self.ctx.clock.now()
        for _ in range(self.MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ECONNREFUSED from an earlier send while the vehicle was down
                self.stats.last_error = f"recv: {exc}"
                continue
            out.extend(self._handle_datagram(data, addr, now))
        self._heartbeat_if_due(now)
        self.liveness.update(now)
        if self.signed and now >= self._next_save_s:
            self._saver.submit(self.codec.signing_timestamp)  # in a thread: a rename can stall for seconds
            self._next_save_s = now + self.SIGNING_SAVE_PERIOD_S
        if self._tlog is not None:
            self._tlog.flush()
        return out

    def _handle_datagram(self, data: bytes, addr: tuple[str, int], now: float) -> list[LinkReport]:
        up = self.codec.decode_uplink(data)
        if self._tlog is not None:
            for p in up.packets:
                self._tlog.write(now, p)
        self.ignored += up.ignored
        self.acks += up.acks
        if up.errors:
            self.stats.decode_errors += len(up.errors)
            self.stats.last_error = up.errors[-1]
            self.signature_refusals += sum("refused" in e for e in up.errors)
            log.debug("mavlink[%s]: %s", self.vehicle, "; ".join(up.errors))
        reports: list[LinkReport] = []
        for r in up.reports:
            if isinstance(r, Heartbeat):
                self.liveness.beat(now)
            reports.append(replace(r, t_s=now))
        if (up.reports or up.acks or up.ignored) and not up.errors and self.options.mode == "udpin":
            self._peer = addr
        return reports

    # ------------------------------------------------------------------ liveness

    def link_alive(self, now_s: float) -> bool:
        """True while the vehicle's heartbeats keep arriving (lost after ``lost_after`` missed ones)."""
        return self.liveness.alive(now_s)

    @property
    def lost(self) -> bool:
        return self.liveness.lost
