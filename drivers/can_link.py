"""CAN transports over python-can, frames from ``config/ftcc.dbc`` (see :mod:`drivers.can_codec`).

URLs (the interface is chosen by the scheme)::

    can+socketcand://HOST:PORT?channel=vcan0   a socketcand client (drivers.can_bus.SocketcandClient) to a
                                               socketcand daemon on the robot, or to
                                               sim_backends.socketcand_broker in CI; reconnects by itself
    can+socketcan://can0                       Linux SocketCAN (the lab)
    can+virtual://bus0                         python-can's in-process virtual bus (tests)

Query options: ``node=N`` (1..15, default 1 + the vehicle index), ``lost_after=3``, ``heartbeat_s=1.0``,
``share=true`` (socketcand: the ground station's links to one daemon's channel share one connection,
:class:`drivers.can_bus.SharedSocketcand`; ``false``: a connection of its own),
``dbc=PATH`` (default the repo's config/ftcc.dbc), ``bitrate=N`` (socketcan only, informative).

Every frame sent and received for this vehicle is appended to ``<run_dir>/can.log`` in candump's log
format (python-can's CanutilsLogWriter; time = run clock), readable by ``can.LogReader`` and
``cantools decode -m 0x7F0 config/ftcc.dbc``. Frames of other nodes on a shared bus are ignored
(counted in ``ignored``); a frame of this node that does not decode is a decode error.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection
from dataclasses import dataclass, replace
from pathlib import Path

import can

from ground_station.clock import Clock
from ground_station.messages import Heartbeat, LinkCommand, LinkReport

from .background_io import BackgroundWriter, acquire_shared, release_shared
from .base import DriverContext, DriverError, LinkStats, Liveness, Transport
from .can_bus import CanPort, LinkEvent, SocketcandClient, filters_of, shared_socketcand
from .can_codec import CanCodec, CanFrame
from .codec import CodecContext
from .url import DriverUrl, DriverUrlError

log = logging.getLogger(__name__)

INTERFACES = {"can+socketcand": "socketcand", "can+socketcan": "socketcan", "can+virtual": "virtual"}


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
    share: bool = True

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
            share=url.param_bool("share", True) if interface == "socketcand" else False,
        )

    @property
    def reconnects(self) -> bool:
        """A socketcand connection is reopened when it fails (a kernel or virtual bus has no connection)."""
        return self.interface == "socketcand"

    def open_bus(self, accept_ids: Collection[int] = (), shared: bool = False) -> can.BusABC:
        """Open the bus; a socketcand daemon that is not there or does not answer fails within
        :data:`drivers.can_bus.CONNECT_TIMEOUT_S`.

        Over socketcand the connection takes only the standard ids ``accept_ids`` (all if empty):
        python-can's ``can_filters``, applied by :class:`SocketcandClient` to a frame's id before it
        converts the frame, and counted. Kernel and virtual buses get no filters: their refusals
        would not be counted, and :meth:`CanPort.receive` counts every foreign frame it drops.
        ``shared`` (and ``share`` in the URL, the default): the ground station's links to one
        daemon's channel share one connection (:class:`drivers.can_bus.SharedSocketcand`)."""
        if self.interface == "socketcand":
            assert self.port is not None
            if shared and self.share:
                return shared_socketcand(self.channel, self.host, self.port, accept_ids)
            filters = filters_of(accept_ids)
            return SocketcandClient(channel=self.channel, host=self.host, port=self.port, can_filters=filters)
        return can.Bus(interface=self.interface, channel=self.channel)

    def make_port(
        self,
        name: str,
        stats: LinkStats,
        clock: Clock | None,
        on_event: Callable[[LinkEvent], None] | None = None,
        accept_ids: Collection[int] = (),
        shared: bool = False,
    ) -> CanPort:
        """This node's :class:`~drivers.can_bus.CanPort` on the bus (not yet open), taking ``accept_ids``
        (``shared``: see :meth:`open_bus`)."""
        ids = frozenset(accept_ids)
        return CanPort(
            name,
            lambda: self.open_bus(ids, shared),
            self.channel,
            stats,
            clock,
            reconnect=self.reconnects,
            on_event=on_event,
        )


# ------------------------------------------------------------------------------------------ log


class CanLog:
    """One candump-format log per path, shared by every CAN link of the process (a background
    thread writes it, so a disk stall never blocks the tick; the file closes with its last user).

    Data frames are written by :meth:`write_frame`, the line python-can's ``CanutilsLogWriter`` writes
    for them (a test holds the two equal) without building a ``can.Message`` for it: a real-time tick
    logs every frame it sends (both ways side by side: ``python -m tools.bench.can_path_ab``). Anything
    else (:meth:`write`) goes through python-can's writer."""

    def __init__(self, path: Path, channel: str) -> None:
        self.path = path
        self._file: BackgroundWriter | None = acquire_shared(path, text=True)
        self.writer = can.CanutilsLogWriter(self._file, channel=channel)  # type: ignore[arg-type]
        # the channel as CanutilsLogWriter writes it (a bare number as "canN")
        self._channel_text = f"can{channel}" if channel.isdigit() else channel

    def write(self, msg: can.Message) -> None:
        if self._file is not None:
            self.writer.on_message_received(msg)

    def write_frame(self, frame: CanFrame, t_s: float, is_rx: bool) -> None:
        """A data frame of this port's channel (``CanPort.channel``), stamped ``t_s``."""
        if self._file is None:
            return
        w = self.writer
        if w.last_timestamp is None:
            w.last_timestamp = t_s
        t = w.last_timestamp if t_s < w.last_timestamp else t_s  # its clamp to the first time stamp
        channel = self._channel_text
        ident = f"{frame.arbitration_id:08X}" if frame.is_extended_id else f"{frame.arbitration_id:03X}"
        self._file.write(f"({t:f}) {channel} {ident}#{frame.data.hex().upper()}{' R' if is_rx else ' T'}\n")

    def close(self) -> None:
        if self._file is not None:
            self._file = None  # the shared file is not the CanutilsLogWriter's to close
            release_shared(self.path)


# ------------------------------------------------------------------------------------------ transport


class CanTransport(Transport):
    """Ground-station end of the CAN link to one vehicle (node).

    Over socketcand the connection is watched: when it is lost (daemon or broker restarted) the link
    is down at once (``link_alive`` false, ``stats.connected`` false, a ``link_lost`` event), a
    background thread reconnects with backoff (a ``link_reconnected`` event), and the link is alive
    again with the vehicle's next heartbeat. Sends never wait for any of it; while the link is down
    they are counted as dropped.
    """

    scheme = "can+socketcand"

    @classmethod
    def check_url(cls, url: DriverUrl, codec: CodecContext) -> None:
        cls._codec(url, CanOptions.from_url(url), codec)

    @staticmethod
    def _codec(url: DriverUrl, options: CanOptions, codec: CodecContext) -> CanCodec:
        try:
            return CanCodec(codec, node=options.node, dbc=options.dbc)
        except (ValueError, OSError) as exc:  # a node id out of range, a DBC that cannot be read or lacks a frame
            raise DriverUrlError(f"{url.raw!r}: {exc}") from exc

    def __init__(self, url: DriverUrl, vehicle: str, ctx: DriverContext) -> None:
        super().__init__(url, vehicle, ctx)
        if ctx.codec is None:
            raise DriverError(f"CAN transport for {vehicle}: no codec context")
        self.options = CanOptions.from_url(url)
        self.codec = self._codec(url, self.options, ctx.codec)
        self.liveness = Liveness(f"can[{vehicle}]", self.options.heartbeat_s, self.options.lost_after)
        self.port = self.options.make_port(
            f"can[{vehicle}]", self.stats, ctx.clock, self._on_link_event, accept_ids=self.codec.uplink_ids, shared=True
        )
        self._log: CanLog | None = None
        self._next_heartbeat_s = 0.0
        self._hb_seq = 0

    @property
    def node(self) -> int:
        return self.codec.node

    @property
    def ignored(self) -> int:
        return self.port.ignored

    def _open(self) -> None:
        try:
            self.port.open()
        except DriverError as exc:
            raise DriverError(f"can[{self.vehicle}]: cannot open {self.url.raw}: {exc.__cause__ or exc}") from exc
        if self.ctx.run_dir is not None:
            self._log = self.port.log = CanLog(Path(self.ctx.run_dir) / "can.log", self.options.channel)
        now = self.ctx.clock.now()
        self.liveness.start(now)
        self._next_heartbeat_s = now
        self._heartbeat_if_due(now)
        log.info("can[%s]: %s node %d", self.vehicle, self.url.raw, self.node)

    def _close(self) -> None:
        try:
            self.port.close()
        finally:
            self.port.log = None
            if self._log is not None:
                self._log.close()
                self._log = None

    def _on_link_event(self, ev: LinkEvent) -> None:
        if not ev.up:
            self.liveness.update(ev.t_s, present=False)
        else:
            self._next_heartbeat_s = ev.t_s  # tell the vehicle at once that we are back
        if self.ctx.events is not None:
            if ev.up:
                self.ctx.events(ev.t_s, "link_reconnected", self.vehicle, level=3, transport="can",
                                attempts=ev.attempts, down_s=round(ev.down_s, 3))  # fmt: skip
            else:
                self.ctx.events(ev.t_s, "link_lost", self.vehicle, level=3, transport="can", cause=ev.detail)

    def _send(self, command: LinkCommand) -> None:
        self.port.transmit(self.codec.command_frames(command))

    def hold_writes(self) -> None:
        self.port.hold_writes()

    def release_writes(self) -> None:
        self.port.release_writes()

    def send_raw(self, frame: CanFrame) -> None:
        """Send one frame as it is (fault injection in tests)."""
        self.port.transmit([frame])

    def _heartbeat_if_due(self, now: float) -> None:
        if now + 1e-9 >= self._next_heartbeat_s:
            self._hb_seq = (self._hb_seq + 1) & 0xFF
            self.port.transmit([self.codec.gs_heartbeat_frame(self._hb_seq)])
            self._next_heartbeat_s = now + self.options.heartbeat_s

    def _poll(self) -> list[LinkReport]:
        now = self.ctx.clock.now()
        out: list[LinkReport] = []
        for report in self.port.receive(self.codec.is_uplink_from_me, lambda f: self.codec.report_from_frame(f, now)):
            if report is None:
                continue
            if isinstance(report, Heartbeat):
                self.liveness.beat(now)
            out.append(report if report.t_s == now else replace(report, t_s=now))  # decoded at `now` already
        self._heartbeat_if_due(now)
        self.liveness.update(now, present=self.port.connected)
        # can.log is written by its thread every BackgroundWriter.flush_s (0.1 s): no flush request
        # here, which would wake that thread at every poll and have it take the interpreter from the tick
        return out

    def link_alive(self, now_s: float) -> bool:
        """True while the connection (socketcand) is up and the vehicle's heartbeats arrive."""
        return self.port.connected and self.liveness.alive(now_s)

    @property
    def lost(self) -> bool:
        return self.liveness.lost
