"""A user-space CAN bus: a small broker speaking the socketcand rawmode protocol on 127.0.0.1.

This machine has no kernel CAN (no AF_CAN, no vcan). The broker lets python-can's standard
``socketcand`` interface talk across processes, so the ground station's CAN code is the same in the
lab (SocketCAN, or a socketcand daemon on the robot) and in CI. Every frame a client sends on a bus
(channel) is relayed to every *other* client that opened the same bus, as SocketCAN does for other
sockets.

Protocol subset (https://github.com/linux-can/socketcand/blob/master/doc/protocol.md)::

    server: < hi >
    client: < open CHANNEL >          server: < ok >
    client: < rawmode >               server: < ok >
    client: < send ID DLC B0 B1 ... > (ID hex, 3 digits = standard, 8 = extended; bytes hex)
    server: < frame ID SECS.USECS DATAHEX >
    client: < echo >                  server: < echo >

Anything else gets ``< error ... >`` and is counted. python-can's client reads the handshake replies
with a single ``recv`` and compares them exactly, so frames for a new client are held back until it
has sent something or ``HANDSHAKE_GRACE_S`` has passed after its ``< ok >``.

Run: ``python -m sim_backends.socketcand_broker --port 29536`` (127.0.0.1 unless ``--host``).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import re
import selectors
import signal
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import FrameType, TracebackType
from typing import Self

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536
HANDSHAKE_GRACE_S = 0.1
MAX_CLIENT_BACKLOG = 1 << 20  # bytes queued for a slow client before its frames are dropped
MAX_LINE = 256

_SEND_RE = re.compile(r"^< send ([0-9A-Fa-f]{1,8}) ([0-9A-Fa-f]{1,2})((?: [0-9A-Fa-f]{1,2})*) ?>$")
_OPEN_RE = re.compile(r"^< open (\S+) >$")


@dataclass(slots=True)
class _Client:
    sock: socket.socket
    addr: tuple[str, int]
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    channel: str | None = None
    raw: bool = False
    ready_at: float = 0.0  # monotonic time from which frames may be sent
    held: list[bytes] = field(default_factory=list)
    frames_in: int = 0
    frames_out: int = 0
    dropped: int = 0


@dataclass(slots=True)
class BrokerStats:
    clients: int = 0
    frames: int = 0
    errors: int = 0
    dropped: int = 0


class SocketcandBroker:
    """Relays CAN frames among socketcand clients. Use :meth:`serve_forever` (CLI) or, in tests,
    ``with SocketcandBroker(port=0) as b:`` which serves on a background thread; ``b.port`` is the
    port actually bound."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> None:
        self.host = host
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
            self._listener.listen(64)
        except OSError:
            self._listener.close()
            raise
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listener, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._clients: dict[int, _Client] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.stats = BrokerStats()

    # ------------------------------------------------------------------ lifetime

    def start(self) -> Self:
        """Serve on a daemon thread."""
        if self._thread is None:
            self._thread = threading.Thread(
                target=self.serve_forever, name=f"socketcand-broker:{self.port}", daemon=True
            )
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close every socket (idempotent)."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_all()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    def _close_all(self) -> None:
        if self._closed:
            return
        self._closed = True
        for c in list(self._clients.values()):
            self._drop(c, "broker stopping")
        for s in (self._listener, self._wake_r, self._wake_w):
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(s)
            s.close()
        self._sel.close()

    # ------------------------------------------------------------------ loop

    def serve_forever(self) -> None:
        log.info("socketcand broker on %s:%d", self.host, self.port)
        try:
            while not self._stop.is_set():
                timeout = self._next_release_timeout()
                for key, events in self._sel.select(timeout):
                    if key.data == "wake":
                        with contextlib.suppress(OSError):
                            self._wake_r.recv(64)
                    elif key.data is None:
                        self._accept()
                    else:
                        client: _Client = key.data
                        if events & selectors.EVENT_READ:
                            self._read(client)
                        if events & selectors.EVENT_WRITE and client.sock.fileno() in self._clients:
                            self._flush(client)
                self._release_held()
        finally:
            if self._thread is None:  # CLI use: we own the sockets
                self._close_all()

    def _next_release_timeout(self) -> float | None:
        pending = [c.ready_at for c in self._clients.values() if c.held]
        if not pending:
            return None
        return max(0.0, min(pending) - time.monotonic())

    def _accept(self) -> None:
        try:
            sock, addr = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, addr)
        self._clients[sock.fileno()] = client
        self._sel.register(sock, selectors.EVENT_READ, client)
        self.stats.clients += 1
        log.debug("client %s:%d connected", *addr)
        self._queue(client, b"< hi >")

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(client, f"recv: {exc}")
            return
        if not data:
            self._drop(client, "closed by peer")
            return
        client.inbuf += data
        if client.raw:
            client.ready_at = 0.0  # it has passed the handshake
        while True:
            start = client.inbuf.find(b"<")
            if start < 0:
                client.inbuf.clear()
                break
            end = client.inbuf.find(b">", start)
            if end < 0:
                if len(client.inbuf) - start > MAX_LINE:
                    self.stats.errors += 1
                    client.inbuf.clear()
                else:
                    del client.inbuf[:start]
                break
            line = client.inbuf[start : end + 1].decode("ascii", errors="replace")
            del client.inbuf[: end + 1]
            self._command(client, " ".join(line.split()))

    def _command(self, client: _Client, line: str) -> None:
        if client.raw:
            m = _SEND_RE.match(line)
            if m is not None:
                self._relay(client, m.group(1), m.group(3))
                return
            if line == "< echo >":
                self._queue(client, b"< echo >")
                return
            self._error(client, line)
            return
        if client.channel is None:
            m = _OPEN_RE.match(line)
            if m is not None:
                client.channel = m.group(1)
                self._queue(client, b"< ok >")
                return
        elif line == "< rawmode >":
            client.raw = True
            client.ready_at = time.monotonic() + HANDSHAKE_GRACE_S
            self._queue(client, b"< ok >")
            return
        self._error(client, line)

    def _error(self, client: _Client, line: str) -> None:
        self.stats.errors += 1
        log.debug("client %s:%d: unsupported %r", *client.addr, line)
        self._queue(client, b"< error unsupported command >")

    def _relay(self, sender: _Client, can_id: str, data_hex: str) -> None:
        ident = int(can_id, 16)
        ext = len(can_id) > 3 or ident > 0x7FF
        data = bytes(int(b, 16) for b in data_hex.split())
        if len(data) > 8:
            self.stats.errors += 1
            return
        sender.frames_in += 1
        self.stats.frames += 1
        now = time.time()  # the bus timestamp, as socketcand gives it
        id_txt = f"{ident & 0x1FFFFFFF:08X}" if ext else f"{ident & 0x7FF:03X}"
        # An empty data field still needs its separator: python-can's parser splits on it.
        frame = f"< frame {id_txt} {int(now)}.{int((now % 1) * 1e6):06d} {data.hex().upper()} >".encode()
        if not data:
            frame = frame[:-1] + b" >"
        for c in list(self._clients.values()):
            if c is sender or not c.raw or c.channel != sender.channel:
                continue
            if c.ready_at > time.monotonic():
                c.held.append(frame)
                continue
            self._queue(c, frame)
            c.frames_out += 1

    def _release_held(self) -> None:
        now = time.monotonic()
        for c in list(self._clients.values()):
            if c.held and c.ready_at <= now:
                held, c.held = c.held, []
                for f in held:
                    self._queue(c, f)
                    c.frames_out += 1

    def _queue(self, client: _Client, data: bytes) -> None:
        if len(client.outbuf) > MAX_CLIENT_BACKLOG:
            client.dropped += 1
            self.stats.dropped += 1
            return
        was_empty = not client.outbuf
        client.outbuf += data
        if was_empty:
            self._flush(client)

    def _flush(self, client: _Client) -> None:
        if client.outbuf:
            try:
                n = client.sock.send(client.outbuf)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as exc:
                self._drop(client, f"send: {exc}")
                return
            del client.outbuf[:n]
        want = selectors.EVENT_READ | (selectors.EVENT_WRITE if client.outbuf else 0)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.modify(client.sock, want, client)

    def _drop(self, client: _Client, why: str) -> None:
        fd = client.sock.fileno()
        if self._clients.pop(fd, None) is None:
            return
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(client.sock)
        client.sock.close()
        log.debug("client %s:%d gone (%s; %d in, %d out)", *client.addr, why, client.frames_in, client.frames_out)

    @property
    def client_count(self) -> int:
        return len(self._clients)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="User-space CAN bus speaking the socketcand rawmode protocol")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT})")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(asctime)s %(message)s")
    broker = SocketcandBroker(args.host, args.port)

    def _terminate(signum: int, frame: FrameType | None) -> None:
        broker._stop.set()
        with contextlib.suppress(OSError):
            broker._wake_w.send(b"x")

    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _terminate)
    try:
        broker.serve_forever()
    finally:
        broker._close_all()
        log.info("socketcand broker stopped: %s", broker.stats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
