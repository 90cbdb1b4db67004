"""Importing the package first keeps OpenBLAS (numpy's and scipy's) to the calling thread: no worker
threads to busy-wait, nor to be put under ``SCHED_FIFO`` with the process's other threads in a
real-time run (``ground_station/__init__.py``). Each case runs in a fresh interpreter, since the
setting only acts before numpy is first imported."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc/self/task")

_PROBE = (
    "import os, sys\n"
    "if sys.argv[1] == 'package-first':\n"
    "    import ground_station\n"
    "import numpy, scipy.linalg\n"
    "a = numpy.random.default_rng(0).random((400, 400))\n"
    "a @ a; scipy.linalg.solve(a + 400 * numpy.eye(400), a)  # large enough to wake BLAS workers\n"
    "print(os.environ.get('OPENBLAS_NUM_THREADS', '-'), len(os.listdir('/proc/self/task')))\n"
)


def _probe(order: str, threads_env: str | None) -> tuple[str, int]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if threads_env is not None:
        env["OPENBLAS_NUM_THREADS"] = threads_env
    out = subprocess.run([sys.executable, "-c", _PROBE, order], env=env, capture_output=True, text=True, check=True)
    setting, threads = out.stdout.split()
    return setting, int(threads)


def test_the_package_imported_first_leaves_openblas_one_thread() -> None:
    assert _probe("package-first", None) == ("1", 1)


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS starts no worker on one CPU")
def test_without_it_openblas_starts_workers() -> None:
    # what the setting prevents: numpy's and scipy's OpenBLAS each start workers of their own
    setting, threads = _probe("numpy-first", None)
    assert setting == "-"
    assert threads > 1


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS starts no worker on one CPU")
def test_an_operators_own_setting_is_kept() -> None:
    setting, threads = _probe("package-first", "2")
    assert setting == "2"
    assert threads > 1
