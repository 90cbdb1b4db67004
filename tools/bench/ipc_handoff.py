"""What handing a lockstep tick to another process would cost: round trips through a pipe and through a
spinning shared-memory flag, side by side, between two processes of this interpreter.

The question it answers (``docs/benchmarks-history.md``, Session 20): could the simulator run in a second
process, stepping while the ground station writes its log and series after a tick's commands are out,
so that a lockstep run uses both cores? Each tick would then hand the commands over and the next frame
back: one round trip. A round trip through a blocking pipe wakes the other process through the
scheduler; a spinning flag in shared memory needs no system call but keeps both CPUs busy.

    python -m tools.bench.ipc_handoff [--trips 20000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from multiprocessing import shared_memory
from typing import TextIO

PAYLOAD = b"x" * 40
"""About a tick's commands for Case 1 (three encoded setpoints)."""


def pipe_round_trips(trips: int) -> float:
    """Mean round trip [µs] through two pipes to a forked echo process (blocking reads)."""
    r1, w1 = os.pipe()
    r2, w2 = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        try:
            for _ in range(trips):
                os.write(w2, os.read(r1, 64))
        finally:
            os._exit(0)
    try:
        t0 = time.perf_counter()
        for _ in range(trips):
            os.write(w1, PAYLOAD)
            os.read(r2, 64)
        return (time.perf_counter() - t0) / trips * 1e6
    finally:
        os.waitpid(pid, 0)
        for fd in (r1, w1, r2, w2):
            os.close(fd)


def spin_round_trips(trips: int) -> float:
    """Mean round trip [µs] through a shared-memory counter each side spins on (no system call)."""
    shm = shared_memory.SharedMemory(create=True, size=16)
    try:
        buf = shm.buf
        assert buf is not None  # an open segment
        flags = buf.cast("Q")
        flags[0] = flags[1] = 0
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            try:
                for i in range(1, trips + 1):
                    while flags[0] != i:
                        pass
                    flags[1] = i
            finally:
                os._exit(0)
        try:
            t0 = time.perf_counter()
            for i in range(1, trips + 1):
                flags[0] = i
                while flags[1] != i:
                    pass
            return (time.perf_counter() - t0) / trips * 1e6
        finally:
            os.waitpid(pid, 0)
            flags.release()
    finally:
        shm.close()
        shm.unlink()


def measure(trips: int, repeat: int, out: TextIO) -> tuple[float, float]:
    """Both, alternating, ``repeat`` times; prints each run and the medians; returns (pipe, spin) [µs]."""
    runs: dict[str, list[float]] = {"pipe": [], "spin": []}
    kinds: dict[str, Callable[[int], float]] = {"pipe": pipe_round_trips, "spin": spin_round_trips}
    for _ in range(repeat):
        for name, fn in kinds.items():
            runs[name].append(fn(trips))
    med = {k: statistics.median(v) for k, v in runs.items()}
    print(f"round trip between two processes, {trips} trips, {repeat} runs each (mean per run [µs]):", file=out)
    for name, label in (("pipe", "blocking pipe"), ("spin", "shared-memory spin")):
        vals = " ".join(f"{v:.2f}" for v in runs[name])
        print(f"  {label:<19} {vals}  median {med[name]:.2f} µs", file=out)
    print(f"  pipe / spin: {med['pipe'] / med['spin']:.1f}×", file=out)
    return med["pipe"], med["spin"]


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    out = stdout if stdout is not None else sys.stdout
    p = argparse.ArgumentParser(prog="python -m tools.bench.ipc_handoff", description=__doc__.splitlines()[0])
    p.add_argument("--trips", type=int, default=20000)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    if args.trips < 1 or args.repeat < 1:
        p.error("--trips and --repeat must be >= 1")
    measure(args.trips, args.repeat, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
