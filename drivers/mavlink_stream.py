"""MAVLink over byte streams: TCP and serial lines (USB, telemetry radios), both ends.

A datagram carries whole packets; a stream does not. :class:`MavlinkFramer` cuts a stream into
packets the way the MAVLink C library does: it looks for a start byte (``0xFD`` v2, ``0xFE`` v1),
reads the length from the header, waits for the rest, and checks the packet's CRC (X.25 with the
message's ``crc_extra``) before handing it on. A packet whose CRC does not match was a start byte
inside noise or inside a cut packet: only that byte is skipped and the search goes on, so a real
packet that follows is never swallowed (pymavlink's own robust parser drops the whole false frame).
Skipped bytes are counted, one error per run of noise.

The byte links (:class:`ByteLink`) never block the tick:

* reads take what the operating system has (non-blocking) and return it;
* writes queue *whole* packets and hand the OS as much as it takes; when the queue holds more than
  ``max_queue_bytes`` (the link is slower than the commands, or stalled) the new packets are dropped
  and counted, never half a packet, so the stream stays framed;
* a lost connection (TCP closed or reset, a USB adapter unplugged) is counted (``stats.connected``,
  ``disconnects``) and retried every ``reconnect_s`` from the poll; what was queued before the loss is
  discarded, a setpoint must not arrive late.

:class:`TcpClientLink` (the end that connects: the ground station to ArduPilot SITL's ``tcp:5760`` or
a WiFi telemetry bridge, or a vehicle that dials in), :class:`TcpServerLink` (the end that listens:
a simulated vehicle, or the ground station for ``tcpin``), :class:`SerialLink` (a tty:
raw mode, the baud rate, an exclusive lock so that a second program cannot read the same port) and
:class:`PtyLink` (a simulated vehicle's end of a serial line: a pseudo-terminal whose device is
linked at the path the ground station opens, as ``socat``'s ``link=`` does).
"""

from __future__ import annotations

import binascii
import errno
import fcntl
import logging
import os
import select
import socket
import termios
import time
import tty
from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .base import DriverError, LinkStats

log = logging.getLogger(__name__)

STX_V2 = 0xFD
STX_V1 = 0xFE
_V2_HEADER = 10
_V1_HEADER = 6
SIGNATURE_LEN = 13
"""Bytes a MAVLink 2 signature adds to a packet (link id, timestamp, signature)."""
_IFLAG_SIGNED = 0x01
READ_CHUNK = 65536
MAX_READ_PER_POLL = 65536
"""At most this many bytes are read in one poll (≈ 1200 packets, a few ms of framing and decoding):
a flooding peer cannot hold the tick; the rest waits in the OS for the next poll (TCP: flow control
slows the sender)."""
_REVERSE = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def x25_crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX (X.25: reflected polynomial 0x1021, initial 0xFFFF) of ``data``.

    Computed by ``binascii.crc_hqx`` (the same polynomial, not reflected) on the bit-reversed bytes,
    the result reversed: C speed, where pymavlink's pure-Python CRC takes a loop per byte.
    """
    crc = binascii.crc_hqx(data.translate(_REVERSE), 0xFFFF)
    return (_REVERSE[crc & 0xFF] << 8) | _REVERSE[crc >> 8]


class MavlinkFramer:
    """Cuts a MAVLink byte stream into packets with a valid CRC (see the module docstring).

    :param crc_extra: ``msgid -> crc_extra`` of the dialect. A start byte followed by an id not in it
        is treated as noise, as the MAVLink C library does (its CRC cannot be checked): on a stream,
        taking an unchecked length could swallow the packets after it.
    """

    def __init__(self, crc_extra: dict[int, int]) -> None:
        self._extra = crc_extra
        self._buf = bytearray()
        self.skipped_bytes = 0

    @property
    def pending(self) -> int:
        """Bytes held: the start of a packet whose rest has not arrived."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget a partial packet (the stream was reconnected: its rest will never come)."""
        self._buf.clear()

    def feed(self, data: bytes) -> tuple[list[bytes], list[str]]:
        """Add ``data``; returns the complete packets now available, and one error per run of skipped
        bytes."""
        buf = self._buf
        buf += data
        packets: list[bytes] = []
        errors: list[str] = []
        pos = 0
        skipped = 0
        n = len(buf)
        while pos < n:
            b = buf[pos]
            if b != STX_V2 and b != STX_V1:
                nxt = _next_start(buf, pos + 1)
                skipped += nxt - pos
                pos = nxt
                continue
            if b == STX_V2:
                if n - pos < 3:
                    break
                length = _V2_HEADER + buf[pos + 1] + 2 + (SIGNATURE_LEN if buf[pos + 2] & _IFLAG_SIGNED else 0)
                if buf[pos + 2] & ~_IFLAG_SIGNED:
                    skipped += 1  # unknown incompatibility flags: not a packet we can read
                    pos += 1
                    continue
                header = _V2_HEADER
            else:
                if n - pos < 2:
                    break
                length = _V1_HEADER + buf[pos + 1] + 2
                header = _V1_HEADER
            if n - pos < length:
                break
            frame = bytes(buf[pos : pos + length])
            if not self._crc_ok(frame, header, b == STX_V2):
                skipped += 1
                pos += 1
                continue
            if skipped:
                errors.append(self._skipped(skipped))
                skipped = 0
            packets.append(frame)
            pos += length
        if skipped:
            errors.append(self._skipped(skipped))
        del buf[:pos]
        return packets, errors

    def _skipped(self, n: int) -> str:
        """Count a run of ``n`` skipped bytes; its error text."""
        self.skipped_bytes += n
        return f"mavlink: {n} bytes skipped to find the next packet (noise or a cut packet)"

    def _crc_ok(self, frame: bytes, header: int, v2: bool) -> bool:
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16) if v2 else frame[5]
        extra = self._extra.get(msgid)
        if extra is None:
            return False  # unknown to the dialect: its CRC cannot be checked, so it is not taken as a packet
        end = header + frame[1]
        crc = x25_crc(frame[1:end] + bytes((extra,)))
        return frame[end] == crc & 0xFF and frame[end + 1] == crc >> 8


def _next_start(buf: bytearray, start: int) -> int:
    a, b = buf.find(STX_V2, start), buf.find(STX_V1, start)
    if a < 0:
        return len(buf) if b < 0 else b
    return a if b < 0 else min(a, b)


def read_packets(link: ByteLink, framer: MavlinkFramer) -> tuple[list[bytes], list[str]]:
    """What ``link`` has now, cut into packets by ``framer`` (and its errors); a partial packet from
    before a (re)connection is dropped, its rest will never come. Both ends of a stream read so."""
    data = link.read()
    if link.new_stream:
        link.new_stream = False
        framer.reset()
    return framer.feed(data) if data else ([], [])


def dialect_crc_extra(mod: Any) -> dict[int, int]:
    """``msgid -> crc_extra`` of a pymavlink dialect module."""
    return {int(i): int(cls.crc_extra) for i, cls in mod.mavlink_map.items()}


# ------------------------------------------------------------------------------------------ links


class ByteLink(ABC):
    """A non-blocking byte stream with a bounded queue of whole packets (see the module docstring).

    Subclasses implement :meth:`_connect` (connects, or raises ``OSError``), :meth:`_fileno`,
    :meth:`_recv`, :meth:`_send` and :meth:`_disconnect`.
    """

    def __init__(self, name: str, stats: LinkStats, *, reconnect_s: float = 1.0, max_queue_bytes: int = 16384) -> None:
        self.name = name
        self.stats = stats
        self.reconnect_s = reconnect_s
        self.max_queue_bytes = max_queue_bytes
        self._pending = bytearray()
        self._up = False
        self._opened = False
        self._next_try = 0.0
        self.stats.connected = False
        self.new_stream = False
        """Set when a (re)connection starts a new stream (the reader drops a partial packet); cleared
        by the reader."""

    # ------------------------------------------------------------------ lifetime

    @property
    def connected(self) -> bool:
        return self._up

    def open(self) -> None:
        """Connect now; a failure is a :class:`DriverError` naming the link (nothing has started)."""
        try:
            self._connect_now()
        except OSError as exc:
            self._disconnect()
            raise DriverError(f"{self.name}: {exc.strerror or exc}") from exc
        self._opened = True

    def close(self, drain_s: float = 0.25) -> None:
        """Close; what is queued (a last stop) is first handed to the OS, waiting up to ``drain_s``."""
        self._opened = False
        deadline = time.monotonic() + drain_s
        while self._up and self._pending:
            self._flush()
            fd = self._fileno()
            left = deadline - time.monotonic()
            if not self._pending or fd < 0 or left <= 0:
                break
            select.select([], [fd], [], left)
        self._up = False
        self.stats.connected = False
        self._pending.clear()
        self._disconnect()

    def _connect_now(self) -> None:
        self._connect()
        self._mark_up()

    def _mark_up(self) -> None:
        """A connection is up: a new stream (nothing queued for the old one is sent on it)."""
        self._up = True
        self.stats.connected = True
        self._pending.clear()
        self.new_stream = True

    def _lost(self, why: str) -> None:
        if not self._up:
            return
        self._up = False
        self.stats.connected = False
        self.stats.disconnects += 1
        self.stats.last_error = why
        self._pending.clear()
        self._disconnect()
        self._next_try = time.monotonic() + self.reconnect_s
        log.warning("%s: connection lost (%s); retrying every %.1f s", self.name, why, self.reconnect_s)

    def service(self) -> None:
        """Retry a lost connection when its time has come (from the poll; never blocks)."""
        if self._up or not self._opened or time.monotonic() < self._next_try:
            return
        try:
            self._reconnect()
        except OSError as exc:
            self._disconnect()
            self.stats.last_error = f"reconnect: {exc.strerror or exc}"
            self._next_try = time.monotonic() + self.reconnect_s
            return
        if self._up and self.stats.disconnects:  # not the first connection of a wait_for_peer link
            self.stats.reconnects += 1
            log.warning("%s: connection restored", self.name)

    def _reconnect(self) -> None:
        self._connect_now()

    # ------------------------------------------------------------------ I/O

    def write(self, packets: Sequence[bytes]) -> bool:
        """Queue whole packets and send what the OS takes; False (counted in ``stats.dropped``) when the
        link is down or its queue is full."""
        if not self._up:
            self.service()
        if not self._up:
            self.stats.dropped += 1
            self.stats.last_error = "not connected"
            return False
        size = sum(len(p) for p in packets)
        if len(self._pending) + size > self.max_queue_bytes:
            self._flush()
            if len(self._pending) + size > self.max_queue_bytes:
                self.stats.dropped += 1
                self.stats.last_error = f"send queue full ({len(self._pending)} bytes waiting): the link is too slow"
                return False
        for p in packets:
            self._pending += p
        self._flush()
        return self._up

    def _flush(self) -> None:
        while self._pending:
            try:
                n = self._send(self._pending)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._lost(f"send: {exc.strerror or exc}")
                return
            if n <= 0:
                return
            del self._pending[:n]

    @property
    def queued_bytes(self) -> int:
        return len(self._pending)

    def read(self) -> bytes:
        """Every byte available now (b"" if none), after flushing the queue and retrying a lost link."""
        self.service()
        if not self._up:
            return b""
        self._flush()
        parts: list[bytes] = []
        total = 0
        while total < MAX_READ_PER_POLL and self._up:
            try:
                data = self._recv(min(READ_CHUNK, MAX_READ_PER_POLL - total))
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._lost(f"recv: {exc.strerror or exc}")
                break
            if data is None:
                break
            if not data:
                self._lost("closed by the other end")
                break
            parts.append(data)
            total += len(data)
        return b"".join(parts)

    @abstractmethod
    def _connect(self) -> None: ...

    @abstractmethod
    def _fileno(self) -> int:
        """The descriptor written to (-1 when there is none)."""

    @abstractmethod
    def _recv(self, n: int) -> bytes | None:
        """Up to ``n`` bytes; ``None``: nothing now (no error); ``b""``: the other end closed."""

    @abstractmethod
    def _send(self, data: bytearray) -> int: ...

    @abstractmethod
    def _disconnect(self) -> None: ...


class _SocketLink(ByteLink):
    """A byte link whose data flows over one connected socket (``_sock``)."""

    _sock: socket.socket | None = None

    def _fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else -1

    def _recv(self, n: int) -> bytes | None:
        assert self._sock is not None
        return self._sock.recv(n)

    def _send(self, data: bytearray) -> int:
        assert self._sock is not None
        return self._sock.send(data)


class TcpClientLink(_SocketLink):
    """Connects to ``host:port`` (``TCP_NODELAY``: a setpoint is not held back to fill a segment).

    The first connection waits up to ``connect_timeout_s`` (a vehicle that is not there is an error
    before anything starts); a reconnection is non-blocking, completed over the following polls.
    ``wait_for_peer``: :meth:`open` does not connect; the polls do, until the other end listens (a
    vehicle dialling in to a ground station that may start after it)."""

    def __init__(
        self,
        name: str,
        stats: LinkStats,
        host: str,
        port: int,
        *,
        connect_timeout_s: float = 2.0,
        wait_for_peer: bool = False,
        **kw: Any,
    ) -> None:
        super().__init__(name, stats, **kw)
        self.host, self.port = host, port
        self.connect_timeout_s = connect_timeout_s
        self.wait_for_peer = wait_for_peer
        self._connecting: socket.socket | None = None

    def open(self) -> None:
        if self.wait_for_peer:
            self._opened = True
            self.stats.last_error = "not connected yet"
            return
        super().open()

    def _new_socket(self) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return s

    def _connect(self) -> None:
        s = self._new_socket()
        try:
            s.settimeout(self.connect_timeout_s)
            s.connect((self.host, self.port))
            s.setblocking(False)
        except OSError:
            s.close()
            raise
        self._sock = s

    def _reconnect(self) -> None:
        if self._connecting is None:
            s = self._new_socket()
            s.setblocking(False)
            err = s.connect_ex((self.host, self.port))
            if err not in (0, errno.EINPROGRESS):
                s.close()
                raise OSError(err, os.strerror(err))
            self._connecting = s
        s = self._connecting
        _, writable, _ = select.select([], [s], [], 0)
        if not writable:
            return  # still connecting: the next poll looks again
        self._connecting = None
        err = s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            s.close()
            raise OSError(err, os.strerror(err))
        self._sock = s
        self._mark_up()

    def _disconnect(self) -> None:
        for s in (self._sock, self._connecting):
            if s is not None:
                s.close()
        self._sock = self._connecting = None


class TcpServerLink(_SocketLink):
    """Listens on ``host:port`` and serves one connection at a time; a new one replaces the old (a
    ground station that reconnects). The listening socket is open from :meth:`open` on."""

    def __init__(self, name: str, stats: LinkStats, host: str, port: int, **kw: Any) -> None:
        super().__init__(name, stats, reconnect_s=0.0, **kw)
        self.host, self.port = host, port
        self._listener: socket.socket | None = None
        self._accepted = 0

    def open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((self.host, self.port))
            s.listen(2)
            s.setblocking(False)
        except OSError as exc:
            s.close()
            raise DriverError(f"{self.name}: cannot listen on {self.host}:{self.port}: {exc.strerror or exc}") from exc
        self._listener = s
        self._opened = True

    def service(self) -> None:
        """Take a waiting connection (the newest wins)."""
        if self._listener is None:
            return
        while True:
            try:
                conn, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.stats.last_error = f"accept: {exc.strerror or exc}"
                return
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self._sock is not None:
                self._sock.close()
            if self._accepted:
                self.stats.reconnects += 1  # the other end came back (or connected again)
            self._accepted += 1
            self._sock = conn
            self._mark_up()

    def _connect(self) -> None:
        """Never called: a server's connections come from :meth:`service` (its :meth:`open` listens)."""
        raise OSError(errno.ENOTCONN, "a server link waits for connections")

    def _disconnect(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if not self._opened and self._listener is not None:
            self._listener.close()
            self._listener = None


def baud_constant(baud: int) -> int:
    """The termios speed constant of ``baud`` (ValueError if the system has none)."""
    value = getattr(termios, f"B{baud}", None)
    if not isinstance(value, int) or baud <= 0:
        raise ValueError(f"baud rate {baud} is not one this system can set (e.g. 57600, 115200, 921600)")
    return value


def _raw_fd(fd: int, baud: int | None, rtscts: bool = False) -> None:
    """Raw mode (no echo, no line editing, 8N1, no software flow control) at ``baud``; hardware flow
    control (RTS/CTS) only with ``rtscts`` (a radio wired for it)."""
    tty.setraw(fd, termios.TCSANOW)
    attrs = termios.tcgetattr(fd)
    attrs[0] &= ~(termios.IXON | termios.IXOFF | termios.IXANY)
    attrs[2] |= termios.CLOCAL | termios.CREAD
    if rtscts:
        attrs[2] |= termios.CRTSCTS
    else:
        attrs[2] &= ~termios.CRTSCTS
    # VMIN 1 with O_NONBLOCK: no data is EAGAIN and a hang-up is a read of 0 bytes (with VMIN 0 both
    # would read 0 bytes, and an unplugged adapter would look like a quiet line)
    attrs[6][termios.VMIN] = 1
    attrs[6][termios.VTIME] = 0
    if baud is not None:
        attrs[4] = attrs[5] = baud_constant(baud)
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


class _FdLink(ByteLink):
    _fd: int | None = None

    def _fileno(self) -> int:
        return self._fd if self._fd is not None else -1

    def _recv(self, n: int) -> bytes | None:
        assert self._fd is not None
        return os.read(self._fd, n)  # non-blocking: EAGAIN when there is nothing; b"" is a hang-up

    def _send(self, data: bytearray) -> int:
        assert self._fd is not None
        return os.write(self._fd, data)

    def _disconnect(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class SerialLink(_FdLink):
    """A serial port (``/dev/ttyUSB0``, ``/dev/ttyACM0``, a radio): raw 8N1 at ``baud``, locked
    (``flock``, as pyserial and MAVProxy do) so that a second program cannot share it. An unplugged
    adapter is a lost connection, reopened at the same path when it comes back."""

    def __init__(self, name: str, stats: LinkStats, path: str, baud: int, *, rtscts: bool = False, **kw: Any) -> None:
        super().__init__(name, stats, **kw)
        self.path = path
        self.baud = baud
        self.rtscts = rtscts
        baud_constant(baud)

    def _connect(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise OSError(errno.EBUSY, f"{self.path} is in use by another program (locked)") from None
            if not os.isatty(fd):
                raise OSError(errno.ENOTTY, f"{self.path} is not a serial device")
            _raw_fd(fd, self.baud, self.rtscts)
            termios.tcflush(fd, termios.TCIOFLUSH)  # bytes from before we opened are stale
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd


class PtyLink(_FdLink):
    """A simulated vehicle's serial end: a pseudo-terminal, its device linked at ``path`` for the
    ground station to open as a serial port. ``path`` must not exist, or be a link left by an earlier
    run (replaced); the link is removed on close if it still names this terminal."""

    def __init__(self, name: str, stats: LinkStats, path: str, **kw: Any) -> None:
        super().__init__(name, stats, reconnect_s=0.0, **kw)
        self.path = Path(path)
        self._peer_fd: int | None = None
        self._device = ""

    def _connect(self) -> None:
        p = self.path
        if p.exists() and not p.is_symlink():
            why = f"{p} exists and is not a link: a simulated vehicle makes its own serial device"
            raise OSError(errno.EEXIST, why)
        master, slave = os.openpty()
        try:
            _raw_fd(slave, None)
            _raw_fd(master, None)
            os.set_blocking(master, False)
            self._device = os.ttyname(slave)
            if p.is_symlink():
                p.unlink()
            p.parent.mkdir(parents=True, exist_ok=True)
            p.symlink_to(self._device)
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        self._fd, self._peer_fd = master, slave  # the slave stays open: the terminal lives as long as we do

    def _recv(self, n: int) -> bytes | None:
        try:
            return super()._recv(n)
        except OSError as exc:
            if exc.errno == errno.EIO:  # nobody has the other end open (yet): nothing to read
                return None
            raise

    def _disconnect(self) -> None:
        super()._disconnect()
        if self._peer_fd is not None:
            os.close(self._peer_fd)
            self._peer_fd = None
            try:
                if self.path.is_symlink() and os.readlink(self.path) == self._device:
                    self.path.unlink()
            except OSError as exc:
                log.debug("%s: cannot remove %s: %s", self.name, self.path, exc)
