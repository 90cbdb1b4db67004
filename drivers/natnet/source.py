"""``natnet://`` — an OptiTrack NatNet client as the ground station's :class:`MocapSource`.

URL::

    natnet://SERVER:1510?mode=multicast|unicast&group=239.255.42.99&data_port=1511&iface=IP
            &up=z|y&rate_min_hz=80&rate_max_hz=400&version=auto|X.Y&keepalive_s=1&record=FILE.pcapng

* ``mode=multicast`` (default): frames come to ``group:data_port``; the data socket is bound to the
  group address (on Linux a socket bound to the local unicast IP receives no multicast, pitfall P9)
  and joins the group on ``iface`` (default 127.0.0.1 for a loopback server, else INADDR_ANY — give
  it explicitly on hosts with several NICs).
* ``mode=unicast``: NAT_CONNECT, then frames arrive on the command socket; a NAT_KEEPALIVE is sent
  every ``keepalive_s``, and NAT_CONNECT again when the stream stops for ``reconnect_s``.
* ``version=auto`` takes the bitstream version from NAT_SERVERINFO and, for NatNet 4 servers, from
  the answer to the ``Bitstream`` request (frames received before the version is known are counted
  in ``frames_without_version`` and dropped); ``version=X.Y`` decodes with that layout.
* Model definitions are requested at start (until answered) and again whenever a frame says
  "tracked models changed" or carries a rigid-body id without a name.
* ``up=y``: Motive streams Y-up (its default); poses are rotated into the ground station's world frame
  (x, y, z up): position (x, −z, y), quaternion (qx, −qz, qy, qw) — a +90° rotation about x applied to
  both the world and the body axes, so a body at identity in Motive stays at identity.
* ``record=FILE``: every received datagram is written to a pcapng file (:mod:`.recording`); a relative
  path is taken inside the run directory when there is one.

Delivery is latest-only: a background thread decodes into a one-frame slot; a frame replaced before
:meth:`latest` took it counts in ``stats.dropped``. Malformed datagrams count in
``stats.decode_errors`` (reason in ``stats.last_error``) and are dropped, never raised. Times come
from ``ctx.clock``: ``MocapFrame.t_s`` is the clock at arrival and ``latency_s`` the server's system
latency (transmit − mid-exposure) when its clock frequency is known (NatNet ≥ 3.0), else 0.

A frame's numbers are checked before they are used: a rigid body reported as tracked whose position
or quaternion is not finite, or whose quaternion is not of unit norm (within
:data:`QUAT_NORM_TOLERANCE`), is delivered as *not tracked* and counted in ``bad_poses``; a system
latency outside [0, :data:`MAX_LATENCY_S`] (the server's timestamps are wrong: it would move the
frame's capture time by that much) is replaced by 0 and counted in ``bad_latencies``. Either is
noted in ``stats.last_error``.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import math
import select
import socket
import sys
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Literal

from ground_station.messages import MocapFrame, RigidBodyPose

from ..base import DriverContext, DriverError, MocapSource
from ..url import DriverUrl, DriverUrlError
from . import commands
from .decoder import NatNetDecodeError, decode_packet
from .messages import (
    NAT_FRAMEOFDATA,
    FrameOfData,
    ModelDefinitions,
    NatNetVersion,
    Response,
    ServerInfo,
)
from .recording import NatNetRecorder

log = logging.getLogger(__name__)

RECV_BUFFER_BYTES: Final = 1 << 20
MAX_DATAGRAM: Final = 65536 + 4


@dataclass(frozen=True, slots=True)
class NatNetSourceConfig:
    server: str
    command_port: int
    mode: Literal["multicast", "unicast"]
    group: str
    data_port: int
    iface: str
    up: Literal["y", "z"]
    rate_min_hz: float
    rate_max_hz: float
    version: NatNetVersion | None  # None = auto
    keepalive_s: float
    retry_s: float
    reconnect_s: float
    rate_window_s: float
    record: str | None

    @classmethod
    def from_url(cls, url: DriverUrl) -> NatNetSourceConfig:
        server = url.host or "127.0.0.1"
        try:
            server_ip = ipaddress.IPv4Address(socket.gethostbyname(server))
        except (OSError, ValueError) as exc:
            raise DriverUrlError(f"{url.raw!r}: cannot resolve server {server!r} ({exc})") from exc
        mode = url.param("mode", "multicast") or "multicast"
        if mode not in ("multicast", "unicast"):
            raise DriverUrlError(f"{url.raw!r}: mode must be multicast or unicast, not {mode!r}")
        up = (url.param("up", "z") or "z").lower()
        if up not in ("y", "z"):
            raise DriverUrlError(f"{url.raw!r}: up must be y or z, not {up!r}")
        group = url.param("group", "239.255.42.99") or "239.255.42.99"
        try:
            if not ipaddress.IPv4Address(group).is_multicast:
                raise ValueError("not a multicast address")
        except ValueError as exc:
            raise DriverUrlError(f"{url.raw!r}: group {group!r}: {exc}") from exc
        iface = url.param("iface") or ("127.0.0.1" if server_ip.is_loopback else "0.0.0.0")
        try:
            ipaddress.IPv4Address(iface)
        except ValueError as exc:
            raise DriverUrlError(f"{url.raw!r}: iface {iface!r} is not an IPv4 address") from exc
        vtext = url.param("version", "auto") or "auto"
        try:
            version = None if vtext == "auto" else NatNetVersion.parse(vtext)
        except ValueError as exc:
            raise DriverUrlError(f"{url.raw!r}: {exc}") from exc
        rate_min = url.param_float("rate_min_hz", 80.0)
        rate_max = url.param_float("rate_max_hz", 400.0)
        if not 0 <= rate_min <= rate_max:
            raise DriverUrlError(f"{url.raw!r}: need 0 <= rate_min_hz <= rate_max_hz")
        return cls(
            server=str(server_ip),
            command_port=url.port or 1510,
            mode=mode,  # type: ignore[arg-type]
            group=group,
            data_port=url.param_int("data_port", 1511),
            iface=iface,
            up=up,  # type: ignore[arg-type]
            rate_min_hz=rate_min,
            rate_max_hz=rate_max,
            version=version,
            keepalive_s=url.param_float("keepalive_s", 1.0),
            retry_s=url.param_float("retry_s", 1.0),
            reconnect_s=url.param_float("reconnect_s", 3.0),
            rate_window_s=url.param_float("rate_window_s", 1.0),
            record=url.param("record"),
        )


@dataclass(frozen=True, slots=True)
class BodyStatus:
    body_id: int
    name: str
    age_s: float | None  # since last seen with tracking valid (None: never)
    tracking_valid: bool


@dataclass(frozen=True, slots=True)
class NatNetStats:
    """A snapshot of the client's statistics (see :meth:`NatNetSource.natnet_stats`)."""

    version: str | None
    server_app: str | None
    clock_frequency_hz: float | None
    frames: int
    dropped: int  # latest-only slot overwritten before delivery
    frame_gaps: int  # frame numbers skipped by the stream (lost on the network or by the server)
    decode_errors: int
    last_error: str
    frames_without_version: int
    rate_hz: float
    rate_in_window: bool
    last_latency_s: float | None
    bad_poses: int  # tracked bodies delivered as not tracked: non-finite or non-unit pose
    bad_latencies: int  # frames whose system latency was implausible, taken as 0
    model_requests: int
    model_updates: int
    keepalives_sent: int
    connects_sent: int
    bodies: tuple[BodyStatus, ...]


QUAT_NORM_TOLERANCE = 0.01
"""How far from 1 a tracked body's quaternion norm may be (Motive's are unit to float32 precision)."""
MAX_LATENCY_S = 1.0
"""The longest system latency taken from a frame [s] (Motive reports a few ms)."""


def plausible_pose(pos: tuple[float, ...], quat: tuple[float, ...]) -> bool:
    """A pose the tracker may take: finite, with a unit quaternion (within :data:`QUAT_NORM_TOLERANCE`)."""
    x, y, z = pos
    qx, qy, qz, qw = quat
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    return math.isfinite(x + y + z) and abs(n2 - 1.0) <= 2 * QUAT_NORM_TOLERANCE  # n² − 1 ≈ 2 (n − 1); NaN: False


def yup_to_zup(
    pos: tuple[float, float, float], quat: tuple[float, float, float, float]
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Motive Y-up → world Z-up (+90° about x, applied to the world and the body axes)."""
    x, y, z = pos
    qx, qy, qz, qw = quat
    return (x, -z, y), (qx, -qz, qy, qw)


class NatNetSource(MocapSource):
    """NatNet client (multicast or unicast) delivering the latest :class:`MocapFrame`."""

    scheme = "natnet"

    def __init__(self, url: DriverUrl, ctx: DriverContext) -> None:
        super().__init__(url, ctx)
        self.config = NatNetSourceConfig.from_url(url)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._recorder: NatNetRecorder | None = None
        self._slot: MocapFrame | None = None
        self._fresh = threading.Event()  # set when a frame lands in the slot, cleared when it is taken
        # decoder state (receive thread)
        self._version: NatNetVersion | None = self.config.version
        self._clock_hz: float | None = None
        self.server_info: ServerInfo | None = None
        self.model_definitions: ModelDefinitions | None = None
        self._names: dict[int, str] = {}
        self._last_seen: dict[int, float] = {}
        self._last_valid: dict[int, bool] = {}
        self._arrivals: deque[float] = deque()
        self._last_frame_number: int | None = None
        self._last_latency: float | None = None
        self._last_rx = 0.0
        self._streaming = False
        self._rate_ok = True
        self._last_error_log = -1e9
        self._model_requested_at = -1e9
        self._bitstream_pending_until = -1e9
        self._model_answered_at = -1e9
        self._prev_models_changed = False
        # counters
        self.frame_gaps = 0
        self.frames_without_version = 0
        self.model_requests = 0
        self.model_updates = 0
        self.keepalives_sent = 0
        self.connects_sent = 0
        self.bad_poses = 0  # tracked bodies with a non-finite or non-unit pose, delivered as not tracked
        self.bad_latencies = 0  # frames whose system latency was outside [0, MAX_LATENCY_S], taken as 0
        self.last_response: Response | None = None

    # ------------------------------------------------------------------ lifetime
    def _open(self) -> None:
        cfg = self.config
        cmd = data = None
        try:
            cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            with contextlib.suppress(OSError):
                cmd.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            cmd.bind((cfg.iface, 0))
            if cfg.mode == "multicast":
                data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                if hasattr(socket, "SO_REUSEPORT"):
                    with contextlib.suppress(OSError):
                        data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
                with contextlib.suppress(OSError):
                    data.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
                # Linux: bind the group (a unicast-IP bind receives no multicast); Windows: the interface.
                data.bind((cfg.group if sys.platform.startswith("linux") else cfg.iface, cfg.data_port))
                mreq = socket.inet_aton(cfg.group) + socket.inet_aton(cfg.iface)
                data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            if cfg.record:
                path = Path(cfg.record)
                if not path.is_absolute() and self.ctx.run_dir is not None:
                    path = Path(self.ctx.run_dir) / path
                self._recorder = NatNetRecorder(path)
        except OSError as exc:
            for s in (cmd, data):
                if s is not None:
                    s.close()
            raise DriverError(f"natnet: cannot open sockets for {self.url.raw!r}: {exc}") from exc
        self._cmd, self._data = cmd, data
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet-rx", daemon=True)
        self._thread.start()
        log.info(
            "natnet: %s client for %s:%d (%s, up=%s, version=%s)",
            cfg.mode,
            cfg.server,
            cfg.command_port,
            f"group {cfg.group}:{cfg.data_port} on {cfg.iface}" if cfg.mode == "multicast" else "unicast",
            cfg.up,
            cfg.version or "auto",
        )

    def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():  # pragma: no cover - select() wakes every 50 ms
                log.warning("natnet: receive thread did not stop")
            self._thread = None
        cmd = self._cmd
        if cmd is not None and self.config.mode == "unicast":
            with contextlib.suppress(OSError):
                cmd.sendto(commands.disconnect(), (self.config.server, self.config.command_port))
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()
        self._cmd = self._data = None
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None

    pushes_frames = True

    def _poll(self) -> MocapFrame | None:
        with self._lock:
            frame, self._slot = self._slot, None
            self._fresh.clear()
        return frame

    def wait_frame(self, timeout_s: float, after_s: float = -math.inf) -> float | None:
        clock = self.ctx.clock
        end = clock.now() + max(0.0, timeout_s)
        while self._fresh.wait(max(0.0, end - clock.now())):
            with self._lock:
                frame = self._slot
                if frame is not None and frame.t_s > after_s:
                    return frame.t_s
                self._fresh.clear()  # the waiting frame is too old: wait for the receive thread's next one
        return None

    # ------------------------------------------------------------------ public state
    @property
    def version(self) -> NatNetVersion | None:
        return self._version

    @property
    def body_names(self) -> dict[int, str]:
        with self._lock:
            return dict(self._names)

    def body_age_s(self, body_id: int) -> float | None:
        """Seconds since ``body_id`` was last received with tracking valid (None if never)."""
        with self._lock:
            t = self._last_seen.get(body_id)
        return None if t is None else self.ctx.clock.now() - t

    def rate_hz(self) -> float:
        now = self.ctx.clock.now()
        with self._lock:
            return self._rate_locked(now)

    def natnet_stats(self) -> NatNetStats:
        now = self.ctx.clock.now()
        with self._lock:
            bodies = tuple(
                BodyStatus(
                    bid,
                    self._names.get(bid, ""),
                    (now - self._last_seen[bid]) if bid in self._last_seen else None,
                    self._last_valid.get(bid, False),
                )
                for bid in sorted(set(self._last_valid) | set(self._names))
            )
            rate = self._rate_locked(now)
        info = self.server_info
        return NatNetStats(
            version=str(self._version) if self._version else None,
            server_app=info.app_name if info else None,
            clock_frequency_hz=self._clock_hz,
            frames=self.stats.received,
            dropped=self.stats.dropped,
            frame_gaps=self.frame_gaps,
            decode_errors=self.stats.decode_errors,
            last_error=self.stats.last_error,
            frames_without_version=self.frames_without_version,
            rate_hz=rate,
            rate_in_window=self._rate_ok,
            last_latency_s=self._last_latency,
            bad_poses=self.bad_poses,
            bad_latencies=self.bad_latencies,
            model_requests=self.model_requests,
            model_updates=self.model_updates,
            keepalives_sent=self.keepalives_sent,
            connects_sent=self.connects_sent,
            bodies=bodies,
        )

    def send_request(self, command: str) -> None:
        """Send a NAT_REQUEST command string (e.g. ``"FrameRate"``); the answer lands in
        :attr:`last_response`."""
        self._send(commands.request(command))

    # ------------------------------------------------------------------ receive thread
    def _rate_locked(self, now: float) -> float:
        window = self.config.rate_window_s
        arr = self._arrivals
        while arr and arr[0] < now - window:
            arr.popleft()
        # (n - 1) intervals since the oldest arrival in the window: exact at start-up, and decays
        # towards 0 when the stream stops (``now`` keeps growing).
        if len(arr) < 2 or now <= arr[0]:
            return 0.0
        return (len(arr) - 1) / (now - arr[0])

    def _send(self, datagram: bytes) -> None:
        cmd = self._cmd
        if cmd is None:
            return
        try:
            cmd.sendto(datagram, (self.config.server, self.config.command_port))
        except OSError as exc:  # e.g. ICMP port unreachable reported on a later send
            log.debug("natnet: send failed: %s", exc)

    def _request_models(self, now: float) -> None:
        self._send(commands.request_modeldef())
        self.model_requests += 1
        self._model_requested_at = now

    def receive_thread_ids(self) -> list[int]:
        t = self._thread
        return [t.native_id] if t is not None and t.is_alive() and t.native_id is not None else []

    def _run(self) -> None:
        cfg = self.config
        clock = self.ctx.clock
        socks = [s for s in (self._cmd, self._data) if s is not None]
        last_connect = last_keepalive = last_rate_check = -1e9
        start = clock.now()
        self._last_rx = start
        while not self._stop.is_set():
            now = clock.now()
            # connect until the server answers; in unicast, reconnect when the stream stops
            need_connect = self.server_info is None or (
                cfg.mode == "unicast" and self._streaming and now - self._last_rx > cfg.reconnect_s
            )
            if need_connect and now - last_connect >= cfg.retry_s:
                self._send(commands.connect())
                self.connects_sent += 1
                last_connect = now
            if (
                self.server_info is not None
                and self.model_definitions is None
                and now - self._model_requested_at >= cfg.retry_s
            ):
                self._request_models(now)
            if cfg.mode == "unicast" and self.server_info is not None and now - last_keepalive >= cfg.keepalive_s:
                self._send(commands.keepalive())
                self.keepalives_sent += 1
                last_keepalive = now
            if now - last_rate_check >= cfg.rate_window_s:
                last_rate_check = now
                self._check_rate(now, start)
            try:
                readable, _, _ = select.select(socks, [], [], 0.05)
            except (OSError, ValueError) as exc:  # sockets closed under us
                if not self._stop.is_set():
                    log.error("natnet: receive loop stopped: %s", exc)
                break
            for s in readable:
                try:
                    blob, addr = s.recvfrom(MAX_DATAGRAM)
                except OSError:  # e.g. ECONNREFUSED from a previous send
                    continue
                try:
                    self._on_datagram(blob, addr, s)
                except Exception as exc:  # a bug must not kill the stream: count, log, go on
                    self.stats.decode_errors += 1
                    self.stats.last_error = f"internal error: {exc!r}"
                    log.exception("natnet: error handling a datagram from %s:%d", addr[0], addr[1])

    def _check_rate(self, now: float, start: float) -> None:
        cfg = self.config
        with self._lock:
            rate = self._rate_locked(now)
        if not self._streaming and now - start < 2 * cfg.rate_window_s:
            return  # give the server time to answer before complaining
        ok = cfg.rate_min_hz <= rate <= cfg.rate_max_hz
        if ok != self._rate_ok:
            if ok:
                log.info("natnet: frame rate back in [%.0f, %.0f] Hz: %.1f Hz", cfg.rate_min_hz, cfg.rate_max_hz, rate)
            else:
                log.warning(
                    "natnet: frame rate %.1f Hz outside [%.0f, %.0f] Hz (%s)",
                    rate,
                    cfg.rate_min_hz,
                    cfg.rate_max_hz,
                    "no frames" if rate == 0 else "check Motive's streaming rate and the network",
                )
            self._rate_ok = ok

    def _on_datagram(self, blob: bytes, addr: tuple[str, int], sock: socket.socket) -> None:
        clock = self.ctx.clock
        now = clock.now()
        if self._recorder is not None:
            dst = (self.config.group, self.config.data_port) if sock is self._data else sock.getsockname()
            self._recorder.record(now, blob, (addr[0], addr[1]), (dst[0], dst[1]))
        if sock is self._cmd and addr[0] != self.config.server:
            return  # only the server talks on the command socket
        self._last_rx = now
        is_frame = len(blob) >= 2 and blob[0] == NAT_FRAMEOFDATA and blob[1] == 0
        if is_frame and (self._version is None or now < self._bitstream_pending_until):
            self.frames_without_version += 1
            return
        try:
            msg = decode_packet(blob, self._version or NatNetVersion(0, 0), self._clock_hz)
        except NatNetDecodeError as exc:
            self.stats.decode_errors += 1
            self.stats.last_error = str(exc)
            if now - self._last_error_log > 5.0:
                self._last_error_log = now
                log.warning("natnet: dropped a malformed datagram from %s:%d: %s", addr[0], addr[1], exc)
            return
        if isinstance(msg, FrameOfData):
            self._on_frame(msg, now)
        elif isinstance(msg, ServerInfo):
            self._on_server_info(msg)
        elif isinstance(msg, ModelDefinitions):
            names = msg.rigid_body_names()
            with self._lock:
                self._names = names
            self.model_definitions = msg
            self.model_updates += 1
            self._model_answered_at = now
            log.info("natnet: model definitions: %s", ", ".join(f"{i}={n}" for i, n in sorted(names.items())) or "none")
        elif isinstance(msg, Response):
            self.last_response = msg
            if msg.text and msg.text.startswith("Bitstream,"):
                self._on_bitstream(msg.text)

    def _on_server_info(self, info: ServerInfo) -> None:
        first = self.server_info is None
        self.server_info = info
        if self.config.version is None and info.version.known:
            if self._version != info.version:
                log.info("natnet: server %s speaks NatNet %s", info.app_name, info.version)
            self._version = info.version
            if first and info.version >= NatNetVersion(4, 0):
                # NatNet 4 servers can stream another bitstream than their own version (set by a
                # unicast client): ask for the current one, as the SDK samples do, and hold frames
                # back until it answers (or retry_s passes).
                self._send(commands.request("Bitstream"))
                self._bitstream_pending_until = self.ctx.clock.now() + self.config.retry_s
        if info.clock_frequency_hz:
            self._clock_hz = float(info.clock_frequency_hz)
        cfg = self.config
        mismatch = (info.multicast_group, info.data_port) != (cfg.group, cfg.data_port) or not info.multicast
        if first and cfg.mode == "multicast" and info.multicast_group is not None and mismatch:
            log.warning(
                "natnet: server streams %s to %s:%s but this client listens on %s:%d",
                "multicast" if info.multicast else "unicast",
                info.multicast_group,
                info.data_port,
                cfg.group,
                cfg.data_port,
            )

    def _on_bitstream(self, text: str) -> None:
        """A ``"Bitstream,M.m.b.r"`` answer: the version the server currently streams."""
        try:
            v = NatNetVersion.parse(text.split(",", 1)[1])
        except ValueError:
            log.warning("natnet: cannot parse the Bitstream answer %r", text)
            return
        self._bitstream_pending_until = -1e9
        if self.config.version is None and v.known and v != self._version:
            log.info("natnet: server streams bitstream %s", v)
            self._version = v

    @classmethod
    def check_url(cls, url: DriverUrl) -> None:
        NatNetSourceConfig.from_url(url)

    def quality_counters(self) -> dict[str, int]:
        return {
            "frame_gaps": self.frame_gaps,
            "frames_without_version": self.frames_without_version,
            "bad_poses": self.bad_poses,
            "bad_latencies": self.bad_latencies,
        }

    def _on_frame(self, f: FrameOfData, now: float) -> None:
        self.stats.received += 1
        self._streaming = True
        yup = self.config.up == "y"
        names = self._names
        bodies = []
        unknown = False
        for rb in f.rigid_bodies:
            pos, quat = yup_to_zup(rb.pos_m, rb.quat_xyzw) if yup else (rb.pos_m, rb.quat_xyzw)
            name = names.get(rb.id)
            if name is None:
                unknown = True
                name = ""
            valid = rb.tracking_valid
            if valid and not plausible_pose(pos, quat):
                valid = False
                self.bad_poses += 1
                self.stats.last_error = f"rigid body {rb.id}: pose {pos} {quat} is not finite or not a unit quaternion"
            bodies.append(RigidBodyPose(rb.id, pos, quat, valid, rb.mean_error_m, name))
        latency = f.system_latency_s
        if latency is not None and not 0.0 <= latency <= MAX_LATENCY_S:  # NaN too
            self.bad_latencies += 1
            self.stats.last_error = f"frame {f.frame_number}: system latency {latency!r} s taken as 0"
            latency = None
        frame = MocapFrame(now, f.frame_number, tuple(bodies), latency if latency is not None else 0.0)
        last = self._last_frame_number
        if last is not None and f.frame_number > last + 1:
            self.frame_gaps += f.frame_number - last - 1
        self._last_frame_number = f.frame_number
        self._last_latency = latency
        with self._lock:
            if self._slot is not None:
                self.stats.dropped += 1
            self._slot = frame
            self._fresh.set()
            self._arrivals.append(now)
            for b in bodies:
                self._last_valid[b.body_id] = b.tracking_valid
                if b.tracking_valid:
                    self._last_seen[b.body_id] = now
        # Models changed: request on the rising edge of the bit; while it stays set, again when the
        # request seems lost (0.5 s unanswered) or at most once a second.
        since = now - self._model_requested_at
        outstanding = self._model_requested_at > self._model_answered_at
        changed = f.tracked_models_changed
        rising = changed and not self._prev_models_changed
        self._prev_models_changed = changed
        if changed and (rising or since >= (0.5 if outstanding else 1.0)):
            log.info("natnet: tracked models changed: requesting model definitions")
            self._request_models(now)
        elif unknown and self.model_definitions is not None and since >= 2.0:
            log.info("natnet: a rigid body has no name: requesting model definitions")
            self._request_models(now)
