"""The socketcand client's and the candump log's direct paths give what python-can's conversions give.

:func:`drivers.can_bus._send_element_of`, :func:`drivers.can_bus._frame_of`,
:meth:`drivers.can_bus.SocketcandClient.take_frames` and :meth:`drivers.can_link.CanLog.write_frame`
skip the ``can.Message`` of every frame a real-time tick sends, receives and logs. Each is held here
to python-can's own conversion or writer, on random and on malformed input.
"""

from __future__ import annotations

import io
import random
import socket
import threading
from pathlib import Path

import can
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)

from drivers.can_bus import SocketcandClient, _frame_of, _send_element_of, from_message, to_message
from drivers.can_codec import CanFrame
from drivers.can_link import CanLog


def _random_frame(rng: random.Random) -> CanFrame:
    ext = rng.random() < 0.3
    fid = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
    return CanFrame(fid, bytes(rng.randrange(256) for _ in range(rng.randrange(9))), ext)


def test_send_element_is_python_cans() -> None:
    rng = random.Random(1)
    for _ in range(5000):
        f = _random_frame(rng)
        want = convert_can_message_to_ascii_message(to_message(f, 0.0, "vcan0", is_rx=False))
        assert _send_element_of(f) == want, f


def _tokens(rng: random.Random) -> list[str]:
    """Well-formed frame elements as the daemon writes them, and mangled ones."""
    out = []
    for _ in range(4000):
        f = _random_frame(rng)
        ident = f"{f.arbitration_id:08X}" if f.is_extended_id else f"{f.arbitration_id:03X}"
        good = f"< frame {ident} {rng.uniform(0, 1e6):.6f} {f.data.hex().upper()} >"
        out.append(good)
        mangle = rng.randrange(10)
        if mangle == 0:
            out.append(good[:-2] + ">")  # no space before the end
        elif mangle == 1:
            out.append(good.replace(f"{ident} ", "", 1))  # no id
        elif mangle == 2:
            out.append(good.replace(" >", "Z >"))  # odd, non-hex data
        elif mangle == 3:
            out.append(f"< frame {ident} notatime {f.data.hex()} >")
        elif mangle == 4:
            out.append(f"< frame {ident} 1.5 >")  # no data field at all
        elif mangle == 5:
            out.append(f"< frame {ident} 1.5  >")  # an empty one
        elif mangle == 6:
            out.append(f"< frame 0x{ident} 1.5 {f.data.hex()} >")
        elif mangle == 7:
            out.append(f"< frame {ident} 1.5 DE AD BE >")  # spaced bytes
        elif mangle == 8:
            out.append(f"< frame {ident.lower()} 2 {f.data.hex()} >")
    return out


def test_frame_of_is_python_cans_conversion() -> None:
    rng = random.Random(2)
    refused = 0
    for token in _tokens(rng):
        try:
            msg = convert_ascii_message_to_can_message(token)
        except (ValueError, IndexError):
            msg = None
        got = _frame_of(token)
        if msg is None:
            assert got is None, token
            refused += 1
        else:
            assert got == from_message(msg), token
    assert refused > 500  # the mangled ones were exercised


def test_log_line_is_canutils_log_writers(tmp_path: Path) -> None:
    rng = random.Random(3)
    for channel in ("vcan0", "0"):
        path = tmp_path / f"can-{channel}.log"
        log = CanLog(path, channel)
        ref = io.StringIO()
        writer = can.CanutilsLogWriter(ref, channel=channel)
        t = rng.uniform(-5.0, 5.0)
        for _ in range(3000):
            f = _random_frame(rng)
            t += rng.uniform(-0.01, 0.05)  # now and then earlier than the first: the writer's clamp
            rx = rng.random() < 0.5
            log.write_frame(f, t, rx)
            writer.on_message_received(to_message(f, t, channel, is_rx=rx))
        log.close()
        assert path.read_text() == ref.getvalue()
        assert ref.getvalue().count("\n") == 3000


class _Daemon:
    """A socketcand daemon's side of the handshake on 127.0.0.1, then a fixed byte stream, per connection."""

    def __init__(self, stream: bytes) -> None:
        self.stream = stream
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        self.conns: list[socket.socket] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        for _ in range(2):
            c, _ = self.srv.accept()
            self.conns.append(c)
            c.sendall(b"< hi >")
            for _ in range(2):  # "< open vcan0 >", "< rawmode >"
                buf = b""
                while not buf.endswith(b">"):
                    buf += c.recv(64)
                c.sendall(b"< ok >")
            c.sendall(self.stream)

    def close(self) -> None:
        for c in self.conns:
            c.close()
        self.srv.close()


@pytest.mark.network
def test_take_frames_gives_what_recv_gives() -> None:
    rng = random.Random(4)
    tokens = _tokens(rng)[:600]
    tokens += ["< error 20000080 1.0 >", "< echo >", "< frame 7FF 1.0 01 >"]
    rng.shuffle(tokens)
    stream = "".join(tokens).encode("ascii")
    daemon = _Daemon(stream)
    filters = [{"can_id": 0x100, "can_mask": 0x700, "extended": False}, {"can_id": 0x7FF, "can_mask": 0x7FF}]
    try:
        a = SocketcandClient("vcan0", "127.0.0.1", daemon.port, can_filters=filters)
        b = SocketcandClient("vcan0", "127.0.0.1", daemon.port, can_filters=filters)
        via_recv: list[tuple[object, ...]] = []
        via_take: list[tuple[object, ...]] = []
        for _ in range(400):
            while (msg := a.recv(timeout=0.0)) is not None:
                via_recv.append((from_message(msg), msg.is_error_frame))
            items, failure = b.take_frames(7)  # a small limit: the rest waits for the next call
            assert failure is None
            for it in items:
                if isinstance(it, CanFrame):
                    via_take.append((it, False))
                else:
                    via_take.append((from_message(it), it.is_error_frame))
            if len(via_recv) >= 10 and len(via_take) == len(via_recv) and not b._tokens:
                break
            threading.Event().wait(0.005)
        assert via_take == via_recv
        assert any(err for _, err in via_recv) and sum(not err for _, err in via_recv) >= 10
        assert (b.unparsed, b.filtered) == (a.unparsed, a.filtered)
        assert a.unparsed > 0 and a.filtered > 0
        # the daemon goes away: recv raises, take_frames reports it (once nothing is left before it)
        daemon.close()
        with pytest.raises(can.CanOperationError):
            for _ in range(200):
                a.recv(timeout=0.01)
        for _ in range(200):
            items, failure = b.take_frames(100)
            if failure is not None:
                break
            threading.Event().wait(0.01)
        assert isinstance(failure, can.CanOperationError) and "closed" in str(failure)
        a.shutdown()
        b.shutdown()
    finally:
        daemon.close()
