"""FTCC ground station.

Importing the package points numba's on-disk cache (the compiled control-tick kernels) at a
directory named after a hash of every kernel source file, unless ``NUMBA_CACHE_DIR`` is set already.
numba invalidates a cached function only when *its own* file changes, not when a function it calls
in another file does (``control/kernels.py`` calls ``control/dense_qp.py``): an edited solver would
otherwise keep running its old compiled code. With the hash, any edit to any kernel file compiles
everything afresh (≈ 23 s once, 2026-12-15), and nothing stale is ever loaded.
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
