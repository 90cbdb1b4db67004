"""SIGTERM and SIGHUP end a run the way Ctrl-C does: every vehicle stopped, the outputs written.

Python's default for SIGTERM (``kill PID``, a service manager stopping the ground station) and SIGHUP
(its terminal closed) ends the process at once: no ``finally`` runs, so no vehicle is sent a stop and
``log.mcap`` is left without its summary. :func:`signals_as_interrupt` turns either into
:class:`Terminated` (a ``KeyboardInterrupt``) raised in the main thread, where the loop runs: the
run's interrupt path stops every vehicle, repeats the stops, disarms, writes the results and closes
the log. Only the first such signal raises, and only while ``active()`` says so (the loop runs);
later ones (a service manager insisting) and any during the shutdown are logged and ignored, so that
they cannot cut the shutdown short.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Terminated(KeyboardInterrupt):
    """A termination signal arrived; :attr:`signal_name` says which (``SIGTERM``, ``SIGHUP``)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        self.signal_name = signal.Signals(signum).name
        super().__init__(self.signal_name)


@contextlib.contextmanager
def signals_as_interrupt(active: Callable[[], bool] = lambda: True) -> Iterator[None]:
    """Inside: SIGTERM and SIGHUP raise :class:`Terminated` once, while ``active()`` (main thread only;
    elsewhere a no-op, since Python lets only the main thread set signal handlers). The previous
    handlers come back after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = False

    def handler(signum: int, _frame: FrameType | None) -> None:
        nonlocal raised
        if raised or not active():
            log.warning("%s during the shutdown: ignored (every vehicle is being stopped)", signal.Signals(signum).name)
            return
        raised = True
        raise Terminated(signum)

    previous = {s: signal.signal(s, handler) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
