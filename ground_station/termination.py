"""SIGTERM, SIGHUP and Ctrl-C end a run at a tick boundary: every vehicle stopped, the outputs written.

Python's default for SIGTERM (``kill PID``, a service manager stopping the ground station) and SIGHUP
(its terminal closed) ends the process at once: no ``finally`` runs, so no vehicle is sent a stop and
``log.mcap`` is left without its summary. Its default for SIGINT (Ctrl-C) raises ``KeyboardInterrupt``
wherever the main thread happens to be — inside the log writer between two updates of its index, a
control tick between two of its series — and what is cut there cannot be written out whole.

:func:`signals_as_interrupt` takes the three: while the loop runs (``defer(signum)`` says it took the
request) the signal only asks the loop to stop, and the loop raises :class:`Terminated` (a
``KeyboardInterrupt``) at the start of its next tick, where nothing is half-done; before the loop
(preflight, the operator's confirmation, arming) it raises at once. Either way the run's interrupt
path stops every vehicle, repeats the stops, disarms, writes the results and closes the log. Only the
first signal counts, and only while ``active()``; later ones (a service manager insisting) and any
during the shutdown are logged and ignored, so that they cannot cut it short. A signal the process was
started with ignored (``nohup`` ignores SIGHUP; a job started in the background, SIGINT) stays ignored.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)


class Terminated(KeyboardInterrupt):
    """A termination signal arrived; :attr:`signal_name` says which (``SIGTERM``, ``SIGHUP``, ``SIGINT``)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        self.signal_name = signal.Signals(signum).name
        super().__init__(self.signal_name)


def _default(s: signal.Signals) -> bool:
    """The signal still has Python's default disposition (not ignored, not handled by someone else)."""
    h = signal.getsignal(s)
    return h == signal.SIG_DFL or (s == signal.SIGINT and h is signal.default_int_handler)


@contextlib.contextmanager
def signals_as_interrupt(
    active: Callable[[], bool] = lambda: True, defer: Callable[[int], bool] = lambda _signum: False
) -> Iterator[None]:
    """Inside: the first SIGTERM, SIGHUP or SIGINT while ``active()`` is handed to ``defer`` (True: the
    loop will stop at its next tick) or else raises :class:`Terminated` (main thread only; elsewhere a
    no-op, since Python lets only the main thread set signal handlers). The previous handlers come
    back after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    taken = False

    def handler(signum: int, _frame: FrameType | None) -> None:
        nonlocal taken
        if taken or not active():
            log.warning("%s during the shutdown: ignored (every vehicle is being stopped)", signal.Signals(signum).name)
            return
        taken = True
        if not defer(signum):
            raise Terminated(signum)

    previous = {s: signal.signal(s, handler) for s in SIGNALS if _default(s)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
