"""Files written from a background thread, so that no disk stall ever blocks the control tick.

On a loaded machine a ``write``, ``flush`` or ``rename`` can block for seconds (writeback
throttling, a busy disk); measured here: one signing-state save stalled a real-time tick for
0.84 s and another run for 8.3 s. :class:`BackgroundWriter` takes the bytes (or text) at once into
a queue; a daemon thread writes and flushes them every ``flush_s`` or when ``max_pending`` bytes
wait. :meth:`close` drains the queue. A process killed with SIGKILL loses at most what was queued
(≤ ``flush_s``); everything before is on disk.

A write that fails in the thread (a full disk, an I/O error) is never silent: the writer keeps the
error (:attr:`BackgroundWriter.error`), drops what it is given from then on (counted in
``dropped_bytes``, so memory stays bounded) and adds ``(path, error)`` to :data:`FAILURES`, which the
run loop watches (``safety.on_write_failure``). A :class:`DirectWriter`'s failure raises in the
caller, as any write does.
"""

from __future__ import annotations

import contextlib
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import IO

FAILURES: list[tuple[Path, OSError]] = []
"""Every background write failure of the process, in order (appended by the writer threads)."""
_FAILURES_LOCK = threading.Lock()


def _record_failure(path: Path, exc: OSError) -> None:
    with _FAILURES_LOCK:
        FAILURES.append((path, exc))


class _FileSurface:
    """The minimal file-object surface writers that expect one use (python-can, json)."""

    _file: IO[bytes]

    def writable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self._file.fileno()


class BackgroundWriter(_FileSurface):
    """An append-only binary (or, with ``text=True``, UTF-8 text) file written by a thread."""

    def __init__(self, path: Path | str, mode: str = "wb", text: bool = False, flush_s: float = 0.1) -> None:
        if mode not in ("wb", "ab"):
            raise ValueError("mode must be 'wb' or 'ab'")
        self.path = Path(path)
        self.text = text
        self._file: IO[bytes] = open(self.path, mode)  # noqa: SIM115 - owned by the writer thread
        self._queue: deque[bytes] = deque()
        self._pending = 0
        self._cond = threading.Condition()
        self._closing = False
        self.flush_s = flush_s
        self.closed = False
        self.bytes_written = 0
        self.error: OSError | None = None  # the first failed write (then everything is dropped)
        self.dropped_bytes = 0
        self._thread = threading.Thread(target=self._run, name=f"writer:{self.path.name}", daemon=True)
        self._thread.start()

    def write(self, data: bytes | bytearray | str) -> int:
        b = data.encode() if isinstance(data, str) else bytes(data)
        with self._cond:
            if self._closing:
                raise ValueError(f"{self.path}: write to a closed BackgroundWriter")
            if self.error is not None:
                self.dropped_bytes += len(b)
                return len(data)
            self._queue.append(b)
            self._pending += len(b)
            if self._pending > 1 << 20:
                self._cond.notify()
        return len(data)

    def flush(self) -> None:
        """Ask the thread to write what is queued (does not wait)."""
        with self._cond:
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._queue and not self._closing:
                    self._cond.wait(self.flush_s)
                chunks = list(self._queue)
                self._queue.clear()
                self._pending = 0
                closing = self._closing
            if chunks and self.error is None:
                data = b"".join(chunks)
                try:
                    self._file.write(data)
                    self._file.flush()
                    self.bytes_written += len(data)
                except OSError as exc:
                    self._fail(exc, len(data))
            if closing and not chunks:
                return

    def _fail(self, exc: OSError, lost: int) -> None:
        with self._cond:
            self.error = exc
            self.dropped_bytes += lost + self._pending
            self._queue.clear()
            self._pending = 0
        _record_failure(self.path, exc)

    def close(self) -> None:
        with self._cond:
            if self._closing:
                return
            self._closing = True
            self._cond.notify()
        self._thread.join()
        try:
            self._file.close()
        except OSError as exc:  # its last flush failed
            if self.error is None:
                self._fail(exc, 0)
        self.closed = True


class DirectWriter(_FileSurface):
    """:class:`BackgroundWriter`'s surface, writing in the caller's thread: every ``write`` goes to the
    operating system at once (an unbuffered file), so nothing waits in memory.

    For a lockstep run, which has no deadline a disk stall could break: there a writer thread only
    costs. ``python -m tools.bench.writers_ab`` runs a lockstep experiment both ways side by side
    (hexagon_nominal, 20 s: 1.720 s direct, 1.795 s threaded, medians of 3, 2026-12-15).
    """

    def __init__(self, path: Path | str, mode: str = "wb", text: bool = False) -> None:
        if mode not in ("wb", "ab"):
            raise ValueError("mode must be 'wb' or 'ab'")
        self.path = Path(path)
        self.text = text
        self._file = open(self.path, mode, buffering=0)  # noqa: SIM115 - closed by close()
        self.closed = False
        self.bytes_written = 0

    def write(self, data: bytes | bytearray | str) -> int:
        if self.closed:
            raise ValueError(f"{self.path}: write to a closed DirectWriter")
        view = memoryview(data.encode() if isinstance(data, str) else data)
        done = 0
        while done < len(view):  # a raw write may take less than it was given
            done += self._file.write(view[done:])
        self.bytes_written += done
        return len(data)

    def flush(self) -> None:
        """Nothing waits: every write has reached the operating system already."""

    def close(self) -> None:
        if not self.closed:
            self._file.close()
            self.closed = True


def open_writer(
    path: Path | str, mode: str = "wb", *, text: bool = False, flush_s: float = 0.1, background: bool = True
) -> BackgroundWriter | DirectWriter:
    """An append-only file for a run's records: written by a thread (``background``, real time: no disk
    stall reaches the tick) or directly (lockstep)."""
    if background:
        return BackgroundWriter(path, mode, text=text, flush_s=flush_s)
    return DirectWriter(path, mode, text=text)


_SHARED: dict[Path, tuple[BackgroundWriter, int]] = {}
_SHARED_LOCK = threading.Lock()


def acquire_shared(path: Path, text: bool = False) -> BackgroundWriter:
    """The process's one appending writer for ``path`` (several links logging to one file);
    reference-counted: pair every call with :func:`release_shared`."""
    key = path.resolve()
    with _SHARED_LOCK:
        entry = _SHARED.get(key)
        if entry is None:
            key.parent.mkdir(parents=True, exist_ok=True)
            entry = (BackgroundWriter(key, "ab", text=text), 0)
        _SHARED[key] = (entry[0], entry[1] + 1)
        return entry[0]


def release_shared(path: Path) -> None:
    """Drop one user of ``path``'s shared writer; the last one closes the file."""
    key = path.resolve()
    with _SHARED_LOCK:
        entry = _SHARED.get(key)
        if entry is None:
            return
        if entry[1] <= 1:
            del _SHARED[key]
            entry[0].close()
        else:
            _SHARED[key] = (entry[0], entry[1] - 1)
            entry[0].flush()


class BackgroundSaver:
    """Runs ``save(value)`` in a worker thread, at most one at a time; a newer value replaces a waiting one.

    The worker is started here, once: a real-time loop that submits must never start a thread (the
    start waits for the new thread to run, which a loaded machine can delay by tens of ms).
    """

    def __init__(self, save: Callable[[int], None]) -> None:
        self._save = save
        self._cond = threading.Condition()
        self._busy = False
        self._current: int | None = None
        self._next: int | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="saver", daemon=True)
        self._thread.start()

    def submit(self, value: int) -> None:
        with self._cond:
            closed = self._closed
            if not closed and self._busy:
                self._next = value
            elif not closed:
                self._busy, self._current = True, value
                self._cond.notify()
        if closed:
            with contextlib.suppress(Exception):
                self._save(value)  # after close (a reopened link): in the caller's thread

    def close(self, timeout_s: float = 5.0) -> None:
        """Finish the save in progress and the one waiting, then stop the worker."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._current is None and not self._closed:
                    self._cond.wait()
                nxt, self._current = self._current, None
                if nxt is None:
                    return  # closed, nothing left
            while nxt is not None:
                with contextlib.suppress(Exception):  # a failed save must not stop later ones (the store logs it)
                    self._save(nxt)
                with self._cond:
                    nxt, self._next = self._next, None
                    if nxt is None:
                        self._busy = False
