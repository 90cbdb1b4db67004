"""NatNet tests: every thread the client or the emulator starts must be joined by the end of a test."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True)
def _no_leaked_natnet_threads() -> Iterator[None]:
    yield
    alive = [t.name for t in threading.enumerate() if t.name.startswith("natnet-")]
    assert not alive, f"threads left running: {alive}"
