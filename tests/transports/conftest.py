"""Fixtures shared by the transport tests: leak checks, free ports, the socketcand broker."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Iterator

import pytest

from sim_backends.socketcand_broker import SocketcandBroker


def socket_fds() -> set[int]:
    out = set()
    for name in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{name}").startswith("socket:"):
                out.add(int(name))
        except OSError:
            continue
    return out


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port free on 127.0.0.1 right now (UDP by default; TCP with SOCK_STREAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    """Every test must end with the Python threads and sockets it started with."""
    threads = set(threading.enumerate())
    socks = socket_fds()
    yield
    deadline = time.monotonic() + 3.0
    while True:
        extra_threads = [t for t in threading.enumerate() if t not in threads and t.is_alive()]
        extra_socks = socket_fds() - socks
        if not extra_threads and not extra_socks:
            return
        if time.monotonic() > deadline:
            pytest.fail(f"leaked threads {extra_threads} / socket fds {sorted(extra_socks)}")
        time.sleep(0.01)


@pytest.fixture
def broker() -> Iterator[SocketcandBroker]:
    with SocketcandBroker("127.0.0.1", 0) as b:
        yield b


def wait_until(pred: object, timeout: float = 3.0, step: float = 0.001) -> bool:
    """Poll ``pred()`` until it is truthy or ``timeout`` passes."""
    assert callable(pred)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())
