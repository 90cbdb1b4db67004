"""Fixtures shared by the transport tests: leak checks and the socketcand broker."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
from linkkit import socket_fds

from sim_backends.socketcand_broker import SocketcandBroker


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
