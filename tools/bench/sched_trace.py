"""Where the real-time loop thread was when a tick ran long: a kernel scheduler trace of a real-time run.

::

    sudo python -m tools.bench.sched_trace                       # hexagon_hil, 60 s, traced
    sudo python -m tools.bench.sched_trace --duration 600 --keep /tmp/st1
    python -m tools.bench.sched_trace --analyse /tmp/st1         # read a kept trace again

A tick's ``summary.json`` → ``loop.slowest_ticks`` row says how long it took (wall), how much of that the
loop thread ran (CPU) and how often it waited (``waits``: voluntary context switches) or was preempted.
Wall ≫ CPU with one wait means the thread was off the CPU, blocked in the kernel, but not on what.
This tool answers that from the kernel's own record, the tracefs ring buffer
(``/sys/kernel/tracing``, root only; nothing is installed):

* ``sched:sched_switch`` on every CPU: who ran, when, and the state a task left the CPU in;
* ``sched:sched_waking`` of the loop thread: who woke it (the task running the wake-up);
* ``raw_syscalls:sys_enter`` of the loop thread: the system call it blocked in (the last one entered).

The trace clock is ``mono``, ``CLOCK_MONOTONIC``, the run's own clock (``loop.clock_epoch_ns`` is its
t = 0), so each slow tick and each overrun is placed in the trace exactly. For each it prints the loop
thread's spells off the CPU (the call it was in, the state it left in, who woke it and how long it then
waited to run) and what ran on each CPU meanwhile. Then, over the whole loop, the loop thread's spells
off the CPU grouped by call and waker.

The tracer's cost: a few hundred ns per event in the kernel; the trace is read after the run, so nothing
reads it during the run. The ring buffer is sized by ``--buffer-mib`` per CPU; if it fills, the oldest
events are overwritten and the report says so (the trace's first event is after the loop's start).
The tracer's settings are put back afterwards.
"""

from __future__ import annotations

import argparse
import bisect
import json
import re
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, TextIO

from tools.bench.realtime_bench import CONFIG, REPO, run_command

TRACEFS: Final = Path("/sys/kernel/tracing")
# sys_enter alone names the call a task blocks in (the last one it entered); sys_exit would double the
# trace (the loop makes ≈ 10 000 calls a second) for nothing the report uses
EVENTS: Final = ("sched/sched_switch", "sched/sched_waking", "raw_syscalls/sys_enter")
TRACE_FILE: Final = "trace.txt"

# x86-64 numbers of the calls a Python process blocks in (the rest print as their number)
SYSCALLS: Final = {
    0: "read", 1: "write", 7: "poll", 20: "writev", 23: "select", 24: "sched_yield", 35: "nanosleep",
    44: "sendto", 45: "recvfrom", 46: "sendmsg", 47: "recvmsg", 202: "futex", 230: "clock_nanosleep",
    232: "epoll_wait", 270: "pselect6", 271: "ppoll", 281: "epoll_pwait", 288: "accept4", 441: "epoll_pwait2",
}  # fmt: skip

# "<comm>-<tid> (<tgid>) [cpu] flags seconds.micros: event: body" (the tgid with options/record-tgid)
_LINE: Final = re.compile(
    r"^\s*(?P<task>.+?-\d+)\s+(?:\(\s*(?P<tgid>[\d-]+)\)\s+)?\[(?P<cpu>\d+)\]\s+(?P<flags>\S+)\s+(?P<ts>\d+\.\d+):\s+(?P<ev>\w+):\s(?P<body>.*)$"
)
_SWITCH: Final = re.compile(
    r"prev_comm=(?P<pc>.*?) prev_pid=(?P<pp>\d+) prev_prio=(?P<pprio>\d+) prev_state=(?P<ps>\S+) ==> "
    r"next_comm=(?P<nc>.*?) next_pid=(?P<np>\d+) next_prio=(?P<nprio>\d+)"
)
_WAKING: Final = re.compile(r"comm=(?P<c>.*?) pid=(?P<p>\d+) prio=(?P<prio>\d+)")
_SYS_ENTER: Final = re.compile(r"NR (?P<nr>-?\d+) ")


class TraceError(RuntimeError):
    """The kernel tracer cannot be used here (no tracefs, not root) or was left in use by someone else."""


def syscall_name(nr: int | None) -> str:
    if nr is None:
        return "user space"
    return SYSCALLS.get(nr, f"NR {nr}")


# --- the tracer -------------------------------------------------------------------------------------------


class Tracefs:
    """The kernel's ring buffer, set up for one traced run and put back as it was (:meth:`restore`)."""

    def __init__(self, root: Path = TRACEFS) -> None:
        if not (root / "trace").exists():
            raise TraceError(f"{root}: no tracefs here (mount -t tracefs nodev {root})")
        try:
            (root / "tracing_on").write_text((root / "tracing_on").read_text())
        except OSError as e:
            raise TraceError(f"{root}: not writable ({e.strerror}); run as root") from e
        self.root = root
        self._saved = {name: self._read(name) for name in ("trace_clock", "buffer_size_kb", "tracing_on")}
        self._saved_tgid = self._read("options/record-tgid")

    def _read(self, name: str) -> str:
        return (self.root / name).read_text().strip()

    def _write(self, name: str, text: str) -> None:
        (self.root / name).write_text(text)

    def set_up(self, buffer_mib: int, loop_tid: int) -> None:
        """Trace the scheduler on every CPU and ``loop_tid``'s wake-ups and system calls."""
        self._write("tracing_on", "0")
        self._write("trace_clock", "mono")
        self._write("buffer_size_kb", str(buffer_mib * 1024))
        self._write("options/record-tgid", "1")
        self._write("trace", "")
        for ev in EVENTS:
            flt = (
                ""
                if ev == "sched/sched_switch"
                else (f"pid == {loop_tid}" if "waking" in ev else f"common_pid == {loop_tid}")
            )
            self._write(f"events/{ev}/filter", flt or "0")
            self._write(f"events/{ev}/enable", "1")
        self._write("tracing_on", "1")

    def stop(self) -> None:
        self._write("tracing_on", "0")

    def save(self, path: Path) -> int:
        """Copy the trace's text to ``path``; its size in bytes."""
        with open(self.root / "trace", "rb") as src, open(path, "wb") as dst:
            while chunk := src.read(1 << 20):
                dst.write(chunk)
        return path.stat().st_size

    def restore(self) -> None:
        self._write("tracing_on", "0")
        for ev in EVENTS:
            self._write(f"events/{ev}/enable", "0")
            self._write(f"events/{ev}/filter", "0")
        self._write("trace_clock", self._saved["trace_clock"].split("[")[1].split("]")[0])
        self._write("options/record-tgid", self._saved_tgid)
        self._write("trace", "")
        kb = self._saved["buffer_size_kb"].split()[0]
        self._write("buffer_size_kb", kb if kb.isdigit() else "1408")
        self._write("tracing_on", self._saved["tracing_on"])


# --- reading the trace ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Event:
    ts_s: float  # CLOCK_MONOTONIC
    cpu: int
    task: str  # "comm-tid" of the task the event ran in
    tgid: int | None
    name: str
    body: str
    flags: str = "...."  # irqs-off, need-resched, hard/soft interrupt ('h', 's', 'H', 'z'), preempt depth

    @property
    def in_interrupt(self) -> bool:
        """The event ran in an interrupt: a wake-up from it is a timer's or a device's, not ``task``'s."""
        return len(self.flags) > 2 and self.flags[2] in "hHsz"


def read_events(lines: Iterable[str]) -> Iterator[Event]:
    """The trace's events in order; comment lines and lines of another format are skipped."""
    for line in lines:
        if line.startswith("#"):
            continue
        m = _LINE.match(line)
        if m is None:
            continue
        tgid = m["tgid"]
        yield Event(
            float(m["ts"]),
            int(m["cpu"]),
            m["task"],
            int(tgid) if tgid and tgid.isdigit() else None,
            m["ev"],
            m["body"],
            m["flags"],
        )


@dataclass(frozen=True, slots=True)
class OffCpu:
    """One spell of the loop thread off the CPU."""

    start_s: float
    end_s: float
    state: str  # prev_state when it left: S (waiting), D (uninterruptible), R / R+ (preempted)
    syscall: int | None  # the system call it was in (None: it was preempted in user space)
    next_task: str  # what its CPU ran instead, first
    # the task that woke it ("comm-tid"); "irq" + the task it interrupted: a timer's expiry or a device's
    # interrupt; None: it was preempted, or the wake-up was not seen
    waker: str | None
    woken_s: float | None

    @property
    def ms(self) -> float:
        return (self.end_s - self.start_s) * 1e3

    @property
    def call(self) -> str:
        """What took it off the CPU: the system call it blocked in, or "preempted"."""
        return "preempted" if self.state.startswith("R") else syscall_name(self.syscall)

    @property
    def wake_to_run_ms(self) -> float | None:
        return None if self.woken_s is None else (self.end_s - self.woken_s) * 1e3


@dataclass(frozen=True, slots=True)
class Spell:
    """A task on a CPU from ``start_s`` to ``end_s``."""

    cpu: int
    task: str
    prio: int
    start_s: float
    end_s: float


@dataclass
class Trace:
    """The loop thread's spells off the CPU, and the CPUs' spells inside ``windows``."""

    loop_tid: int
    off: list[OffCpu] = field(default_factory=list)
    spells: list[Spell] = field(default_factory=list)
    first_s: float | None = None
    last_s: float | None = None
    events: int = 0


def analyse(events: Iterable[Event], loop_tid: int, windows: list[tuple[float, float]]) -> Trace:
    """Follow the loop thread through the trace: each time it leaves a CPU (the switch's prev_state, the
    call it entered last and has not left), who woke it, when it ran again. Keep the CPUs' spells that
    overlap ``windows`` (monotonic seconds)."""
    out = Trace(loop_tid)
    spans = sorted(windows)
    starts = [a for a, _ in spans]
    in_syscall: int | None = None
    left: tuple[float, str, int | None, str] | None = None  # (ts, state, syscall, next task)
    woken: tuple[float, str] | None = None
    on_cpu: dict[int, tuple[str, int, float]] = {}  # cpu → (task, prio, since)

    def overlaps(a: float, b: float) -> bool:
        i = bisect.bisect_right(starts, b)
        return any(spans[j][1] >= a for j in range(max(0, i - 8), i))

    for ev in events:
        out.events += 1
        if out.first_s is None:
            out.first_s = ev.ts_s
        out.last_s = ev.ts_s
        if ev.name == "sched_switch":
            m = _SWITCH.match(ev.body)
            if m is None:
                continue
            prev = f"{m['pc']}-{m['pp']}"
            cur = on_cpu.get(ev.cpu)
            if cur is not None and spans and overlaps(cur[2], ev.ts_s):
                out.spells.append(Spell(ev.cpu, cur[0], cur[1], cur[2], ev.ts_s))
            elif cur is None and spans and overlaps(ev.ts_s - 1e-3, ev.ts_s):
                out.spells.append(Spell(ev.cpu, prev, int(m["pprio"]), ev.ts_s, ev.ts_s))
            on_cpu[ev.cpu] = (f"{m['nc']}-{m['np']}", int(m["nprio"]), ev.ts_s)
            if int(m["pp"]) == loop_tid:
                left = (ev.ts_s, m["ps"], in_syscall, f"{m['nc']}-{m['np']}")
                woken = None
            elif int(m["np"]) == loop_tid and left is not None:
                t0, state, call, nxt = left
                preempted = state.startswith("R")
                waker = None if preempted or woken is None else woken[1]
                woken_s = None if preempted or woken is None else woken[0]
                out.off.append(OffCpu(t0, ev.ts_s, state, call, nxt, waker, woken_s))
                left = None
        elif ev.name == "sched_waking":
            m = _WAKING.match(ev.body)
            if m is not None and int(m["p"]) == loop_tid and left is not None:
                woken = (ev.ts_s, f"irq in {ev.task}" if ev.in_interrupt else ev.task)
        elif ev.name == "sys_enter":
            m = _SYS_ENTER.match(ev.body)
            if m is not None:
                in_syscall = int(m["nr"])
        elif ev.name == "sys_exit":
            in_syscall = None
    return out


# --- the report -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Window:
    """A stretch of the run to explain: a slow tick, or the wait before an overrun's late tick."""

    label: str
    start_s: float  # run time (the loop's clock)
    end_s: float
    cpu_ms: float | None = None  # a slow tick's loop-thread CPU time (its thread clock), None: an overrun
    due_s: float | None = None  # an overrun's due time (run time), if its event has it

    @property
    def is_tick(self) -> bool:
        return self.cpu_ms is not None


def windows_of(summary: dict[str, Any], events: list[dict[str, Any]]) -> list[Window]:
    loop = summary.get("loop") or {}
    dt = 1.0 / float(loop.get("inner_rate_hz") or 200.0)
    out = [
        Window(
            f"slow tick {t['k']} at {t['t_s']:.4f} s: {t['ms']:.3f} ms wall, {t['cpu_ms']:.3f} ms CPU, "
            f"waits {t.get('waits', '?')}, preempted {t.get('preempted', '?')}, to its commands "
            f"{t.get('to_commands_ms', '?')} ms",
            float(t["t_s"]),
            float(t["t_s"]) + float(t["ms"]) * 1e-3,
            float(t["cpu_ms"]),
        )
        for t in loop.get("slowest_ticks") or []
    ]
    for e in events:
        if e.get("type") == "overrun":
            late = float(e.get("late_ms", 0.0)) * 1e-3
            if "due_s" in e:  # from when it was due (its frame's arrival, or its window's end) to its start
                due = float(e["due_s"])
                a, b = due - 0.5e-3, due + late
            else:  # an older run: due somewhere in its period (t_s: the period's end) or the half after
                due = float(e["t_s"]) - dt
                a, b = due, float(e["t_s"]) + 0.5 * dt + late
            label = f"overrun, tick due at {due:.4f} s started {late * 1e3:.3f} ms late"
            out.append(Window(label, a, b, due_s=due if "due_s" in e else None))
    return out


LATE_WAKE_MS: Final = 0.3
"""A loop thread woken this long before it ran was kept off a CPU it should have had at once (it runs
at the highest priority of the machine's real-time tasks)."""


def verdict(win: Window, offs: list[OffCpu], on_cpu_ms: float, off_cpu_ms: float, epoch_s: float = 0.0) -> str:
    """What a window's time went to, the largest first. The text before its first colon names the class
    (the report counts windows per class).

    * *host took the CPU*: the kernel had the loop thread running (``on_cpu_ms``, from the trace) for
      longer than its thread clock advanced (``win.cpu_ms``): with paravirtual steal-time accounting the
      thread clock leaves out the time the hypervisor ran something else on this virtual CPU;
    * *woken late*: woken, and on a CPU only ``LATE_WAKE_MS`` or more later (its CPU was idle and did
      not come back at once — a virtual CPU the host was not running — or ran a lower-priority task in
      the kernel, which a kernel without full preemption does not interrupt);
    * *preempted*: taken off its CPU by a task of a higher priority (the kernel's own threads);
    * *waited*: off the CPU inside the tick (``off_cpu_ms``), in a call (the interpreter lock, a
      blocking send);
    * *handed over late*: an overrun whose loop thread was woken (by the receive thread, with the frame)
      ``LATE_WAKE_MS`` or more after the frame's arrival, the time it was due (``win.due_s``);
    * *no frame*: an overrun whose tick waited for a mocap frame to its window's end;
    * *ran*: none of these: the tick's own work (CPU ≈ wall).
    """
    wall_ms = (win.end_s - win.start_s) * 1e3
    late = max((o.wake_to_run_ms or 0.0 for o in offs), default=0.0)
    late_o = max(offs, key=lambda o: o.wake_to_run_ms or 0.0) if offs else None
    pre = max((o for o in offs if o.call == "preempted"), key=lambda o: o.ms, default=None)
    pre_ms = 0.0 if pre is None else pre.ms
    pre_text = "" if pre is None else f"preempted: {pre.ms:.2f} ms, by {pre.next_task}"
    if win.is_tick:
        assert win.cpu_ms is not None
        stolen = on_cpu_ms - win.cpu_ms
        waited = off_cpu_ms
        candidates = [(stolen, f"host took the CPU: ≈ {stolen:.2f} ms of {wall_ms:.2f} ms, the loop on a CPU "
                                f"{on_cpu_ms:.2f} ms by the kernel's trace, its thread clock {win.cpu_ms:.2f} ms"),
                      (late, f"woken late: ran {late:.2f} ms after its wake-up"),
                      (pre_ms, pre_text),
                      (waited, f"waited: {waited:.2f} ms off the CPU in the tick")]  # fmt: skip
        best = max(candidates, key=lambda c: c[0])
        if best[0] >= LATE_WAKE_MS and best[0] >= 0.2 * wall_ms:
            return best[1]
        return f"ran: {win.cpu_ms:.2f} ms of CPU in {wall_ms:.2f} ms"
    if pre_ms >= LATE_WAKE_MS and pre_ms >= late:
        return pre_text
    last = offs[-1] if offs else None
    if win.due_s is not None and last is not None and last.woken_s is not None and last.waker is not None:
        handed_ms = (last.woken_s - epoch_s - win.due_s) * 1e3
        if handed_ms >= LATE_WAKE_MS and handed_ms >= late and not last.waker.startswith("irq in "):
            return f"handed over late: woken {handed_ms:.2f} ms after it was due, by {last.waker}"
    if late >= LATE_WAKE_MS and late_o is not None:
        return f"woken late: ran {late:.2f} ms after its wake-up (woken in {late_o.call} by {late_o.waker})"
    if offs and offs[-1].call == "futex" and (offs[-1].waker or "").startswith("irq in "):
        return "no frame: the tick waited for a mocap frame to the end of its window"
    return f"ran: the ticks before it took the time ({on_cpu_ms:.2f} ms on a CPU in the window)"


def waker_class(waker: str | None, names: dict[str, str]) -> str:
    """A waker as the whole-trace table groups it: a thread's name, a command's, or "interrupt"."""
    if waker is None:
        return "–"
    if waker.startswith("irq in "):
        return "interrupt"
    comm, tid = waker.rsplit("-", 1)
    return names.get(tid, comm)


def _fmt_task(task: str, names: dict[str, str]) -> str:
    tid = task.rsplit("-", 1)[-1]
    name = names.get(tid)
    return f"{task} ({name})" if name else task


def prio_text(prio: int) -> str:
    """A kernel priority as ``chrt`` shows it: 0–99 are real-time (kernel 99 − rtprio), 100–139 normal."""
    return f"rt {99 - prio}" if prio < 100 else f"normal {prio - 120:+d}"


def report(
    trace: Trace,
    wins: list[Window],
    epoch_s: float,
    names: dict[str, str],
    out: TextIO,
    min_ms: float,
    loop_s: tuple[float, float] = (-float("inf"), float("inf")),
) -> dict[str, Any]:
    """Print each window's off-CPU spells and CPU spells, then the loop's spells (those starting inside
    ``loop_s``, run time) by call and waker; return the same as a dict (for ``--json``)."""
    w = out.write
    result: dict[str, Any] = {"events": trace.events, "windows": [], "groups": []}
    verdicts: dict[str, int] = defaultdict(int)
    if trace.first_s is not None and trace.last_s is not None:
        w(f"trace: {trace.events} events, {trace.first_s - epoch_s:.3f} … {trace.last_s - epoch_s:.3f} s of run time\n")
    for win in wins:
        a, b = epoch_s + win.start_s, epoch_s + win.end_s
        offs = [o for o in trace.off if o.end_s > a and o.start_s < b and o.ms >= 0.02]
        covered = trace.first_s is not None and trace.first_s <= a
        w(f"\n## {win.label}\n")
        if not covered:
            w("   (not in the trace: the ring buffer had overwritten it, or the trace started later)\n")
        rows = []
        for o in offs:
            wake = "" if o.wake_to_run_ms is None else f", ran {o.wake_to_run_ms:.3f} ms after"
            w(
                f"   off the CPU {o.start_s - epoch_s:.5f} s, {o.ms:.3f} ms, state {o.state}, "
                f"{o.call}; replaced by {_fmt_task(o.next_task, names)}; woken by "
                f"{_fmt_task(o.waker, names) if o.waker else '–'}{wake}\n"
            )
            rows.append({"t_s": o.start_s - epoch_s, "ms": o.ms, "state": o.state, "call": o.call,
                         "next": o.next_task, "waker": o.waker, "wake_to_run_ms": o.wake_to_run_ms})  # fmt: skip
        busy: dict[tuple[int, str, int], float] = defaultdict(float)
        for s in trace.spells:
            lo, hi = max(a, s.start_s), min(b, s.end_s)
            if hi > lo:
                busy[(s.cpu, s.task, s.prio)] += hi - lo
        for (cpu, task, prio), secs in sorted(busy.items(), key=lambda kv: (kv[0][0], -kv[1])):
            if secs * 1e3 >= 0.05:
                w(f"   CPU {cpu}: {_fmt_task(task, names)} ({prio_text(prio)}) ran {secs * 1e3:.3f} ms\n")
        ran = [{"cpu": c, "task": t, "prio": p, "ms": s * 1e3} for (c, t, p), s in busy.items()]
        on_ms = 1e3 * sum(secs for (_, task, _), secs in busy.items() if task.rsplit("-", 1)[-1] == str(trace.loop_tid))
        off_ms = 1e3 * sum(max(0.0, min(b, o.end_s) - max(a, o.start_s)) for o in offs)
        why = verdict(win, offs, on_ms, off_ms, epoch_s) if covered else "not in the trace"
        verdicts[why.split(":")[0]] += 1
        w(f"   => {why}\n")
        result["windows"].append({"label": win.label, "covered": covered, "off_cpu": rows, "ran": ran, "verdict": why})
    if verdicts:
        w("\n## Why, window by window\n")
        for why, n in sorted(verdicts.items(), key=lambda kv: -kv[1]):
            w(f"   {n:3d} × {why}\n")
    result["verdicts"] = dict(verdicts)
    groups: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for o in trace.off:
        if o.ms >= min_ms and loop_s[0] <= o.start_s - epoch_s <= loop_s[1]:
            groups[(o.call, o.state, waker_class(o.waker, names))].append(o.ms)
    w(f"\n## The loop thread's spells off the CPU of ≥ {min_ms} ms in the loop (call, state, waker)\n")
    for (call, state, waker), ms in sorted(groups.items(), key=lambda kv: -max(kv[1])):
        w(f"   {call:<16} {state:<3} woken by {waker:<28} {len(ms):6d} spells, ")
        w(f"max {max(ms):.3f} ms, total {sum(ms):.1f} ms\n")
        result["groups"].append({"call": call, "state": state, "waker": waker, "count": len(ms),
                                 "max_ms": max(ms), "total_ms": sum(ms)})  # fmt: skip
    return result


def analyse_dir(run_dir: Path, out: TextIO, min_ms: float) -> dict[str, Any]:
    """Read a kept run (its ``summary.json``, ``events.jsonl``, ``trace.txt``) and report on it."""
    summary = json.loads((run_dir / "summary.json").read_text())
    loop = summary.get("loop") or {}
    tid, epoch = loop.get("loop_thread_id"), loop.get("clock_epoch_ns")
    if tid is None or epoch is None:
        raise TraceError(f"{run_dir}/summary.json: no loop.loop_thread_id / clock_epoch_ns (not a real-time run?)")
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines() if line.strip()]
    wins = windows_of(summary, events)
    epoch_s = int(epoch) * 1e-9
    names = {str(k): str(v) for k, v in (loop.get("threads") or {}).items()}
    names[str(tid)] = "the loop"
    with open(run_dir / TRACE_FILE, encoding="utf-8", errors="replace") as f:
        trace = analyse(read_events(f), int(tid), [(epoch_s + x.start_s, epoch_s + x.end_s) for x in wins])
    end_s = (int(loop.get("ticks") or 0) + int(loop.get("skipped_ticks") or 0)) / float(
        loop.get("inner_rate_hz") or 200.0
    )
    return report(trace, wins, epoch_s, names, out, min_ms, (0.0, end_s))


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    """The command; a machine or run it cannot trace (no tracefs, not root, not a real-time run) is
    refused in one line on stderr, exit code 2, before any run starts (tracefs is checked first)."""
    try:
        return _main(argv, stdout)
    except TraceError as exc:
        print(f"sched_trace: {exc}", file=sys.stderr)
        return 2


def _main(argv: list[str] | None, stdout: TextIO | None) -> int:
    out = stdout or sys.stdout
    ap = argparse.ArgumentParser(prog="python -m tools.bench.sched_trace", description=__doc__.split("\n\n")[0])
    ap.add_argument("config", nargs="?", type=Path, default=CONFIG)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of experiment (default 60)")
    ap.add_argument("--keep", type=Path, help="run directory to keep (default: a temporary one, removed)")
    ap.add_argument("--buffer-mib", type=int, default=512, help="ring buffer per CPU (default 512 MiB)")
    ap.add_argument("--min-ms", type=float, default=1.0, help="the whole-trace table's shortest spell")
    ap.add_argument("--analyse", type=Path, metavar="DIR", help="report on a kept run again, trace nothing")
    ap.add_argument("--json", type=Path, help="write the report as JSON here too")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    args = ap.parse_args(argv)
    if args.analyse is not None:
        result = analyse_dir(args.analyse, out, args.min_ms)
    else:
        import tempfile

        tmp = None if args.keep else tempfile.TemporaryDirectory(prefix="sched_trace_")
        run_dir = args.keep or Path(tmp.name) / "run"  # type: ignore[union-attr]
        run_dir.mkdir(parents=True, exist_ok=True)
        tracer = Tracefs()
        try:
            cmd = run_command(args.duration, args.set, args.config, run_dir)
            with open(run_dir.with_suffix(".log"), "w") as log:
                proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
                tracer.set_up(args.buffer_mib, proc.pid)  # the loop runs in the process's main thread
                out.write(f"tracing {' '.join(cmd[2:])} (pid {proc.pid}) …\n")
                t0 = time.monotonic()
                rc = proc.wait()
            tracer.stop()
            size = tracer.save(run_dir / TRACE_FILE)
            out.write(f"run ended ({rc}) after {time.monotonic() - t0:.1f} s; trace {size / 2**20:.1f} MiB\n")
        finally:
            tracer.restore()
        summary = json.loads((run_dir / "summary.json").read_text())
        if summary["loop"].get("loop_thread_id") != proc.pid:
            out.write(f"warning: the loop ran in thread {summary['loop'].get('loop_thread_id')}, not {proc.pid}\n")
        result = analyse_dir(run_dir, out, args.min_ms)
        if tmp is not None:
            tmp.cleanup()
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
