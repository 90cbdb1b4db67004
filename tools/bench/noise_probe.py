"""The machine's own noise, beside a real-time run: one fixed piece of work, repeated at the loop's rate.

::

    python -m tools.bench.noise_probe                      # 60 s at 200 Hz, normal policy
    python -m tools.bench.noise_probe --fifo 50            # as the ground station's loop thread runs
    python -m tools.bench.noise_probe --duration 600 --json /tmp/probe.json

Every iteration does the same arithmetic (pure Python floats, no allocation worth counting, no I/O,
no garbage), so whatever makes one iteration slower than the others is the machine's, not the
program's: the hypervisor taking the virtual CPU (``steal`` in ``/proc/stat``), another thread or
process on the core, an interrupt. Printed per iteration kind: wall and thread-CPU time (median, p99,
max) and how many iterations took more than 1, 2 and 5 ms longer than the median. A real-time
tick that is slow by the same amounts, at a similar rate, is the machine's noise too; one that is
slower than anything the probe saw is the program's.

``--touch-kib N`` also allocates N KiB each iteration, zero-fills (touches) and frees it, as a
tick's numpy arrays and buffers do (the allocator may hand back the same pages each time, so this
is memory traffic and allocator work, not necessarily new pages).

The work's size is picked once at the start to take ``--work-us`` (default 300 µs, a 1 + 6 control
tick's order) on this machine, so the figures scale to the loop's.

Beside it, in the same run, the same work back to back (no sleep between iterations; a block before
the paced run and one after it): the ratio *paced ÷ back to back* of the thread-CPU medians says how
much slower the same instructions run when the loop sleeps between them, as a real-time loop does,
than when the CPU stays busy, as a lockstep run does.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, TextIO


def _work(n: int) -> float:
    """``n`` rounds of float arithmetic (the same every call)."""
    x, y = 0.5, 0.25
    for i in range(n):
        x = x * 0.999 + y * 0.001 + i * 1e-9
        y = y * 0.998 + x * 0.002
    return x + y


def calibrate(work_us: float) -> int:
    """Rounds of :func:`_work` that take about ``work_us`` of thread CPU time here (median of 21)."""
    n = 1000
    while True:
        samples = []
        for _ in range(21):
            t0 = time.thread_time()
            _work(n)
            samples.append(time.thread_time() - t0)
        med = sorted(samples)[10]
        if med > 50e-6:
            return max(1, round(n * work_us * 1e-6 / med))
        n *= 4


def steal_ms() -> float | None:
    """The whole machine's stolen time so far (``/proc/stat`` ``cpu`` line, 8th field), in ms."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
        return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


def back_to_back(n: int, iterations: int, touch_kib: int = 0) -> list[float]:
    """Thread CPU [s] of ``iterations`` calls of the work, one right after the other."""
    cpus = []
    for _ in range(iterations):
        c0 = time.thread_time()
        _work(n)
        if touch_kib:
            bytearray(touch_kib * 1024)
        cpus.append(time.thread_time() - c0)
    return cpus


def run(duration_s: float, rate_hz: float, work_us: float, fifo: int | None, touch_kib: int = 0) -> dict[str, Any]:
    applied = None
    if fifo is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
            applied = f"fifo {fifo}"
        except (OSError, AttributeError) as exc:
            applied = f"refused ({exc})"
    n = calibrate(work_us)
    reference_n = max(50, min(1000, round(rate_hz)))
    reference = back_to_back(n, reference_n, touch_kib)
    period = 1.0 / rate_hz
    walls: list[float] = []
    cpus: list[float] = []
    lates: list[float] = []
    s0 = steal_ms()
    start = time.perf_counter()
    k = 0
    while True:
        due = start + k * period
        now = time.perf_counter()
        if now - start >= duration_s:
            break
        if due > now:
            time.sleep(due - now)
        w0 = time.perf_counter()
        lates.append(w0 - due)
        c0 = time.thread_time()
        _work(n)
        if touch_kib:
            bytearray(touch_kib * 1024)  # allocated, zero-filled (touched) and freed, as a tick's arrays are
        cpus.append(time.thread_time() - c0)
        walls.append(time.perf_counter() - w0)
        k += 1
    s1 = steal_ms()
    reference += back_to_back(n, reference_n, touch_kib)
    ref_med = _pct([x * 1e3 for x in reference], 0.5)
    out: dict[str, Any] = {
        "duration_s": duration_s,
        "rate_hz": rate_hz,
        "iterations": len(walls),
        "work_rounds": n,
        "scheduling": applied or "normal",
        "touch_kib": touch_kib,
        "steal_ms": None if s0 is None or s1 is None else round(s1 - s0, 1),
    }
    for name, xs in (("wall_ms", walls), ("cpu_ms", cpus), ("lateness_ms", lates)):
        ms = [x * 1e3 for x in xs]
        med = _pct(ms, 0.5)
        out[name] = {
            "p50": round(med, 4),
            "p99": round(_pct(ms, 0.99), 4),
            "max": round(max(ms), 4) if ms else float("nan"),
            **{f"over_median_plus_{d}ms": sum(1 for x in ms if x > med + d) for d in (1, 2, 5)},
        }
    out["back_to_back_cpu_ms"] = {"iterations": len(reference), "p50": round(ref_med, 4)}
    out["paced_over_back_to_back"] = round(out["cpu_ms"]["p50"] / ref_med, 3) if ref_med > 0 else None
    return out


def render(r: dict[str, Any]) -> str:
    rows = [
        f"noise probe: {r['iterations']} iterations of fixed work ({r['work_rounds']} rounds) at "
        f"{r['rate_hz']:g} Hz for {r['duration_s']:g} s, {r['scheduling']}"
        + (f", {r['touch_kib']} KiB allocated and zero-filled each" if r["touch_kib"] else "")
        + f"; machine steal {r['steal_ms']} ms",
        "",
        "| per iteration | p50 [ms] | p99 [ms] | max [ms] | > p50 + 1 ms | > p50 + 2 ms | > p50 + 5 ms |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, label in (("wall_ms", "wall"), ("cpu_ms", "thread CPU"), ("lateness_ms", "wake-up lateness")):
        x = r[name]
        rows.append(
            f"| {label} | {x['p50']:.3f} | {x['p99']:.3f} | {x['max']:.3f} | {x['over_median_plus_1ms']} | "
            f"{x['over_median_plus_2ms']} | {x['over_median_plus_5ms']} |"
        )
    b = r["back_to_back_cpu_ms"]
    rows += [
        "",
        f"The same work back to back ({b['iterations']} iterations, half before and half after): thread CPU "
        f"p50 {b['p50']:.3f} ms; paced ÷ back to back {r['paced_over_back_to_back']}×.",
    ]
    return "\n".join(rows)


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.noise_probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds")
    p.add_argument("--rate", type=float, default=200.0, help="iterations a second (the loop's rate)")
    p.add_argument("--work-us", type=float, default=300.0, help="CPU time of one iteration's work")
    p.add_argument("--fifo", type=int, default=None, help="run under SCHED_FIFO at this priority")
    p.add_argument("--touch-kib", type=int, default=0, help="also allocate, touch and free this much memory")
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    a = p.parse_args(argv)
    out = stdout or sys.stdout
    r = run(a.duration, a.rate, a.work_us, a.fifo, a.touch_kib)
    print(render(r), file=out)
    if a.json is not None:
        a.json.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
