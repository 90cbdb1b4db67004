"""In-memory medium for lockstep runs: real encoded bytes, no sockets.

``loopback://<vehicle>?codec=wire|mavlink|can`` — the ground station's :class:`LoopbackTransport`
and the simulated vehicle's :class:`LoopbackPort` share a :class:`LoopbackMedium` (owned by the run),
which holds, per vehicle, a bounded downlink FIFO (commands) and a bounded uplink FIFO (reports).
When a FIFO is full the oldest datagram is dropped and counted.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from ground_station.messages import LinkCommand, LinkReport

from .base import DriverContext, DriverError, LinkStats, Transport
from .codec import Codec, CodecContext, DecodeError
from .registry import make_codec
from .url import DriverUrl

DEFAULT_DEPTH = 256


@dataclass(slots=True)
class _Channel:
    down: deque[bytes] = field(default_factory=lambda: deque(maxlen=DEFAULT_DEPTH))
    up: deque[bytes] = field(default_factory=lambda: deque(maxlen=DEFAULT_DEPTH))
    down_dropped: int = 0
    up_dropped: int = 0
    connected: bool = True  # False simulates a cut link (both directions lose datagrams)

    def _enqueue(self, q: deque[bytes], data: bytes) -> int:
        """Queue ``data`` on ``q``; the datagrams lost (0 or 1): ``data`` itself while the link is cut,
        the oldest queued one when ``q`` is full."""
        if not self.connected:
            return 1
        full = len(q) == q.maxlen
        q.append(data)
        return 1 if full else 0

    def send_down(self, data: bytes) -> None:
        """Queue a datagram for the vehicle (lost while the link is cut; the oldest is dropped when full)."""
        self.down_dropped += self._enqueue(self.down, data)

    def send_up(self, data: bytes) -> None:
        """Queue a datagram for the ground station (lost while the link is cut; the oldest is dropped when full)."""
        self.up_dropped += self._enqueue(self.up, data)


class LoopbackMedium:
    """Named bidirectional datagram channels, one per vehicle."""

    def __init__(self) -> None:
        self._channels: dict[str, _Channel] = {}

    def channel(self, name: str) -> _Channel:
        ch = self._channels.get(name)
        if ch is None:
            ch = self._channels[name] = _Channel()
        return ch

    def set_connected(self, name: str, connected: bool) -> None:
        self.channel(name).connected = connected

    def push_down(self, name: str, data: bytes) -> None:
        self.channel(name).send_down(data)

    def push_up(self, name: str, data: bytes) -> None:
        self.channel(name).send_up(data)

    @staticmethod
    def drain(q: deque[bytes]) -> list[bytes]:
        out = list(q)
        q.clear()
        return out


def _codec_for(url: DriverUrl, ctx: CodecContext) -> Codec:
    return make_codec(url.param("codec", "wire") or "wire", ctx)


class LoopbackTransport(Transport):
    """Ground-station end of a loopback channel."""

    scheme = "loopback"

    @classmethod
    def check_url(cls, url: DriverUrl, codec: CodecContext) -> None:
        _codec_for(url, codec)

    def __init__(self, url: DriverUrl, vehicle: str, ctx: DriverContext) -> None:
        super().__init__(url, vehicle, ctx)
        if ctx.medium is None:
            raise DriverError(f"loopback transport for {vehicle}: the run provides no loopback medium")
        if ctx.codec is None:
            raise DriverError(f"loopback transport for {vehicle}: no codec context")
        self.medium: LoopbackMedium = ctx.medium
        self.channel_name = url.host or vehicle
        self.codec = _codec_for(url, ctx.codec)
        self._channel = self.medium.channel(self.channel_name)  # a medium keeps its channels

    def _send(self, command: LinkCommand) -> None:
        self._channel.send_down(self.codec.encode_command(command))

    def _poll(self) -> list[LinkReport]:
        up = self._channel.up
        if not up:  # most ticks: nothing came (a lockstep tick polls every link)
            return []
        out: list[LinkReport] = []
        for data in LoopbackMedium.drain(up):
            try:
                out.append(self.codec.decode_report(data))
            except DecodeError as exc:
                self.stats.decode_errors += 1
                self.stats.last_error = str(exc)
        return out


class LoopbackPort:
    """Vehicle end of a loopback channel (used by :mod:`sim_backends`)."""

    def __init__(self, medium: LoopbackMedium, channel_name: str, codec: Codec) -> None:
        self.medium = medium
        self.channel_name = channel_name
        self.codec = codec
        self.stats = LinkStats()
        self._channel = medium.channel(channel_name)  # a medium keeps its channels

    def receive(self) -> list[LinkCommand]:
        down = self._channel.down
        if not down:  # most ticks for most vehicles: nothing came
            return []
        out: list[LinkCommand] = []
        decode, stats = self.codec.decode_command, self.stats
        while down:  # everything queued (decoding queues nothing)
            try:
                out.append(decode(down.popleft()))
                stats.received += 1
            except DecodeError as exc:
                stats.decode_errors += 1
                stats.last_error = str(exc)
        return out

    def send(self, msg: LinkReport) -> None:
        self._channel.send_up(self.codec.encode_report(msg))
        self.stats.sent += 1
