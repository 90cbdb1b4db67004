"""Garbage-collector pauses of a real-time run: measured, and kept short.

CPython's cyclic collector stops the whole interpreter while it runs. A collection of the oldest
generation walks every container object the process holds (the loaded libraries, the config, the
run's state: hundreds of thousands of objects), which on this machine takes tens of milliseconds: a
real-time tick that falls on one is late by that much. :class:`GcWatch` records every collection's
duration (``gc.callbacks``) for the run's summary, and with ``freeze`` moves everything alive when the
loop starts into the permanent generation (``gc.freeze()``), so that later collections only walk what
the run itself allocated since.
"""

from __future__ import annotations

import gc
import time
from array import array
from typing import Any


class GcWatch:
    """Records the pause of every garbage collection between :meth:`start` and :meth:`stop`."""

    def __init__(self) -> None:
        self.pauses_ms = array("f")
        self.generations = array("b")
        self.frozen_objects = 0
        self.total_ms = 0.0  # every pause so far, summed: a tick's share is the difference across it
        self._t0 = 0.0
        self._on = False

    def _callback(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            ms = (time.perf_counter() - self._t0) * 1e3
            self.total_ms += ms
            self.pauses_ms.append(ms)
            self.generations.append(int(info.get("generation", -1)))

    def start(self, freeze: bool, collect: bool = True) -> None:
        """Watch from now on; with ``freeze`` everything alive now goes to the permanent generation, after
        a full collection if ``collect`` (so that what is garbage now is not frozen; without it, that
        garbage waits until :meth:`stop` unfreezes it)."""
        if freeze:
            if collect:
                gc.collect()
            gc.freeze()
            self.frozen_objects = gc.get_freeze_count()
        gc.callbacks.append(self._callback)
        self._on = True

    def stop(self) -> None:
        if self._on:
            gc.callbacks.remove(self._callback)
            self._on = False
        if self.frozen_objects:
            gc.unfreeze()

    def summary(self) -> dict[str, Any]:
        """Per generation: collections, longest and total pause (ms); the number of frozen objects."""
        out: dict[str, Any] = {"frozen_objects": self.frozen_objects}
        for g in (0, 1, 2):
            p = [ms for ms, gen in zip(self.pauses_ms, self.generations, strict=True) if gen == g]
            out[f"gen{g}"] = {
                "collections": len(p),
                "max_ms": round(max(p), 3) if p else 0.0,
                "total_ms": round(sum(p), 3),
            }
        return out
