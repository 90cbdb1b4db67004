"""CAN transports over python-can, frames from ``config/ftcc.dbc`` (see :mod:`drivers.can_codec`).

URLs (the interface is chosen by the scheme)::

    can+socketcand://HOST:PORT?channel=vcan0   python-can's socketcand client (a socketcand daemon on
                                               the robot, or sim_backends.socketcand_broker in CI)
    can+socketcan://can0                       Linux SocketCAN (the lab)
    can+virtual://bus0                         python-can's in-process virtual bus (tests)

Query options: ``node=N`` (1..15, default 1 + the vehicle index), ``lost_after=3``, ``heartbeat_s=1.0``,
``dbc=PATH`` (default the repo's config/ftcc.dbc), ``bitrate=N`` (socketcan only, informative).

Every frame sent and received for this vehicle is appended to ``<run_dir>/can.log`` in candump's log
format (python-can's CanutilsLogWriter; time = run clock), readable by ``can.LogReader`` and
``cantools decode -m 0x7F0 config/ftcc.dbc``. Frames of other nodes on a shared bus are ignored
(counted in ``ignored``); a frame of this node that does not decode is a decode error.
"""

from __future__ import annotations

import logging
import socket
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import can

from ground_station.messages import Heartbeat, LinkCommand, LinkReport

from .background_io import BackgroundWriter, acquire_shared, release_shared
from .base import DriverContext, DriverError, Liveness, Transport
from .can_codec import CanCodec, CanFrame
from .codec import DecodeError
from .url import DriverUrl, DriverUrlError

log = logging.getLogger(__name__)

INTERFACES = {"can+socketcand": "socketcand", "can+socketcan": "socketcan", "can+virtual": "virtual"}
MAX_FRAMES_PER_POLL = 4096


# ------------------------------------------------------------------------------------------ options


@dataclass(frozen=True, slots=True)
class CanOptions:
    interface: str
    channel: str
    host: str
    port: int | None
    node: int | None
    lost_after: int
    heartbeat_s: float
    dbc: Path | None

    @classmethod
    def from_url(cls, url: DriverUrl) -> CanOptions:
        interface = INTERFACES.get(url.scheme)
        if interface is None:
            raise DriverUrlError(f"{url.raw!r}: CAN scheme is one of {', '.join(INTERFACES)}")
        if interface == "socketcand":
            if url.port is None:
                raise DriverUrlError(f"{url.raw!r}: socketcand needs HOST:PORT")
            channel = url.param("channel", "can0") or "can0"
        else:
            channel = url.param("channel") or url.host or ("bus0" if interface == "virtual" else "can0")
        node = url.param("node")
        dbc = url.param("dbc")
        return cls(
            interface=interface,
            channel=channel,
            host=url.host or "127.0.0.1",
            port=url.port,
            node=None if node is None else url.param_int("node", 0),
            lost_after=url.param_int("lost_after", 3),
            heartbeat_s=url.param_float("heartbeat_s", 1.0),
            dbc=Path(dbc) if dbc else None,
        )

    def open_bus(self) -> can.BusABC:
        """Open the python-can bus. A socketcand daemon that is not there fails at once (python-can's
        own client would retry for 10 s)."""
        if self.interface == "socketcand":
            assert self.port is not None
            try:
                probe = socket.create_connection((self.host, self.port), timeout=2.0)
            except OSError as exc:
                raise DriverError(f"socketcand {self.host}:{self.port} is not reachable: {exc}") from exc
            probe.close()
            return can.Bus(interface="socketcand", channel=self.channel, host=self.host, port=self.port, tcp_tune=True)
        return can.Bus(interface=self.interface, channel=self.channel)


def to_message(frame: CanFrame, t_s: float, channel: str, is_rx: bool) -> can.Message:
    return can.Message(
        timestamp=t_s,
        arbitration_id=frame.arbitration_id,
        data=frame.data,
        is_extended_id=frame.is_extended_id,
        channel=channel,
        is_rx=is_rx,
    )


def from_message(msg: can.Message) -> CanFrame:
    return CanFrame(msg.arbitration_id, bytes(msg.data), bool(msg.is_extended_id))


# ------------------------------------------------------------------------------------------ log


class CanLog:
    """One candump-format log per path, shared by every CAN link of the process (a background
    thread writes it, so a disk stall never blocks the tick; the file closes with its last user)."""

    def __init__(self, path: Path, channel: str) -> None:
        self.path = path
        self._file: BackgroundWriter | None = acquire_shared(path, text=True)
        self.writer = can.CanutilsLogWriter(self._file, channel=channel)  # type: ignore[arg-type]

    def write(self, msg: can.Message) -> None:
        if self._file is not None:
            self.writer.on_message_received(msg)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file = None  # the shared file is not the CanutilsLogWriter's to close
            release_shared(self.path)


# ------------------------------------------------------------------------------------------ liveness


# ------------------------------------------------------------------------------------------ transport


class CanTransport(Transport):
    """Ground-station end of the CAN link to one vehicle (node)."""

    scheme = "can+socketcand"

    def __init__(self, url: DriverUrl, vehicle: str, ctx: DriverContext) -> None:
        super().__init__(url, vehicle, ctx)
        if ctx.codec is None:
            raise DriverError(f"CAN transport for {vehicle}: no codec context")
        self.options = CanOptions.from_url(url)
        try:
            self.codec = CanCodec(ctx.codec, node=self.options.node, dbc=self.options.dbc)
        except ValueError as exc:
            raise DriverUrlError(f"{url.raw!r}: {exc}") from exc
        self.liveness = Liveness(f"can[{vehicle}]", self.options.heartbeat_s, self.options.lost_after)
        self._bus: can.BusABC | None = None
        self._log: CanLog | None = None
        self._next_heartbeat_s = 0.0
        self._hb_seq = 0
        self.ignored = 0

    @property
    def node(self) -> int:
        return self.codec.node

    def _open(self) -> None:
        try:
            self._bus = self.options.open_bus()
        except (can.CanError, OSError, ValueError, TimeoutError) as exc:
            raise DriverError(f"can[{self.vehicle}]: cannot open {self.url.raw}: {exc}") from exc
        if self.ctx.run_dir is not None:
            self._log = CanLog(Path(self.ctx.run_dir) / "can.log", self.options.channel)
        now = self.ctx.clock.now()
        self.liveness.start(now)
        self._next_heartbeat_s = now
        self._heartbeat_if_due(now)
        log.info("can[%s]: %s node %d", self.vehicle, self.url.raw, self.node)

    def _close(self) -> None:
        try:
            if self._bus is not None:
                self._bus.shutdown()
        finally:
            self._bus = None
            if self._log is not None:
                self._log.close()
                self._log = None

    def _transmit(self, frames: list[CanFrame]) -> None:
        bus = self._bus
        if bus is None:
            return
        now = self.ctx.clock.now()
        for f in frames:
            msg = to_message(f, now, self.options.channel, is_rx=False)
            try:
                bus.send(msg, timeout=0.0)
            except (can.CanError, OSError) as exc:
                self.stats.dropped += 1
                self.stats.last_error = f"send: {exc}"
                continue
            if self._log is not None:
                self._log.write(msg)

    def _send(self, command: LinkCommand) -> None:
        self._transmit(self.codec.command_frames(command))

    def send_raw(self, frame: CanFrame) -> None:
        """Send one frame as it is (fault injection in tests)."""
        self._transmit([frame])

    def _heartbeat_if_due(self, now: float) -> None:
        if now + 1e-9 >= self._next_heartbeat_s:
            self._hb_seq = (self._hb_seq + 1) & 0xFF
            self._transmit([self.codec.gs_heartbeat_frame(self._hb_seq)])
            self._next_heartbeat_s = now + self.options.heartbeat_s

    def _poll(self) -> list[LinkReport]:
        bus = self._bus
        out: list[LinkReport] = []
        if bus is None:
            return out
        now = self.ctx.clock.now()
        for _ in range(MAX_FRAMES_PER_POLL):
            try:
                msg = bus.recv(timeout=0.0)
            except (can.CanError, OSError) as exc:
                self.stats.last_error = f"recv: {exc}"
                break
            if msg is None:
                break
            if msg.is_error_frame or msg.is_remote_frame:
                self.ignored += 1
                continue
            frame = from_message(msg)
            if not self.codec.is_uplink_from_me(frame):
                self.ignored += 1
                continue
            if self._log is not None:
                self._log.write(_restamp(msg, now, self.options.channel))
            try:
                report = self.codec.report_from_frame(frame, now)
            except DecodeError as exc:
                self.stats.decode_errors += 1
                self.stats.last_error = str(exc)
                continue
            if report is None:
                continue
            if isinstance(report, Heartbeat):
                self.liveness.beat(now)
            out.append(replace(report, t_s=now))
        self._heartbeat_if_due(now)
        self.liveness.update(now)
        if self._log is not None:
            self._log.flush()
        return out

    def link_alive(self, now_s: float) -> bool:
        return self.liveness.alive(now_s)

    @property
    def lost(self) -> bool:
        return self.liveness.lost


def _restamp(msg: can.Message, t_s: float, channel: Any) -> can.Message:
    return can.Message(
        timestamp=t_s,
        arbitration_id=msg.arbitration_id,
        data=msg.data,
        is_extended_id=msg.is_extended_id,
        channel=channel,
        is_rx=True,
        dlc=msg.dlc,
    )
