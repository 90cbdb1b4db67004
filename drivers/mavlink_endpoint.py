"""One MAVLink endpoint — a UDP socket, a TCP connection, a serial line — and the vehicles behind it.

A lab often reaches several vehicles through one endpoint: mavlink-router or MAVProxy forwarding a
fleet to one UDP port, one TCP connection to a bridge or companion computer, one telemetry radio
for a few robots. Vehicles whose URLs name the same endpoint (the same mode and address, or the same
serial device) share one :class:`MavlinkEndpoint`: one socket or byte stream, opened by the first
vehicle's link and closed by the last one's (:func:`acquire`, :func:`release`).

* Ground-station side: each packet read goes to the vehicle its header's system id names. A packet
  from a system id no vehicle on the endpoint has is counted (:attr:`MavlinkEndpoint.foreign`) and
  dropped; bytes of a datagram that are not a whole packet are counted (:attr:`malformed`). An
  endpoint with one vehicle hands it everything as it came (its codec says "packet from sysid 7,
  expected 2", which ``probe`` turns into "check the URL's sysid=").
* Vehicle side (simulated vehicles behind a shared endpoint, as behind a router): every datagram or
  packet goes to every vehicle; each takes the packets meant for it (``target_system``) and leaves
  the others (:meth:`drivers.mavlink_codec.MavlinkCodec.decode_downlink` with ``shared``).

The vehicles of one endpoint must agree on how it is opened (:func:`link_options`): the experiment
config refuses them otherwise (``ground_station.config``), and :func:`acquire` raises
:class:`DriverError`. Messages that name no target system (``ATT_POS_MOCAP`` forwarded poses,
``HIL_ACTUATOR_CONTROLS`` of the ``bridge`` profile) reach every vehicle behind a router, so the
config refuses them on a shared endpoint.

Everything here runs in the thread that polls the links (the tick); a lock keeps the inboxes whole
if another thread polls too.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from .base import DriverError, LinkStats
from .mavlink_stream import (
    ByteLink,
    MavlinkFramer,
    PtyLink,
    SerialLink,
    TcpClientLink,
    TcpServerLink,
    read_packets,
)

if TYPE_CHECKING:
    from .mavlink import MavlinkOptions

MAX_DATAGRAM = 65535
MAX_DATAGRAMS_PER_PUMP = 4096
MAX_INBOX = 1024
"""Reads kept for a member that has not taken them; beyond, the oldest are dropped (counted in
``MavlinkEndpoint.overflow``): a link that stops polling never makes the endpoint grow."""
Address = tuple[str, int]


def endpoint_key(o: MavlinkOptions) -> str:
    """The endpoint a link's options name (``udpin:127.0.0.1:14550``, ``serial:/dev/ttyUSB0``)."""
    return f"serial:{o.path}" if o.mode == "serial" else f"{o.mode}:{o.host}:{o.port}"


def link_options(o: MavlinkOptions) -> tuple[tuple[str, object], ...]:
    """What every vehicle of one endpoint must agree on (how it is opened and framed, how it is signed)."""
    return (
        ("dialect", o.dialect),
        ("baud", o.baud),
        ("rtscts", o.rtscts),
        ("reconnect_s", o.reconnect_s),
        ("connect_timeout_s", o.connect_timeout_s),
        ("key", None if o.key is None else o.key.hex()),
    )


def split_packets(data: bytes) -> tuple[list[tuple[int, bytes]], int]:
    """``(sysid, packet)`` of each whole MAVLink 1 or 2 packet of a datagram, in order (by the
    header's length field; the CRC is the owner's codec's to check), and how many bytes at the end are
    not one."""
    out: list[tuple[int, bytes]] = []
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == 0xFD and i + 10 <= n:
            size, sysid = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0), data[i + 5]
        elif stx == 0xFE and i + 6 <= n:
            size, sysid = 8 + data[i + 1], data[i + 3]
        else:
            break
        if i + size > n:
            break
        out.append((sysid, data[i : i + size]))
        i += size
    return out, n - i


@dataclass(slots=True)
class Received:
    """What one member got: bytes (a datagram, or stream packets one after another), where they came
    from (None: a stream) and the framing errors of a stream read (single-member endpoints only)."""

    data: bytes
    addr: Address | None = None
    errors: list[str] = field(default_factory=list)


class MavlinkEndpoint:
    """The socket or byte stream of one endpoint and, per member system id, what was read for it."""

    def __init__(self, key: str, side: str, o: MavlinkOptions, name: str, crc_extra: dict[int, int]) -> None:
        if side not in ("gcs", "vehicle"):
            raise ValueError(f"side {side!r}")
        self.key = key
        self.side = side
        self.mode = o.mode
        self.options = link_options(o)
        self.name = name
        self.stats = LinkStats()  # the connection's: connected, disconnects, reconnects, last_error
        self.sock: socket.socket | None = None
        self.connected_peer: Address | None = None  # a connect()-ed datagram socket's one peer
        self.link: ByteLink | None = None
        self.framer: MavlinkFramer | None = None
        self.foreign: dict[int, int] = {}
        self.malformed = 0
        self.overflow = 0
        self.joined: list[int] = []
        """Every system id that was ever a member (what a run's summary reports, after the links closed)."""
        self.peers: dict[int, Address] = {}
        """Where each member's vehicle was last heard from (a bound socket's return addresses)."""
        self._inbox: dict[int, list[Received]] = {}
        self._lock = threading.Lock()
        self.users = 0
        if o.stream:
            self.link = self._open_stream(o)
            self.framer = MavlinkFramer(crc_extra)
        else:
            self.sock = self._open_datagram(o)

    # ------------------------------------------------------------------ opening

    def _open_datagram(self, o: MavlinkOptions) -> socket.socket:
        # the ground station binds udpin and sends to udpout's address; a simulated vehicle the other way
        binds = (o.mode == "udpin") == (self.side == "gcs")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            if binds:
                sock.bind((o.host, o.port))
            else:
                sock.connect((o.host, o.port))
        except OSError as exc:
            sock.close()
            raise DriverError(f"{self.name}: cannot open {o.mode} {o.host}:{o.port}: {exc}") from exc
        if not binds:
            self.connected_peer = (o.host, o.port)
        return sock

    def _open_stream(self, o: MavlinkOptions) -> ByteLink:
        name, st = f"{self.name} {o.mode} {o.where}", self.stats
        link: ByteLink
        gcs = self.side == "gcs"
        if o.mode == "serial" and gcs:
            link = SerialLink(name, st, o.path, o.baud, rtscts=o.rtscts, reconnect_s=o.reconnect_s)
        elif o.mode == "serial":
            link = PtyLink(name, st, o.path)
        elif o.mode == "tcp" and gcs:
            link = TcpClientLink(
                name, st, o.host, o.port, connect_timeout_s=o.connect_timeout_s, reconnect_s=o.reconnect_s
            )
        elif o.mode == "tcpin" and not gcs:  # the vehicle dials in until the ground station listens
            link = TcpClientLink(name, st, o.host, o.port, wait_for_peer=True, reconnect_s=0.2)
        else:
            link = TcpServerLink(name, st, o.host, o.port)
        link.open()
        return link

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.link is not None:
            self.link.close()
            self.link = None

    # ------------------------------------------------------------------ members

    @property
    def members(self) -> tuple[int, ...]:
        return tuple(sorted(self._inbox))

    @property
    def shared(self) -> bool:
        return len(self._inbox) > 1

    def add(self, sysid: int, who: str) -> None:
        if sysid in self._inbox:
            raise DriverError(f"{who}: sysid {sysid} is already a vehicle on {self.key}")
        self._inbox[sysid] = []
        if sysid not in self.joined:
            self.joined.append(sysid)

    def remove(self, sysid: int) -> None:
        self._inbox.pop(sysid, None)
        self.peers.pop(sysid, None)

    def heartbeat_duty(self, sysid: int) -> bool:
        """Whether ``sysid``'s link sends the ground station's heartbeat: a heartbeat names no target, so
        one a period for each place they go (the connected address, the stream; on a bound socket, each
        address vehicles were heard from), by the lowest system id sending there."""
        if len(self._inbox) == 1:
            return True
        if self.link is not None or self.connected_peer is not None:
            return sysid == min(self._inbox)
        mine = self.peers.get(sysid)
        return mine is None or not any(s < sysid and a == mine for s, a in self.peers.items())

    @property
    def connected(self) -> bool:
        return self.link.connected if self.link is not None else True

    @property
    def noise_bytes(self) -> int:
        return self.framer.skipped_bytes if self.framer is not None else 0

    # ------------------------------------------------------------------ reading

    def take(self, sysid: int) -> list[Received]:
        """Read what the endpoint has now, sorted to its members, and hand over ``sysid``'s share."""
        with self._lock:
            if self.link is not None:
                self._pump_stream(self.link)
            elif self.sock is not None:
                self._pump_datagrams(self.sock)
            box = self._inbox.get(sysid)
            if not box:
                return []
            self._inbox[sysid] = []
            return box

    def _put(self, box: list[Received], item: Received) -> None:
        if len(box) >= MAX_INBOX:
            del box[0]
            self.overflow += 1
        box.append(item)

    def _deliver(self, packets: list[tuple[int, bytes]], addr: Address | None) -> None:
        """A shared ground-station endpoint's packets (in order) to the vehicles of their system ids."""
        groups: dict[int, list[bytes]] = {}
        for sysid, p in packets:
            if sysid in self._inbox:
                groups.setdefault(sysid, []).append(p)
            else:
                self.foreign[sysid] = self.foreign.get(sysid, 0) + 1
        for sysid, ps in groups.items():
            self._put(self._inbox[sysid], Received(b"".join(ps), addr))

    def _pump_datagrams(self, sock: socket.socket) -> None:
        for _ in range(MAX_DATAGRAMS_PER_PUMP):
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ECONNREFUSED from an earlier send while the peer was down
                self.stats.last_error = f"recv: {exc}"
                continue
            if self.side == "vehicle" or len(self._inbox) == 1:  # as it came, to each
                for box in self._inbox.values():
                    self._put(box, Received(data, addr))
                continue
            packets, rest = split_packets(data)
            if rest:
                self.malformed += 1
                self.stats.last_error = f"{rest} bytes of a datagram from {addr[0]}:{addr[1]} are not a MAVLink packet"
            if packets:
                self._deliver(packets, addr)

    def _pump_stream(self, link: ByteLink) -> None:
        assert self.framer is not None
        packets, errors = read_packets(link, self.framer)
        if not (packets or errors):
            return
        if self.side == "vehicle" or len(self._inbox) == 1:  # as it came, to each (noise included)
            data = b"".join(packets)
            for box in self._inbox.values():
                self._put(box, Received(data, None, list(errors)))
            return
        if errors:
            self.malformed += len(errors)
            self.stats.last_error = errors[-1]
        if packets:
            self._deliver([(p[5] if p[0] == 0xFD else p[3], p) for p in packets], None)

    # ------------------------------------------------------------------ writing

    def heard(self, sysid: int, addr: Address) -> None:
        """A valid (signed, when signing) packet of ``sysid``'s came from ``addr``: answer it there (a
        bound socket; a connected one has its one peer)."""
        if self.connected_peer is None:
            self.peers[sysid] = addr

    def send(self, data: bytes, sysid: int) -> str | None:
        """Send one datagram for member ``sysid`` (to the connected address, or where it was last heard
        from) or write it to the stream; None, or why it was not sent."""
        if self.link is not None:
            return None if self.link.write([data]) else (self.stats.last_error or "not sent")
        sock = self.sock
        if sock is None:
            return "the endpoint is closed"
        peer = self.peers.get(sysid)
        try:
            if self.connected_peer is not None:
                sock.send(data)
            elif peer is None:
                return "no datagram from the other end yet, nowhere to send"
            else:
                sock.sendto(data, peer)
        except OSError as exc:  # full buffer, or ICMP port unreachable reported on a connected socket
            return f"send: {exc}"
        return None


# ------------------------------------------------------------------------------------------ registry

_ENDPOINTS: dict[tuple[str, str], MavlinkEndpoint] = {}
_LOCK = threading.Lock()


def acquire(
    side: str, o: MavlinkOptions, sysid: int, who: str, crc_extra: Callable[[], dict[int, int]]
) -> MavlinkEndpoint:
    """The process's endpoint for ``o`` on ``side`` (opened by its first user) with ``sysid`` added;
    pair with :func:`release`. Raises :class:`DriverError` when it cannot be opened, or when ``o``
    disagrees with the endpoint's other vehicles."""
    key = endpoint_key(o)
    with _LOCK:
        ep = _ENDPOINTS.get((side, key))
        if ep is None:
            ep = MavlinkEndpoint(key, side, o, f"mavlink[{who}]", crc_extra())
            _ENDPOINTS[(side, key)] = ep
        elif ep.options != link_options(o):
            ours, theirs = dict(link_options(o)), dict(ep.options)
            diff = ", ".join(f"{k}" for k in ours if ours[k] != theirs[k])
            raise DriverError(f"{who}: shares {key} with sysids {ep.members} but differs in {diff}")
        ep.add(sysid, who)
        ep.users += 1
        return ep


def release(ep: MavlinkEndpoint, sysid: int) -> None:
    """Drop ``sysid`` from ``ep``; the last user closes it."""
    with _LOCK:
        ep.remove(sysid)
        ep.users -= 1
        if ep.users <= 0:
            _ENDPOINTS.pop((ep.side, ep.key), None)
            ep.close()
