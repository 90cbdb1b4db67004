"""One CAN node's connection to its bus, shared by both ends of a CAN link.

* :class:`SocketcandClient` — a socketcand rawmode client (a ``can.BusABC``) made for a control loop.
  python-can 4.6's own ``socketcand`` interface blocks in ``send`` (``sendall`` on a blocking socket),
  reads a daemon that went away as "no frame" forever, waits without limit for the handshake and
  retries a refused connect for 10 s. This client uses python-can's frame conversions and the same
  protocol, but connects and shakes hands within ``timeout_s``, never blocks afterwards (a frame that
  does not fit in the socket buffer waits in a bounded queue; a daemon that stops reading is a lost
  connection), and raises :class:`can.CanOperationError` when the connection ends or resets. TCP
  keep-alive and ``TCP_USER_TIMEOUT`` find a daemon that vanished without closing (power cut) in ~3 s.
* :class:`CanPort` — the bus of one node: ``transmit`` frames, ``receive`` the frames meant for it
  (the receive loop both link ends use), and, for socketcand, reconnection. A lost connection is
  noticed in ``transmit``/``receive`` (never waited for), reported (:class:`LinkEvent`, ``connected``,
  ``stats.disconnects``), and a background thread reopens the connection with exponential backoff;
  the tick thread adopts the new connection at its next call (``stats.reconnects``). Nothing is
  queued while the link is down: frames sent meanwhile are counted as dropped.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import can
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)
from can.typechecking import CanFilter, CanFilters

from ground_station.clock import Clock

from .base import DriverError, LinkStats
from .can_codec import CanFrame
from .codec import DecodeError

log = logging.getLogger(__name__)

T = TypeVar("T")

MAX_FRAMES_PER_RECEIVE = 4096
CONNECT_TIMEOUT_S = 2.0  # connect + handshake, socketcand
MAX_PENDING_TX = 64 * 1024  # bytes a daemon may leave unread before the connection is declared lost
MAX_TOKEN = 256  # longest "< … >" element accepted
RETRY_MIN_S = 0.1
RETRY_MAX_S = 2.0
USER_TIMEOUT_MS = 3000  # unacknowledged data older than this: the kernel drops the connection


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


# ------------------------------------------------------------------------------------------ socketcand


class SocketcandClient(can.BusABC):
    """A socketcand rawmode connection that never blocks after the handshake (see the module docstring)."""

    def __init__(self, channel: str, host: str, port: int, timeout_s: float = CONNECT_TIMEOUT_S, **kwargs: Any) -> None:
        self.channel_info = f"socketcand on {channel}@{host}:{port}"
        self._channel = channel
        deadline = time.monotonic() + timeout_s
        sock = socket.create_connection((host, port), timeout=timeout_s)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            _tune_keepalive(sock)
            self._sock = sock
            self._rx = bytearray()
            self._expect("< hi >", deadline)
            sock.sendall(f"< open {channel} >".encode("ascii"))
            self._expect("< ok >", deadline)
            sock.sendall(b"< rawmode >")
            self._expect("< ok >", deadline)
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        self._tx = bytearray()
        self._held = 0  # hold_writes() nesting: elements queued, written at the last release_writes()
        # accepted "< frame … >" and "< error … >" elements, converted when they are taken (``recv``:
        # python-can's conversion; :meth:`take_frames`: straight to :class:`CanFrame`)
        self._tokens: deque[str] = deque()
        self._failed = ""  # why the connection is unusable ("" while it works)
        self.unparsed = 0  # elements that were neither a frame nor a known reply
        self.filtered = 0  # frames the filters refused (read from the id, never converted)
        self._id_filters: tuple[tuple[int, int, bool | None], ...] | None = None
        super().__init__(channel=channel, **kwargs)  # applies ``can_filters`` (_apply_filters)

    # ------------------------------------------------------------------ handshake

    def _token(self, deadline: float) -> str:
        while True:
            start = self._rx.find(b"<")
            end = self._rx.find(b">", max(start, 0))
            if start >= 0 and end >= 0:
                token = self._rx[start : end + 1].decode("ascii", errors="replace")
                del self._rx[: end + 1]
                return " ".join(token.split())
            if len(self._rx) > MAX_TOKEN:
                head = bytes(self._rx[:64])
                raise can.CanInitializationError(f"{self.channel_info}: no socketcand reply in {head!r}")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{self.channel_info}: handshake timed out")
            self._sock.settimeout(left)
            data = self._sock.recv(4096)
            if not data:
                raise can.CanInitializationError(f"{self.channel_info}: closed during the handshake")
            self._rx += data

    def _expect(self, reply: str, deadline: float) -> None:
        got = self._token(deadline)
        if got != reply:
            raise can.CanInitializationError(f"{self.channel_info}: expected {reply!r}, got {got!r}")

    # ------------------------------------------------------------------ running

    def _apply_filters(self, filters: CanFilters | None) -> None:
        """The "hardware" filters of python-can's ``can_filters``: applied to a frame's id as the
        daemon writes it, before the frame is converted (a shared bus carries every node's frames
        and the other connections' commands). Error frames always pass."""
        if not filters:
            self._id_filters = None
            return
        self._id_filters = tuple((int(f["can_id"]), int(f["can_mask"]), f.get("extended")) for f in filters)

    def _accepts(self, token: str) -> bool:
        """Whether a ``< frame ID … >`` element passes the filters (same rule as ``BusABC._matches_filters``)."""
        filters = self._id_filters
        if filters is None:
            return True
        try:
            text = token[8 : token.index(" ", 8)]
            can_id, ext = int(text, 16), len(text) != 3
        except ValueError:
            return True  # malformed: let the conversion count it
        for fid, mask, fext in filters:
            if (fext is None or fext == ext) and (fid ^ can_id) & mask == 0:
                return True
        self.filtered += 1
        return False

    def _fail(self, why: str) -> can.CanOperationError:
        self._failed = self._failed or why
        return can.CanOperationError(f"{self.channel_info}: {self._failed}")

    def _read_available(self) -> None:
        """Read what the socket holds (never waits) and parse every complete element."""
        for _ in range(64):
            try:
                data = self._sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._fail(f"connection lost: {exc}")
                break
            if not data:
                self._fail("connection closed by the daemon")
                break
            self._rx += data
        rx = self._rx
        while True:
            start = rx.find(b"<")
            if start < 0:
                rx.clear()
                return
            end = rx.find(b">", start)
            if end < 0:
                if len(rx) - start > MAX_TOKEN:
                    self.unparsed += 1
                    rx.clear()
                else:
                    del rx[:start]
                return
            token = rx[start : end + 1].decode("ascii", errors="replace")
            del rx[: end + 1]
            if token.startswith("< frame "):
                if self._accepts(token):
                    self._tokens.append(token)
            elif token.startswith("< error "):
                self._tokens.append(token)
            else:
                self.unparsed += 1

    def _message(self, token: str) -> can.Message | None:
        """python-can's conversion of one element (None, counted in ``unparsed``, if it does not convert)."""
        try:
            msg: can.Message | None = convert_ascii_message_to_can_message(token)
        except (ValueError, IndexError):
            msg = None
        if msg is None:
            self.unparsed += 1
            return None
        msg.channel = self._channel
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        while True:
            if not self._tokens and not self._failed:
                if timeout is None or timeout > 0:
                    with contextlib.suppress(OSError, ValueError):
                        select.select([self._sock], [], [], timeout)
                self._read_available()
                self._flush()
            if not self._tokens:
                break
            msg = self._message(self._tokens.popleft())
            if msg is not None:
                return msg, self._id_filters is not None
            timeout = 0.0  # an element that did not convert: the next one, without waiting again
        if self._failed:
            raise can.CanOperationError(f"{self.channel_info}: {self._failed}")
        return None, False

    def take_frames(self, limit: int) -> tuple[list[CanFrame | can.Message], can.CanOperationError | None]:
        """What ``recv(timeout=0)`` would return, called until it has nothing, in one call (never waits):
        up to ``limit`` data frames as :class:`CanFrame` (converted from the element directly, the same
        frames python-can's conversion gives), error frames as ``can.Message``; and the connection's
        failure once nothing is left before it (as ``recv`` raises it)."""
        tokens = self._tokens
        if not tokens and not self._failed:
            self._read_available()
            self._flush()
        out: list[CanFrame | can.Message] = []
        while tokens and len(out) < limit:
            token = tokens.popleft()
            item = _frame_of(token) if token.startswith("< frame ") else self._message(token)
            if item is None:
                if token.startswith("< frame "):
                    self.unparsed += 1
                continue
            out.append(item)
        if self._failed and not tokens:
            return out, can.CanOperationError(f"{self.channel_info}: {self._failed}")
        return out, None

    def _flush(self) -> None:
        while self._tx and not self._failed:
            try:
                n = self._sock.send(self._tx)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._fail(f"connection lost: {exc}")
                return
            del self._tx[:n]
        if len(self._tx) > MAX_PENDING_TX:
            self._fail(f"the daemon stopped reading ({len(self._tx)} bytes pending)")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue one frame and write what the socket takes now; never waits (``timeout`` is ignored)."""
        self._send_element(convert_can_message_to_ascii_message(msg))

    def send_frame(self, frame: CanFrame) -> None:
        """:meth:`send` of a data frame, without a ``can.Message``: the same element python-can writes."""
        self._send_element(_send_element_of(frame))

    def _send_element(self, element: str) -> None:
        if self._failed:
            raise can.CanOperationError(f"{self.channel_info}: {self._failed}")
        self._tx += element.encode("ascii")
        if self._held:
            return  # written at release_writes()
        self._flush()
        if self._failed:
            raise can.CanOperationError(f"{self.channel_info}: {self._failed}")

    def hold_writes(self) -> None:
        """Queue the elements of the following sends; :meth:`release_writes` writes them in one go."""
        self._held += 1

    def release_writes(self) -> None:
        """Write what :meth:`hold_writes` queued (a failure shows at the next send or receive)."""
        if self._held:
            self._held -= 1
        if not self._held and self._tx:
            self._flush()

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()


# ------------------------------------------------------------------------------------------ shared connection

MAX_QUEUED = 4 * MAX_FRAMES_PER_RECEIVE  # frames a member of a shared connection may leave untaken


class SharedSocketcand:
    """One socketcand connection for the ground station's links to several nodes of one bus.

    Several robots on one CAN bus behind one daemon (the loopback testbed's broker; a bus with a
    USB adapter) would otherwise get one connection per link: the daemon writes every frame of the
    bus to each, each reads and parses all of them, and every command is its own write to the
    daemon, which wakes it. A shared connection is read once a tick, by whichever link polls first
    (:meth:`pump`), and each frame is handed to the members that take its id; each link still has
    its own :class:`SocketcandMember` (its own ``CanPort``, reconnection, counters). Its filters are
    the union of the members' ids. When it fails, every member sees the failure; each reconnects
    through :func:`shared_socketcand`, the first one opening the new connection the others join.
    Only ground-station links share (a vehicle end is a node of its own: the daemon does not send a
    connection's frames back to it)."""

    def __init__(self, key: tuple[str, int, str], client: SocketcandClient) -> None:
        self.key = key
        self.client = client
        self.members: list[SocketcandMember] = []
        self.failure: can.CanOperationError | None = None
        self._lock = threading.Lock()

    @property
    def failed(self) -> bool:
        """Unusable: a new member opens a new connection instead of joining this one."""
        return self.failure is not None or bool(self.client._failed)

    def join(self, accept_ids: frozenset[int]) -> SocketcandMember:
        member = SocketcandMember(self, accept_ids)
        with self._lock:
            self.members.append(member)
            self._refilter()
        return member

    def leave(self, member: SocketcandMember) -> None:
        with self._lock:
            if member in self.members:
                self.members.remove(member)
            last = not self.members
            if not last:
                self._refilter()
        if last:
            with _SHARED_LOCK:
                if _SHARED.get(self.key) is self:
                    del _SHARED[self.key]
            with contextlib.suppress(can.CanError, OSError):
                self.client.shutdown()

    def _refilter(self) -> None:
        ids = [m.ids for m in self.members]
        union = None if any(not i for i in ids) else frozenset().union(*ids)
        self.client.set_filters(filters_of(union))

    def pump(self) -> None:
        """Read what the connection holds and queue every frame for the members that take it."""
        items, failure = self.client.take_frames(MAX_FRAMES_PER_RECEIVE)
        with self._lock:
            members = list(self.members)
        for item in items:
            for m in members:
                if isinstance(item, CanFrame) and not m.takes(item):
                    m.refused += 1
                elif len(m.queue) < MAX_QUEUED:
                    m.queue.append(item)
                else:
                    m.overflowed += 1
        if failure is not None:
            self.failure = failure


class SocketcandMember(can.BusABC):
    """One link's view of a :class:`SharedSocketcand`: what ``CanPort`` uses as its bus."""

    def __init__(self, conn: SharedSocketcand, accept_ids: frozenset[int]) -> None:
        self._conn = conn
        self.ids = accept_ids
        self.queue: deque[CanFrame | can.Message] = deque()
        self.refused = 0  # frames of the bus this member's ids do not take (the others' and nobody's)
        self.overflowed = 0  # frames dropped because this member did not take its queue
        self._filtered_before = conn.client.filtered  # the connection's refusals before it joined
        self._shut = False
        self.channel_info = f"{conn.client.channel_info} (shared)"
        super().__init__(channel=conn.client._channel)

    def takes(self, frame: CanFrame) -> bool:
        return not self.ids or (not frame.is_extended_id and frame.arbitration_id in self.ids)

    @property
    def filtered(self) -> int:
        """Frames this member refused: the connection's (nobody's ids) since it joined, and its own."""
        return self.refused + self._conn.client.filtered - self._filtered_before

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._conn.client.send(msg, timeout)

    def send_frame(self, frame: CanFrame) -> None:
        self._conn.client.send_frame(frame)

    def hold_writes(self) -> None:
        self._conn.client.hold_writes()

    def release_writes(self) -> None:
        self._conn.client.release_writes()

    def take_frames(self, limit: int) -> tuple[list[CanFrame | can.Message], can.CanOperationError | None]:
        """:meth:`SocketcandClient.take_frames` of this member's frames (the connection read when its
        queue is empty)."""
        queue = self.queue
        if not queue:
            self._conn.pump()
        out = [queue.popleft() for _ in range(min(limit, len(queue)))]
        return out, None if queue else self._conn.failure

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        items, failure = self.take_frames(1)
        if items:
            item = items[0]
            msg = item if isinstance(item, can.Message) else to_message(item, 0.0, self._conn.key[2], is_rx=True)
            return msg, True
        if failure is not None:
            raise failure
        return None, False

    def shutdown(self) -> None:
        if self._shut:
            return
        self._shut = True
        super().shutdown()
        self._conn.leave(self)


_SHARED: dict[tuple[str, int, str], SharedSocketcand] = {}
_SHARED_LOCK = threading.Lock()


def filters_of(accept_ids: Collection[int] | None) -> list[CanFilter] | None:
    """python-can ``can_filters`` taking exactly the standard ids ``accept_ids`` (None: every frame)."""
    if not accept_ids:
        return None
    return [CanFilter(can_id=i, can_mask=0x7FF, extended=False) for i in sorted(accept_ids)]


def shared_socketcand(channel: str, host: str, port: int, accept_ids: Collection[int] = ()) -> SocketcandMember:
    """A member of the ground station's shared connection to ``host:port``'s ``channel`` (opened now
    if there is none, or only a failed one); raises as :class:`SocketcandClient` does."""
    key = (host, port, channel)
    ids = frozenset(accept_ids)
    with _SHARED_LOCK:
        conn = _SHARED.get(key)
        if conn is None or conn.failed:
            client = SocketcandClient(channel=channel, host=host, port=port, can_filters=filters_of(ids))
            conn = _SHARED[key] = SharedSocketcand(key, client)
        return conn.join(ids)


def _frame_of(token: str) -> CanFrame | None:
    """A ``< frame ID SECONDS DATA >`` element as a :class:`CanFrame`: python-can's
    ``convert_ascii_message_to_can_message`` without the ``can.Message`` (the same checks, so the same
    elements are refused; the daemon's time stamp is checked, not kept: the run clock stamps frames)."""
    if not token.endswith(" >"):
        return None
    parts = token[8:-2].split(" ", 3)
    try:
        can_id = int(parts[0], 16)
        float(parts[1])
        data = bytes.fromhex(parts[2])
    except (ValueError, IndexError):
        return None
    return CanFrame(can_id, data, len(parts[0]) != 3)


def _send_element_of(frame: CanFrame) -> str:
    """python-can's ``convert_can_message_to_ascii_message`` of a data frame, from the frame itself."""
    fid = frame.arbitration_id
    can_id = f"{fid & 0x1FFFFFFF:08X}" if frame.is_extended_id else f"{fid & 0x7FF:03X}"
    data = frame.data
    return f"< send {can_id} {len(data):X} {' '.join(f'{x:x}' for x in data)} >"


def _tune_keepalive(sock: socket.socket) -> None:
    """Keep-alive probes after 1 s idle, every 1 s, 2 lost = dead; unacknowledged data for 3 s = dead."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    options = (("TCP_KEEPIDLE", 1), ("TCP_KEEPINTVL", 1), ("TCP_KEEPCNT", 2), ("TCP_USER_TIMEOUT", USER_TIMEOUT_MS))
    for name, value in options:
        opt = getattr(socket, name, None)
        if opt is not None:  # Linux; elsewhere the heartbeat liveness still finds the loss
            sock.setsockopt(socket.IPPROTO_TCP, opt, value)


# ------------------------------------------------------------------------------------------ port


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """A connection of a CAN port went down (``up=False``) or came back (``up=True``)."""

    t_s: float
    name: str
    up: bool
    detail: str
    attempts: int = 0  # connection attempts it took (up only)
    down_s: float = 0.0  # how long it was down (up only)


class FrameLog(Protocol):
    def write_frame(self, frame: CanFrame, t_s: float, is_rx: bool) -> None: ...


class CanPort:
    """One node's bus: transmit, the shared receive loop, reconnection (see the module docstring).

    ``opener`` opens the bus (raising on failure); ``reconnect`` makes a failed bus be reopened in
    the background (socketcand) instead of only counted (SocketCAN, virtual). ``on_event`` is called
    from the thread that calls ``transmit``/``receive``; ``log`` gets every frame sent and received.
    """

    def __init__(
        self,
        name: str,
        opener: Callable[[], can.BusABC],
        channel: str,
        stats: LinkStats,
        clock: Clock | None = None,
        *,
        reconnect: bool = False,
        on_event: Callable[[LinkEvent], None] | None = None,
        retry_min_s: float = RETRY_MIN_S,
        retry_max_s: float = RETRY_MAX_S,
    ) -> None:
        self.name = name
        self.opener = opener
        self.channel = channel
        self.stats = stats
        self.clock = clock
        self.reconnect = reconnect
        self.on_event = on_event
        self.retry_min_s = retry_min_s
        self.retry_max_s = retry_max_s
        self.log: FrameLog | None = None
        self._ignored = 0  # frames that reached receive() and were not this node's
        self._filtered_closed = 0  # frames the filters of earlier (lost) connections refused
        self._bus: can.BusABC | None = None
        self._down_since: float | None = None
        self._closed = False
        self._lock = threading.Lock()
        self._ready: tuple[can.BusABC, int] | None = None  # set by the reconnect thread
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_attempt_error = ""
        self._held: list[can.BusABC | None] = []  # the buses hold_writes() held, for release_writes()

    def _now(self) -> float:
        return self.clock.now() if self.clock is not None else 0.0

    @property
    def connected(self) -> bool:
        return self._bus is not None or self._ready is not None

    @property
    def ignored(self) -> int:
        """Frames for other nodes (those the bus's filters refused, where it counts them: socketcand),
        error and remote frames."""
        return self._ignored + self._filtered_closed + int(getattr(self._bus, "filtered", 0))

    # ------------------------------------------------------------------ lifetime

    def open(self) -> None:
        try:
            self._bus = self.opener()
        except (can.CanError, OSError, ValueError) as exc:
            raise DriverError(f"{self.name}: cannot open the CAN bus: {exc}") from exc

    def close(self) -> None:
        self._closed = True
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2 * CONNECT_TIMEOUT_S + 1.0)
        with self._lock:
            ready, self._ready = self._ready, None
        for bus in (self._bus, ready[0] if ready else None):
            if bus is not None:
                with contextlib.suppress(can.CanError, OSError):
                    bus.shutdown()
        self._bus = None

    # ------------------------------------------------------------------ connection state

    def _current(self) -> can.BusABC | None:
        """The bus to use now, adopting one the reconnect thread has opened."""
        if self._ready is not None:
            with self._lock:
                ready, self._ready = self._ready, None
            if ready is not None:
                self._bus, attempts = ready
                now = self._now()
                down_s = now - self._down_since if self._down_since is not None else 0.0
                self._down_since = None
                self.stats.reconnects += 1
                self.stats.connected = True
                self._event(LinkEvent(now, self.name, True, "reconnected", attempts, down_s))
        return self._bus

    def _lost(self, why: str) -> None:
        bus, self._bus = self._bus, None
        self._filtered_closed += int(getattr(bus, "filtered", 0))
        if bus is not None:
            with contextlib.suppress(can.CanError, OSError):
                bus.shutdown()
        self._down_since = self._now()
        self.stats.disconnects += 1
        self.stats.connected = False
        self.stats.last_error = why
        self._event(LinkEvent(self._down_since, self.name, False, why))
        if not self._closed:
            self._stop.clear()
            self._thread = threading.Thread(target=self._reconnect, name=f"can-reconnect:{self.name}", daemon=True)
            self._thread.start()

    def _event(self, ev: LinkEvent) -> None:
        if ev.up:
            log.warning("%s: CAN connection back after %.2f s (%d attempts)", ev.name, ev.down_s, ev.attempts)
        else:
            log.warning("%s: CAN connection lost (%s); reconnecting in the background", ev.name, ev.detail)
        if self.on_event is not None:
            self.on_event(ev)

    def _reconnect(self) -> None:
        """Background thread: reopen the bus with exponential backoff, hand it over, exit."""
        delay = self.retry_min_s
        attempts = 0
        while not self._stop.wait(delay):
            attempts += 1
            try:
                bus = self.opener()
            except (can.CanError, OSError, ValueError) as exc:
                self.last_attempt_error = str(exc)
                delay = min(2.0 * delay, self.retry_max_s)
                continue
            with self._lock:
                if self._stop.is_set():
                    bus.shutdown()
                else:
                    self._ready = (bus, attempts)
            return

    def _failed(self, op: str, exc: Exception) -> None:
        if self.reconnect:
            self._lost(f"{op}: {exc}")
        else:
            self.stats.last_error = f"{op}: {exc}"

    # ------------------------------------------------------------------ traffic

    def hold_writes(self) -> None:
        """:meth:`SocketcandClient.hold_writes` on the connection in use (nothing on other buses)."""
        bus = self._current()
        hold = getattr(bus, "hold_writes", None)
        if hold is not None:
            hold()
            self._held.append(bus)
        else:
            self._held.append(None)

    def release_writes(self) -> None:
        """The matching release, on the connection that was held (even if it was lost since)."""
        if not self._held:
            return
        bus = self._held.pop()
        if bus is not None:
            with contextlib.suppress(can.CanError, OSError):
                bus.release_writes()  # type: ignore[attr-defined]

    def transmit(self, frames: Sequence[CanFrame]) -> bool:
        """Send ``frames`` now (never blocks); False when any was dropped (counted in ``stats.dropped``)."""
        bus = self._current()
        if bus is None:
            self.stats.dropped += len(frames)
            since = "" if self._down_since is None else f" since t={self._down_since:.3f} s"
            self.stats.last_error = f"send: link down{since}, reconnecting"
            return False
        now = self._now()
        ok = True
        send_frame = getattr(bus, "send_frame", None)  # SocketcandClient: without a can.Message
        for i, f in enumerate(frames):
            try:
                if send_frame is not None:
                    send_frame(f)
                else:
                    bus.send(to_message(f, now, self.channel, is_rx=False), timeout=0.0)
            except (can.CanError, OSError) as exc:
                if self.reconnect:
                    self.stats.dropped += len(frames) - i
                    self._lost(f"send: {exc}")
                    return False
                self.stats.dropped += 1
                self.stats.last_error = f"send: {exc}"
                ok = False
                continue
            if self.log is not None:
                self.log.write_frame(f, now, False)
        return ok

    def receive(self, accept: Callable[[CanFrame], bool], decode: Callable[[CanFrame], T]) -> list[T]:
        """Drain the bus (never blocks): every frame ``accept`` takes, decoded (``None`` where the frame
        completes nothing, e.g. a heartbeat or the first frame of a telemetry record). Frames for other
        nodes, error and remote frames are counted in ``ignored``; frames that do not decode in
        ``stats.decode_errors``."""
        bus = self._current()
        out: list[T] = []
        if bus is None:
            return out
        now = self._now()
        failure: Exception | None = None
        take = getattr(bus, "take_frames", None)  # SocketcandClient: frames without can.Message objects
        if take is not None:
            items, failure = take(MAX_FRAMES_PER_RECEIVE)
        else:
            items = []
            for _ in range(MAX_FRAMES_PER_RECEIVE):
                try:
                    msg = bus.recv(timeout=0.0)
                except (can.CanError, OSError) as exc:
                    failure = exc
                    break
                if msg is None:
                    break
                items.append(msg)
        log_frame = self.log.write_frame if self.log is not None else None
        for item in items:
            if isinstance(item, CanFrame):
                frame = item
            else:
                frame = from_message(item)
                if item.is_error_frame or item.is_remote_frame:
                    self._ignored += 1
                    continue
            if not accept(frame):
                self._ignored += 1
                continue
            if log_frame is not None:
                log_frame(frame, now, True)  # run clock, not the bus's
            try:
                out.append(decode(frame))
            except DecodeError as exc:
                self.stats.decode_errors += 1
                self.stats.last_error = str(exc)
        if failure is not None:
            self._failed("recv", failure)
        return out
