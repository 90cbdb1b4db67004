"""FTCC ground station.

Importing the package points numba's on-disk cache (the compiled control-tick kernels) at a
directory named after a hash of every kernel source file, unless ``NUMBA_CACHE_DIR`` is set already.
numba invalidates a cached function only when *its own* file changes, not when a function it calls
in another file does (``control/kernels.py`` calls ``control/dense_qp.py``): an edited solver would
otherwise keep running its old compiled code. With the hash, any edit to any kernel file compiles
everything afresh (≈ 23 s once, 2026-12-15), and nothing stale is ever loaded.

It also asks OpenBLAS (numpy's and scipy's) for one thread, unless ``OPENBLAS_NUM_THREADS`` is set
already; it takes effect if nothing imported numpy or scipy before this package. Every matrix the
program multiplies or factorises is small, so BLAS worker threads only cost: each library starts one
per extra CPU, and after a call large enough to wake them (imports, the set-up's Riccati equations)
they busy-wait for their next job before they sleep: 0.45 s of CPU on the other core in a paper
Case 1 run, 0.12 s of it after the run had started (``perf record -e cpu-clock`` and the threads'
CPU times, 2026-12-22; none of it inside a real-time loop, sampled each second). A real-time run
puts every thread of the process under ``SCHED_FIFO`` (:mod:`ground_station.rt_priority`), so a
worker woken inside the loop would spin above the simulated fleet and every normal task on its CPU.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

_KERNEL_SOURCES = (
    "control/dense_qp.py",
    "control/kernels.py",
    "control/uav_kernel.py",
    "ftcc/kernels.py",
    "tracker_kernel.py",
    "../sim_backends/kernels.py",
)


def _numba_cache_dir() -> Path:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for rel in _KERNEL_SOURCES:
        try:
            h.update((here / rel).read_bytes())
        except OSError:
            h.update(rel.encode())
    try:
        home_cache = Path.home() / ".cache"
    except RuntimeError:  # no home directory (some service accounts)
        home_cache = Path(tempfile.gettempdir())
    base = Path(os.environ.get("XDG_CACHE_HOME") or home_cache)
    return base / "ftcc-ground-station" / "numba" / h.hexdigest()[:16]


if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = str(_numba_cache_dir())
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
