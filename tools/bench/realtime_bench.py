"""Real-time loop benchmark (issue 6, item 4): lateness, end-to-end latency and memory of a real-time run.

::

    python -m tools.bench.realtime_bench                    # 3 × 60 s of the defaults, 60 s of each other mode,
                                                            # then a 10-minute memory run (~18 min)
    python -m tools.bench.realtime_bench --repeat 1         # the defaults once (~14 min)
    python -m tools.bench.realtime_bench --write            # … and update the marked section of docs/benchmarks.md
    python -m tools.bench.realtime_bench --memory-s 0       # skip the long memory run
    python -m tools.bench.realtime_bench --quick            # smoke run (a few seconds, numbers meaningless)

What runs: ``ground-station run config/experiments/hexagon_hil.yaml --realtime --yes`` (1 leader + 6
followers at 200 Hz; the leader on signed MAVLink, f1–f3 on CAN through the socketcand broker, f4–f6 on
Zenoh, mocap as NatNet datagrams from the emulator; the fleet in three child processes), exactly as an
operator starts it, once per tick synchronisation side by side in the same invocation (the defaults
``--repeat`` times, the other modes between those runs):

* ``mocap, FIFO`` (the defaults): each tick runs on the arrival of its mocap frame, the loop and
  NatNet receive threads under ``SCHED_FIFO`` 50 (``realtime.scheduling``);
* ``mocap, normal``: the same under the normal time-sharing policy and CPython's 5 ms switch
  interval (the obvious alternative, and what the program did before);
* ``clock, FIFO``: ticks on the fixed 200 Hz grid, the frame waits for the next tick.

From each run's ``summary.json`` (``loop``): tick lateness (tick start − the time it was due), compute
time, end-to-end latency (a NatNet datagram's arrival, stamped by the receive thread → the tick's last
command handed to the transports), overruns. Memory: the ground-station process' resident set
(``/proc/PID/status`` ``VmRSS``) sampled every second; peak = ``VmHWM``; growth = least-squares slope of
RSS over the run after its first minute (MiB per minute), from a separate run of ``--memory-s`` seconds.

Targets (issue 6): lateness p99 ≤ 0.3 ms, no overruns, end-to-end p99 ≤ 2 ms, memory flat.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, TextIO

from .marked import marked, replace_marked, shown_command

REPO: Final = Path(__file__).resolve().parents[2]
CONFIG: Final = REPO / "config" / "experiments" / "hexagon_hil.yaml"
DOC: Final = REPO / "docs" / "benchmarks.md"
BEGIN_MARK: Final = "<!-- realtime-bench:begin (python -m tools.bench.realtime_bench --write) -->"
END_MARK: Final = "<!-- realtime-bench:end -->"
MEMORY_LEAD: Final = "Memory over a"
LATENESS_P99_MS: Final = 0.3
E2E_P99_MS: Final = 2.0


@dataclass
class RunResult:
    """One real-time run: its ``summary.json`` loop figures and the RSS samples of the ground station."""

    label: str
    duration_s: float
    returncode: int
    loop: dict[str, Any]
    rss_mib: list[tuple[float, float]] = field(default_factory=list)  # (s since start, MiB)
    peak_mib: float | None = None
    wall_s: float = 0.0

    def pct(self, key: str, which: str) -> float | None:
        v = self.loop.get(key) or {}
        x = v.get(which)
        return None if x is None else float(x)

    @property
    def overruns(self) -> int:
        """The run's overruns (-1: no loop figures, the run failed before writing them)."""
        return int(self.loop.get("overruns", -1)) if self.loop else -1

    def met(self) -> bool:
        """Every real-time target met by this run: it completed, lateness and e2e p99 within theirs, no overrun."""
        late99, e2e99 = self.pct("lateness_ms", "p99"), self.pct("e2e_latency_ms", "p99")
        return (
            self.returncode == 0
            and late99 is not None
            and late99 <= LATENESS_P99_MS
            and e2e99 is not None
            and e2e99 <= E2E_P99_MS
            and self.overruns == 0
        )

    def in_run(self) -> list[tuple[float, float]]:
        """RSS samples taken while the experiment runs: the loop starts after the fleet's start delay and
        lasts ``duration_s``, so samples up to ``duration_s`` after launch are inside it (the landing and
        the results afterwards, which read the run's series back, are left out)."""
        return [(t, m) for t, m in self.rss_mib if t <= self.duration_s]

    def growth_mib_per_min(self, skip_s: float = 60.0) -> float | None:
        pts = [(t, m) for t, m in self.in_run() if t >= skip_s]
        if len(pts) < 10:
            return None
        ts, ms = [p[0] / 60.0 for p in pts], [p[1] for p in pts]
        slope, _ = statistics.linear_regression(ts, ms)
        return float(slope)


def _status_mib(pid: int, key: str) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def run_command(duration_s: float, overrides: list[str], config: Path, out: Path) -> list[str]:
    """The command line of one real-time run as an operator starts it (no figures, no report)."""
    cmd = [
        sys.executable, "-m", "ground_station.cli", "run", str(config), "--realtime", "--yes", "-q",
        "--out", str(out), "--overwrite", "--set", f"duration_s={duration_s}", "--set", "outputs.figures=false",
        "--set", "outputs.report=false",
    ]  # fmt: skip
    for o in overrides:
        cmd += ["--set", o]
    return cmd


def run_once(label: str, duration_s: float, overrides: list[str], config: Path, out: Path) -> RunResult:
    """Start one real-time run as an operator would, sample its memory, return its figures."""
    cmd = run_command(duration_s, overrides, config, out)
    t0 = time.monotonic()
    log = open(out.with_suffix(".log"), "w")  # noqa: SIM115 - closed below, after the child ends
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    rss: list[tuple[float, float]] = []
    peak: float | None = None
    while proc.poll() is None:
        m = _status_mib(proc.pid, "VmRSS")
        hwm = _status_mib(proc.pid, "VmHWM")
        if m is not None:
            rss.append((time.monotonic() - t0, m))
        if hwm is not None:
            peak = hwm
        time.sleep(1.0)
    log.close()
    wall = time.monotonic() - t0
    summary_path = out / "summary.json"
    loop = json.loads(summary_path.read_text()).get("loop", {}) if summary_path.exists() else {}
    out.with_suffix(".rss.json").write_text(json.dumps({"t_s": [t for t, _ in rss], "rss_mib": [m for _, m in rss]}))
    return RunResult(label, duration_s, proc.returncode, loop, rss, peak, wall)


def _f(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def render(runs: list[RunResult], memory: RunResult | None, command: str, quick: bool) -> str:
    out: list[str] = []
    w = out.append
    load = os.getloadavg()
    w("## Real-time loop (1 + 6 over MAVLink, CAN and Zenoh, 200 Hz)")
    w("")
    w(f"Measured {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC with `{command}`"
      f"{' (QUICK smoke run: numbers meaningless)' if quick else ''}; load average at the end "
      f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}; python {platform.python_version()}, "
      f"{os.cpu_count()} cores.")  # fmt: skip
    w("")
    w("`config/experiments/hexagon_hil.yaml` run as the operator starts it (`ground-station run … --realtime --yes`),")
    w("the fleet in three child processes on the same 2 cores. *Lateness*: tick start − the time the tick was due;")
    w("*e2e*: a NatNet datagram's arrival (receive thread) → the tick's commands handed to the transports.")
    w("")
    w("| tick sync, scheduling | duration [s] | lateness p50 / p99 / max [ms] | compute p50 / p99 [ms] "
      "| e2e p50 / p99 / max [ms] | overruns | peak RSS [MiB] | scheduling applied | status |")  # fmt: skip
    w("|---|---:|---:|---:|---:|---:|---:|---|---|")
    main = [r for r in runs if r.label == runs[0].label]  # the program's defaults, run --repeat times
    n_main = 0
    for r in runs:
        late99, e2e99 = r.pct("lateness_ms", "p99"), r.pct("e2e_latency_ms", "p99")
        overruns = r.overruns
        status = "met" if r.met() else ("**run failed**" if r.returncode != 0 else "**not met**")
        label = r.label
        if len(main) > 1 and r.label == runs[0].label:
            n_main += 1
            label += f" ({n_main}/{len(main)})"
        w(f"| {label} | {r.duration_s:g} "
          f"| {_f(r.pct('lateness_ms', 'p50'))} / {_f(late99)} / {_f(r.pct('lateness_ms', 'max'))} "
          f"| {_f(r.pct('tick_compute_ms', 'p50'))} / {_f(r.pct('tick_compute_ms', 'p99'))} "
          f"| {_f(r.pct('e2e_latency_ms', 'p50'))} / {_f(e2e99)} / {_f(r.pct('e2e_latency_ms', 'max'))} "
          f"| {overruns} | {_f(r.peak_mib, 1)} | {_scheduling(r.loop)} | {status} |")  # fmt: skip
    if len(main) > 1:
        w("")
        w(f"*{runs[0].label}* (the program's defaults) over its {len(main)} runs: " + _over_runs(main) + ".")
    ratios = []
    for r in runs:
        if r.label == runs[0].label:
            continue
        parts = []
        for key, name in (("lateness_ms", "lateness"), ("e2e_latency_ms", "e2e")):
            a, b = _median_p99(main, key), r.pct(key, "p99")
            if a and b:
                parts.append(f"{name} p99 {b / a:.2f}×")
        if parts:
            ratios.append(f"*{r.label}* ÷ *{runs[0].label}*: " + ", ".join(parts))
    if ratios:
        w("")
        mains = f", against the median p99 of *{runs[0].label}*'s {len(main)} runs" if len(main) > 1 else ""
        w(f"Side by side (same invocation{mains}): " + "; ".join(ratios) + ".")
    w("")
    w(f"Targets: lateness p99 ≤ {LATENESS_P99_MS} ms, no overruns, e2e p99 ≤ {E2E_P99_MS} ms.")
    if memory is not None:
        g = memory.growth_mib_per_min()
        inside = memory.in_run()
        first = next((m for t, m in inside if t >= 60.0), None)
        last = inside[-1][1] if inside else None
        end = memory.rss_mib[-1][1] if memory.rss_mib else None
        w("")
        w(f"{MEMORY_LEAD} {memory.duration_s:g} s run ({memory.label}, returncode {memory.returncode}): "
          f"RSS {_f(first, 1)} MiB after 1 min, {_f(last, 1)} MiB at {memory.duration_s:g} s (still running), "
          f"{_f(end, 1)} MiB at the last sample (results being written), peak {_f(memory.peak_mib, 1)} MiB, "
          f"growth after the first minute {_f(g, 3)} MiB/min "
          f"({'flat' if g is not None and abs(g) < 0.5 else 'not flat'}: < 0.5 MiB/min counts as flat); "
          f"{memory.loop.get('overruns', '–')} overruns, lateness p99 {_f(memory.pct('lateness_ms', 'p99'))} ms, "
          f"e2e p99 {_f(memory.pct('e2e_latency_ms', 'p99'))} ms.")  # fmt: skip
    return "\n".join(out)


def _median_p99(runs: list[RunResult], key: str) -> float | None:
    """The median over ``runs`` of their p99 of ``key`` (None if no run has it)."""
    xs = [x for x in (r.pct(key, "p99") for r in runs) if x is not None]
    return statistics.median(xs) if xs else None


def _over_runs(runs: list[RunResult]) -> str:
    """The repeated runs of one mode in a phrase: each target's figure per run, the median, how many met."""

    def each(key: str) -> str:
        xs = [_f(r.pct(key, "p99")) for r in runs]
        return f"{' / '.join(xs)} ms (median {_f(_median_p99(runs, key))})"

    overruns = " / ".join(str(r.overruns) for r in runs)
    met = sum(r.met() for r in runs)
    return (
        f"lateness p99 {each('lateness_ms')}, e2e p99 {each('e2e_latency_ms')}, overruns {overruns}; "
        f"every target met in {met} of {len(runs)}"
    )


def _scheduling(loop: dict[str, Any]) -> str:
    sc = loop.get("scheduling") or {}
    if not sc:
        return "–"
    what = "normal policy" if sc.get("policy") == "other" else f"{str(sc.get('policy')).upper()} {sc.get('priority')}"
    ok = "yes" if sc.get("applied") else f"no ({sc.get('reason', '?')})"
    return f"{what}, switch {sc.get('switch_interval_ms')} ms: {ok}"


MODES: Final[tuple[tuple[str, tuple[str, ...]], ...]] = (
    ("mocap, FIFO", ("realtime.tick_sync=mocap", "realtime.scheduling.policy=fifo")),
    ("mocap, normal", ("realtime.tick_sync=mocap", "realtime.scheduling.policy=other",
                       "realtime.scheduling.switch_interval_ms=null")),
    ("clock, FIFO", ("realtime.tick_sync=clock", "realtime.scheduling.policy=fifo")),
)  # fmt: skip


def run_order(repeat: int) -> list[tuple[str, tuple[str, ...], str]]:
    """The side-by-side runs in the order run: (label, overrides, directory name). The program's
    defaults (the first mode) ``repeat`` times, the other modes once each between them, so that a
    change of the machine's load during the invocation falls on both."""
    first, others = MODES[0], MODES[1:]
    gaps = max(1, repeat - 1)  # between the first mode's runs (after it, if it runs once)
    buckets: list[list[tuple[str, tuple[str, ...]]]] = [[] for _ in range(gaps)]
    for j, mode in enumerate(others):
        buckets[j % gaps].append(mode)
    order: list[tuple[str, tuple[str, ...]]] = []
    for i in range(repeat):
        order.append(first)
        if i < gaps:
            order += buckets[i]
    out, seen = [], 0
    for label, overrides in order:
        slug = label.replace(", ", "-")
        if label == first[0]:
            seen += 1
            slug += f"-{seen}" if seen > 1 else ""
        out.append((label, overrides, slug))
    return out


def write_section(doc: Path, text: str) -> None:
    """Replace the marked section of ``doc`` (append it if there is none). A run without the memory
    measurement keeps the memory paragraph of the section it replaces (it says when it was measured)."""
    old = doc.read_text() if doc.exists() else ""
    previous = marked(old, BEGIN_MARK, END_MARK)
    if MEMORY_LEAD not in text and previous is not None:
        kept = [p for p in previous.split("\n\n") if p.strip().startswith(MEMORY_LEAD)]
        if kept:
            text = text + "\n\n" + kept[0].strip() + " (kept from the earlier run of " + _when(previous) + ")"
    doc.write_text(replace_marked(old, BEGIN_MARK, END_MARK, text))


def _when(section: str) -> str:
    for line in section.splitlines():
        if line.startswith("Measured "):
            return line.split(" with ", 1)[0].removeprefix("Measured ")
    return "an earlier run"


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    out = stdout if stdout is not None else sys.stdout
    p = argparse.ArgumentParser(prog="python -m tools.bench.realtime_bench", description=__doc__.split("\n", 1)[0])
    p.add_argument("--duration-s", type=float, default=60.0, help="length of each side-by-side run")
    p.add_argument("--memory-s", type=float, default=600.0, help="length of the memory run (0: skip)")
    p.add_argument("--config", type=Path, default=CONFIG)
    p.add_argument("--quick", action="store_true", help="smoke run: 2 s, no memory run")
    p.add_argument("--write", action="store_true", help=f"update the marked section of {DOC.name}")
    p.add_argument("--doc", type=Path, default=DOC)
    p.add_argument("--keep", type=Path, default=None, help="keep the run directories here")
    p.add_argument(
        "--repeat", type=int, default=None, help="runs of the program's defaults (mocap, FIFO), between the "
        "others (default 3, --quick 1)"
    )  # fmt: skip
    args = p.parse_args(argv)
    repeat = args.repeat if args.repeat is not None else (1 if args.quick else 3)
    if repeat < 1:
        p.error(f"--repeat must be ≥ 1 (got {repeat})")
    duration = 2.0 if args.quick else args.duration_s
    memory_s = 0.0 if args.quick else args.memory_s
    extra = ["realtime.start_delay_s=3"] if args.quick else []
    command = shown_command("tools.bench.realtime_bench", argv if argv is not None else sys.argv[1:])
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep if args.keep is not None else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        runs = []
        for label, overrides, slug in run_order(repeat):
            print(f"real-time run, {label}, {duration:g} s …", file=out, flush=True)
            runs.append(run_once(label, duration, [*overrides, *extra], args.config, base / slug))
        memory = None
        if memory_s > 0:
            print(f"memory run, {memory_s:g} s …", file=out, flush=True)
            memory = run_once(MODES[0][0], memory_s, list(MODES[0][1]), args.config, base / "memory")
    text = render(runs, memory, command, bool(args.quick))
    print(text, file=out)
    if args.write:
        write_section(args.doc, text)
        print(f"\nwritten to {args.doc}", file=out)
    failed = [r.label for r in [*runs, *([memory] if memory else [])] if r.returncode != 0]
    if failed:
        print(f"runs failed: {failed} (see their .log files)", file=out)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
