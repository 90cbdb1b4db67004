"""Time series of a run with bounded memory: recent rows in memory, older ones spilled to a file.

A run records, at the control rate, a few dozen series (positions, speeds, formation errors, commands) for
its summary and figures. Kept as Python lists they grew by ≈ 9 MiB a minute for 1 + 6 vehicles, without
bound. A :class:`Column` keeps at most :data:`BLOCK_ROWS` rows as a Python list (appending stays a list
append, ≈ 50 ns) and hands every full block, as float64 bytes, to the :class:`SpillStore`, whose file is
written by a background thread (:class:`drivers.background_io.BackgroundWriter`: no disk I/O in the tick;
in lockstep, ``background=False``, directly).
Reading a column (``np.asarray(col)``, iteration, ``len``, ``col[-1]``) works during the run (``[-1]`` and
``len``) and after :meth:`SpillStore.finish` (the whole series, spilled blocks and the rest).

File format (``<run_dir>/series.f64``, removed by :meth:`SpillStore.remove` once the results are written):
records ``u32 column id | u32 rows | u32 width`` followed by ``rows × width`` little-endian float64.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from drivers.background_io import BackgroundWriter, DirectWriter, open_writer

BLOCK_ROWS = 512
"""Rows a column keeps in memory before it spills them (≈ 10 s at 50 Hz), plus its stagger (below)."""
_STAGGER = 61
"""Each column spills after ``BLOCK_ROWS + (id · _STAGGER) mod BLOCK_ROWS`` rows, so that a run's dozens
of columns, which grow in step, spill in different ticks (all in one tick took ≈ 10 ms of a real-time
tick every 512 control ticks: the run's remaining overruns)."""
_HEADER = struct.Struct("<III")


def read_spill(path: Path) -> dict[int, list[npt.NDArray[np.float64]]]:
    """Every column's spilled blocks in a spill file, in order (column id -> blocks). A file cut by a
    run that died ends with its last whole block (a cut record is left out)."""
    blocks: dict[int, list[npt.NDArray[np.float64]]] = {}
    raw = path.read_bytes() if path.exists() else b""
    pos = 0
    while pos + _HEADER.size <= len(raw):
        c, n, w = _HEADER.unpack_from(raw, pos)
        nbytes = 8 * n * w
        if pos + _HEADER.size + nbytes > len(raw):
            break
        pos += _HEADER.size
        blocks.setdefault(c, []).append(np.frombuffer(raw, "<f8", n * w, pos).reshape(n, w))
        pos += nbytes
    return blocks


class SpillStore:
    """The spill file shared by a run's columns."""

    def __init__(self, path: Path, background: bool = True) -> None:
        self.path = path
        self._writer: BackgroundWriter | DirectWriter | None = open_writer(path, "wb", background=background)
        self._next_id = 0
        self._blocks: dict[int, list[npt.NDArray[np.float64]]] | None = None
        self.spilled_rows = 0
        self.columns: list[Column] = []

    def column(self, width: int = 1) -> Column:
        self._next_id += 1
        col = Column(self, self._next_id, width)
        self.columns.append(col)
        return col

    def spill(self, cid: int, values: Sequence[float], width: int) -> None:
        """Hand column ``cid``'s block to the file: ``values`` its rows of ``width`` floats, flat."""
        if self._writer is None:
            raise RuntimeError(f"{self.path}: spill after finish()")
        if len(values) % width:
            raise ValueError(f"column {cid}: {len(values)} values are not whole rows of width {width}")
        rows = len(values) // width
        self._writer.write(_HEADER.pack(cid, rows, width) + struct.pack(f"<{len(values)}d", *values))
        self.spilled_rows += rows

    def finish(self) -> None:
        """Write everything spilled so far (waits for the writer thread); reading is possible after this."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def blocks(self, cid: int) -> list[npt.NDArray[np.float64]]:
        """The spilled blocks of column ``cid``, in order (the file is read once, after :meth:`finish`)."""
        if self._blocks is None:
            if self._writer is not None:
                raise RuntimeError(f"{self.path}: spilled rows are read after finish() (the run is still recording)")
            self._blocks = read_spill(self.path)
        return self._blocks.get(cid, [])

    def remove(self) -> None:
        """Delete the spill file (the blocks already read stay readable)."""
        self.finish()
        self.path.unlink(missing_ok=True)


class Column(Sequence[Any]):
    """One series: rows of ``width`` floats (width 1: scalars), appended at the control rate (the run's
    figures) or every tick (its loop timing); a read-only sequence of its rows.

    The rows in memory are kept flat, as floats (a row's values, one after the other), not as the
    tuples they arrive in: a float is not tracked by the garbage collector, a tuple is until a
    collection has examined it. Kept as tuples, a real-time run's youngest generation held thousands
    of them (a 1 + 6 run: 7 477 row tuples of 7 806 objects), and each collection of it took up to
    2.3 ms of a tick.
    """

    def __init__(self, store: SpillStore, cid: int, width: int) -> None:
        self._store = store
        self._cid = cid
        self.width = width
        self._flat: list[float] = []  # the rows in memory, flat
        self._spilled = 0
        self._last: Any = None
        self._full: npt.NDArray[np.float64] | None = None
        self._block_rows = BLOCK_ROWS + (cid * _STAGGER) % BLOCK_ROWS
        self._block_values = self._block_rows * width
        self._limit: int | None = None  # rows read back (set by truncate)

    @property
    def cid(self) -> int:
        """The column's id in its spill file."""
        return self._cid

    @property
    def in_memory(self) -> int:
        """Rows not yet spilled."""
        return len(self._flat) // self.width

    def append(self, row: Any) -> None:
        """Add a row: a float (width 1) or ``width`` floats."""
        flat = self._flat
        if self.width == 1:
            flat.append(row)
        elif len(row) == self.width:
            flat.extend(row)
        else:
            raise ValueError(f"column {self._cid}: a row of {len(row)} values, width {self.width}")
        if len(flat) >= self._block_values:
            self._store.spill(self._cid, flat, self.width)
            self._spilled += self.in_memory
            self._last = self._last_row()
            self._flat = []
            self._full = None

    def _last_row(self) -> Any:
        """The last row in memory, as it was appended (a float, or a tuple of ``width``)."""
        w = self.width
        return self._flat[-1] if w == 1 else tuple(self._flat[-w:])

    def __len__(self) -> int:
        n = self._spilled + self.in_memory
        return n if self._limit is None else min(n, self._limit)

    def truncate(self, n: int) -> None:
        """Read the column back as its first ``n`` rows (the rows after them stay in the file, unread)."""
        if n < len(self):
            self._limit = max(0, n)
            self._full = None

    def __bool__(self) -> bool:
        return len(self) > 0

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, int) and i == -1 and self._limit is None:
            if self._flat:
                return self._last_row()
            if self._last is not None:
                return self._last
            raise IndexError("empty series")
        return self.array()[i]

    def array(self) -> npt.NDArray[np.float64]:
        """The whole series: ``(n,)`` for width 1, else ``(n, width)`` (spilled blocks read after finish)."""
        if self._full is None or len(self._full) != len(self):
            parts = list(self._store.blocks(self._cid)) if self._spilled else []
            if self._flat:
                parts.append(np.asarray(self._flat, dtype=np.float64).reshape(-1, self.width))
            full = np.concatenate(parts) if parts else np.zeros((0, self.width))
            if self._limit is not None:
                full = full[: self._limit]
            self._full = full[:, 0] if self.width == 1 else full
        return self._full

    def __array__(self, dtype: Any = None, copy: Any = None) -> npt.NDArray[Any]:
        a = self.array()
        return a.astype(dtype) if dtype is not None else a

    def __iter__(self) -> Iterator[Any]:
        return iter(self.array())
