"""``python -m tools.bench [--quick]``: run the benchmarks, print the tables, write ``docs/benchmarks.md``.

    python -m tools.bench                 # full suite (a few minutes), writes docs/benchmarks.md
    python -m tools.bench --quick         # tiny sizes, a few seconds, writes nothing unless --doc is given
    python -m tools.bench --profile       # also a cProfile summary of the paper case in the report

Every figure is a median and a 99th percentile over many samples; side-by-side pairs (the program's
code and the naive alternative, see :mod:`tools.bench.naive`) are measured in the same run.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import suite
from .marked import shown_command

DOC = suite.REPO / "docs" / "benchmarks.md"


@dataclass
class Results:
    """Everything one invocation measured, with its context."""

    command: str
    quick: bool
    started_utc: str = ""
    machine: dict[str, str] = field(default_factory=dict)
    components: list[suite.Pair] = field(default_factory=list)
    ticks: list[suite.TickRow] = field(default_factory=list)
    lockstep: list[suite.LockstepRow] = field(default_factory=list)
    profile: list[tuple[str, int, float, float]] = field(default_factory=list)
    elapsed_s: float = 0.0


def machine_info() -> dict[str, str]:
    """CPU, cores, OS, Python and library versions, load, and the git revision of the tree."""
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = []
    for pkg in ("numpy", "scipy", "osqp", "numba", "mcap"):
        try:
            versions.append(f"{pkg} {importlib.metadata.version(pkg)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{pkg} ?")
    try:
        rev = subprocess.run(
            ["git", "-C", str(suite.REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(suite.REPO), "status", "--porcelain"], capture_output=True, text=True, check=False
        ).stdout.strip()
        rev = (rev or "?") + (" + uncommitted changes" if dirty else "")
    except OSError:
        rev = "?"
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "os": platform.platform(),
        "python": platform.python_version(),
        "libraries": ", ".join(versions),
        "load average at start (1/5/15 min)": " / ".join(f"{x:.2f}" for x in load),
        "tree": rev,
    }


def _f(x: float, digits: int = 1) -> str:
    if math.isnan(x):
        return "–"
    if math.isinf(x):
        return "∞"
    return f"{x:.{digits}f}"


def _runs(walls: list[float]) -> str:
    """Every run's wall time [s], in the order run (the median is the table's figure)."""
    return ", ".join(f"{x:.2f}" for x in walls) if walls else "–"


def _met(flag: bool | None) -> str:
    return "–" if flag is None else ("**met**" if flag else "**not met**")


def render(r: Results) -> str:
    """The report as Markdown (also what is printed)."""
    out: list[str] = []
    w = out.append
    w("# Benchmarks")
    w("")
    w(f"Measured {r.started_utc} with `{r.command}` ({'quick' if r.quick else 'full'} run, {r.elapsed_s:.0f} s).")
    w("Regenerate with `make bench` (= `python -m tools.bench`); `--quick` is the smoke run the tests use.")
    w("")
    w("## Machine")
    w("")
    for k, v in r.machine.items():
        w(f"- {k}: {v}")
    w("")
    w("Figures are wall-clock medians and 99th percentiles over many samples; this 2-vCPU VM is noisy")
    w("(±50 % between runs, random stalls of 1–14 ms), so compare figures of one run with each other.")
    w("")
    if r.lockstep:
        w("## Lockstep speed (whole experiments, simulation included)")
        w("")
        w("Real-time factor = simulated time / wall time of the loop (results and figures excluded). *Naive* is")
        w("the same run inside `tools.bench.naive.naive_mode()`: numpy physics one step at a time, the old mocap")
        w("sampler, numpy-only pose tracker, `json.dumps` + `mcap.Writer` log (what the program did before).")
        w("")
        w("*Final Δ* is the largest distance between a vehicle's final true position in the two runs, *same")
        w("summary* whether `summary.json`'s figures (rounded to 0.1 mm, 0.01°) are identical.")
        w("")
        w(
            "| experiment | wall [s] | RTF | every run [s] | naive wall [s] | naive RTF | every naive run [s] "
            "| speed-up | final Δ [m] | same summary | target | status |"
        )
        w("|---|---:|---:|---|---:|---:|---|---:|---:|---|---:|---|")
        for row in r.lockstep:
            wall, nw = row.wall_median_s, row.wall_naive_median_s
            same = "–" if row.same_summary is None else ("yes" if row.same_summary else "last digit differs")
            diff = "–" if row.final_diff_m is None else f"{row.final_diff_m:.1e}"
            target = f"≥ {row.target_rtf:g}×" if row.target_rtf else "–"
            w(
                f"| {row.experiment} | {_f(wall, 2)} | {_f(row.rtf)}× | {_runs(row.wall_s)} | {_f(nw, 2)} "
                f"| {_f(row.rtf_naive)}× | {_runs(row.wall_naive_s)} | {_f(row.rtf / row.rtf_naive, 2)}× | {diff} "
                f"| {same} | {target} | {_met(row.met)} |"
            )
        w("")
    if r.ticks:
        w("## Tick compute (mocap frame in → every command encoded and sent)")
        w("")
        w("`ExperimentRunner.tick_ms` of a lockstep run of each team (nominal, no fault, log on): the tick the")
        w("program runs, without the simulator's share, from its start to its last command handed to the")
        w("transports. The tick's log records are written after that; *with logging* is the whole tick")
        w("(`tick_total_ms`). *Control* ticks (every 4th, 50 Hz) run the MPC and send")
        w("every command; the others only the UAV inner loop. The program's MPC is the exact active-set solver")
        w("(`controller.mpc.solver: active_set`); *OSQP* is the same run with `solver: osqp` (warm-started")
        w("ADMM, the previous program), *rebuilt* with `FormationMpc(..., rebuild_each_tick=True)` (a new OSQP")
        w("problem every tick, the naive way). The ratios are rebuilt ÷ program, control ticks.")
        w("Budget: a 360 Hz mocap frame lasts 2.78 ms.")
        w("")
        w(
            "| team | all ticks p50 / p99 [ms] | control p50 / p99 [ms] | OSQP: all ticks p99, control p50 / p99 [ms] "
            "| rebuilt control p50 / p99 [ms] "
            "| ratio p50 / p99 | with logging, all ticks p50 / p99 [ms] | target (p99, all ticks) | status |"
        )
        w("|---|---:|---:|---:|---:|---:|---:|---:|---|")
        for t in r.ticks:
            target = f"≤ {t.target_ms:g} ms" if t.target_ms is not None else "–"
            tot = t.all_total
            w(
                f"| 1 leader + {t.team[2:]} | {_f(t.all_ticks.median, 3)} / {_f(t.all_ticks.p99, 3)} "
                f"| {_f(t.control.median, 3)} / {_f(t.control.p99, 3)} "
                f"| {_f(t.all_osqp.p99, 3) if t.all_osqp else '–'}, "
                f"{_f(t.control_osqp.median, 3) if t.control_osqp else '–'} / "
                f"{_f(t.control_osqp.p99, 3) if t.control_osqp else '–'} "
                f"| {_f(t.control_rebuild.median, 3)} / {_f(t.control_rebuild.p99, 3)} "
                f"| {_f(t.ratio_p50, 2)}× / {_f(t.ratio_p99, 2)}× "
                f"| {_f(tot.median, 3) if tot else '–'} / {_f(tot.p99, 3) if tot else '–'} | {target} | {_met(t.met)} |"
            )
        w("")
    if r.components:
        w("## Hot parts, side by side with the naive alternative")
        w("")
        w("Per call, in µs. *Agree* is the largest absolute difference between the two results (same inputs).")
        w("")
        w("| part | size | program p50 / p99 [µs] | naive p50 / p99 [µs] | speed-up (p50) | agree | how |")
        w("|---|---|---:|---:|---:|---:|---|")
        for p in r.components:
            agree = "–" if math.isnan(p.agree) else f"{p.agree:.1e}"
            w(
                f"| {p.part} | {p.size} | {_f(p.fast.median)} / {_f(p.fast.p99)} | {_f(p.naive.median)} / "
                f"{_f(p.naive.p99)} | {_f(p.ratio, 2)}× | {agree} | {p.note} |"
            )
        w("")
    w("## Before (reference, not re-measured by this command)")
    w("")
    w("At commit `45e15c4`, before the issue-6 work, on this machine (load ≈ 3.8), with")
    w("`ground-station run config/experiments/<name>.yaml --out DIR` (`summary.json`):")
    w("")
    w("| experiment | wall [s] | RTF | tick compute p50 / p99 [ms] |")
    w("|---|---:|---:|---:|")
    w("| paper_case1_severe (1+2, 60 s) | 21.86 | 2.75× | 0.279 / 6.117 |")
    w("| hexagon_nominal (1+6, 60 s) | 28.43 | 2.11× | 0.292 / 7.333 |")
    w("")
    w("The runner has changed since (it now logs every mocap frame and a `/tick` record for replay), so the")
    w("*naive* columns above, measured in the same run as the program, are the fair comparison.")
    w("")
    w("## What the program does to be fast (issue 6)")
    w("")
    w("- Physics: every team is integrated per vehicle by compiled kernels (`sim_backends/kernels.py`, numba,")
    w("  the plain-float arithmetic operation for operation: the same bits), faster than the vectorised numpy")
    w("  path at every size measured (which stays as the reference). Between two mocap samples the commands")
    w("  are held, so `SimWorld.advance` integrates the whole stretch with one `step_n` per backend.")
    w("- Mocap sampling: true poses, noise and perturbation by one compiled call (every team size), the")
    w("  same random draws as before; the pose tracker's update is compiled too (`ground_station/tracker_kernel.py`).")
    w("- Log: JSON written by orjson (`ground_station.runlog.json_bytes`: floats as their shortest round-trip")
    w("  digits; the hot-parts table's mocap-frame record against `json.dumps`; NaN and infinities through")
    w("  the standard library's encoder, which spells them as `json.dumps` does: `tests/unit/test_runlog.py`),")
    w("  and a small MCAP writer")
    w("  (`ground_station.runlog.McapWriter`) that frames")
    w("  message records with one `struct` call; 16 KiB chunks, each handed to the file as it completes")
    w("  (in real time by a background thread, `drivers.background_io`; in lockstep directly), so a crash")
    w("  loses at most the last chunk.")
    w("- Results are unchanged to rounding: the *agree* column above (same inputs), and the *final Δ* column")
    w("  (whole closed-loop runs, program vs naive mode, both with the same MPC solver).")
    w("- MPC: the QP splits into one 5-variable block per robot and axis (paper Remark 1), and every block is")
    w("  solved *exactly* by a dual active-set method (Goldfarb–Idnani, `ground_station.control.dense_qp`),")
    w("  the whole team in one numba-compiled call (`control.kernels.formation_tick`): about one iteration")
    w("  per active constraint, none when the unconstrained optimum is feasible. `controller.mpc.solver: osqp`")
    w("  keeps OSQP (the *OSQP* columns above; it answers the unconstrained case exactly too, and runs ADMM,")
    w("  warm-started, when a constraint binds: 300–1800 iterations in take-off and large-team transients).")
    w("- The rest of the control tick's numbers are numba kernels too (one call each for the team): feedback")
    w("  linearisation and wheel scaling, the formation references, the CBF pair rows and the check of the")
    w("  nominal input, the deadlock bookkeeping; compiled once per machine (cached), called once before the")
    w("  loop (`warm_up()`), never compiled inside it (`tests/unit/test_kernels_warm_up.py`). Scalars that")
    w("  numpy handled one call at a time (re-planner, report validation, trajectory lookup) are plain floats.")
    w("- The leader's inner loop (SMC, mixer, motor-lag compensation) is one compiled call a tick")
    w("  (`control.uav_kernel.inner`), and so are the impedance step and the CBF filter's exact path; a")
    w("  lockstep loop freezes the objects alive at its start (`gc.freeze()`, no collection first), so the")
    w("  run's own collections never walk the libraries' objects.")
    w("- Log records: channel ids looked up once, a tick's records handed to the MCAP writer in one call")
    w("  (`RunLog.write_many`), the chunk's start, end and counts worked out once per chunk.")
    w("- Commands first: a tick's log records (inputs, commands, the control tick's series) are written after")
    w("  its last command has been handed to the transports; `tick_compute_ms` ends there, `tick_total_ms`")
    w("  (the *with logging* column) includes them.")
    w("- Bounded memory: the run's series live in columns that spill full blocks to a file")
    w("  (`ground_station.series`), per-tick figures are float32 arrays, MCAP chunk indexes are packed.")
    w("- CBF safety filter (the default collision avoidance): when the nominal accelerations, clipped to the")
    w("  box, meet every pair row they are the QP's optimum and are returned without calling OSQP; the")
    w("  impedance step is skipped when that scheme is off, and its discretisation is cached.")
    w("- Real time: each tick runs on the arrival of its NatNet frame (`realtime.tick_sync: mocap`), the loop")
    w("  and receive threads under `SCHED_FIFO` with the process's other threads one level below (the")
    w("  interpreter lock), the simulated fleet below them (`realtime.scheduling`), `gc.freeze()` at the")
    w("  start; the run's series columns spill in different ticks; no thread is started inside the loop;")
    w("  OpenBLAS keeps to the calling thread (no worker threads to busy-wait, `ground_station/__init__.py`).")
    w("- The interpreter: `make` builds `.venv` on the distribution's `/usr/bin/python3` when it is 3.11 or")
    w("  newer (Debian's: one static executable, built with profile-guided and link-time optimisation), not on")
    w("  the first `python3` on `PATH` (here pyenv's build: libpython shared, neither optimisation).")
    w("  `python -m tools.bench.interpreter_ab --python PATH` runs the program on both, side by side.")
    w("- Where the rest goes: `python -m tools.bench.breakdown` (thread CPU time per part; below).")
    w("- The loop's hottest functions: `python -m tools.bench.hotspots --write` (pyinstrument samples beside the")
    w("  unprofiled loop; its section below is kept when this report is rewritten).")
    w("- The real-time loop (issue 6 item 4: lateness, end-to-end latency, memory) is measured by")
    w("  `python -m tools.bench.realtime_bench --write` (its section below is kept when this report is rewritten).")
    w("")
    if r.profile:
        w("## Profile of the paper case (cProfile, own time)")
        w("")
        w("Under the profiler everything runs ≈ 2× slower; the ranking is the point.")
        w("")
        w("| function | calls | own [s] | cumulative [s] |")
        w("|---|---:|---:|---:|")
        for name, calls, own, cum in r.profile:
            w(f"| `{name}` | {calls} | {own:.3f} | {cum:.3f} |")
        w("")
    return "\n".join(out)


NOTES_BEGIN = "<!-- notes:begin (written by hand, kept when this report is regenerated) -->"
NOTES_END = "<!-- notes:end -->"


def _kept_sections(doc: Path) -> str:
    """The sections of the old report that this command does not write, kept as they are: the hand-written
    notes (analysis, targets), the real-time loop section (written by ``tools.bench.realtime_bench``) and
    the profiles (``tools.bench.hotspots``)."""
    from .hotspots import BEGIN_MARK as HOTSPOTS_BEGIN
    from .hotspots import END_MARK as HOTSPOTS_END
    from .marked import marked
    from .realtime_bench import BEGIN_MARK, END_MARK

    old = doc.read_text() if doc.exists() else ""
    kept = ""
    for begin, end in ((NOTES_BEGIN, NOTES_END), (BEGIN_MARK, END_MARK), (HOTSPOTS_BEGIN, HOTSPOTS_END)):
        body = marked(old, begin, end)
        if body is not None:
            kept += "\n" + begin + body + end + "\n"
    return kept


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench", description=__doc__.split("\n", 1)[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes, a few seconds (the test suite's smoke run)")
    p.add_argument("--doc", type=Path, default=None, help=f"write the report here (full run default: {DOC})")
    p.add_argument("--no-doc", action="store_true", help="do not write the report")
    p.add_argument(
        "--repeat", type=int, default=None, help="runs per whole experiment, median reported (default: 3, --quick 1)"
    )
    p.add_argument("--no-naive", action="store_true", help="skip the naive whole-experiment runs")
    p.add_argument("--profile", action="store_true", help="add a cProfile summary of the paper case")
    p.add_argument("--skip", default="", help="comma-separated sections to skip: components,ticks,lockstep")
    args = p.parse_args(argv)
    if args.repeat is not None and args.repeat < 1:
        p.error(f"--repeat must be ≥ 1 (got {args.repeat})")
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    unknown = skip - {"components", "ticks", "lockstep"}
    if unknown:
        p.error(f"--skip: unknown section(s) {', '.join(sorted(unknown))} (known: components, ticks, lockstep)")
    quick = bool(args.quick)
    r = Results(command=shown_command("tools.bench", argv if argv is not None else sys.argv[1:]), quick=quick)
    r.started_utc = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    r.machine = machine_info()
    t0 = time.perf_counter()
    sizes = (2, 6) if quick else (2, 6, 20, 50, 100)
    if "components" not in skip:
        r.components = suite.bench_components(sizes, n=100 if quick else 2000)
    if "ticks" not in skip:
        r.ticks = suite.bench_ticks(sizes, duration_s=0.5 if quick else 8.0)
    if "lockstep" not in skip:
        repeat = args.repeat if args.repeat is not None else (1 if quick else 3)
        r.lockstep = suite.bench_lockstep(quick, repeat, compare_naive=not args.no_naive)
    if args.profile and not quick:
        r.profile = suite.profile_case(suite.lockstep_cases(False)[0][1])
    r.elapsed_s = time.perf_counter() - t0
    text = render(r)
    print(text)
    doc = args.doc if args.doc is not None else (None if quick else DOC)
    if doc is not None and not args.no_doc:
        doc.parent.mkdir(parents=True, exist_ok=True)
        doc.write_text(text + "\n" + _kept_sections(doc))
        print(f"\nwritten to {doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
