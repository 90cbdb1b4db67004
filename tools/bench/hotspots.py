"""The hottest functions of a lockstep run's loop, sampled by pyinstrument, beside the same loop unprofiled.

::

    python -m tools.bench.hotspots                  # paper Case 1 (1 + 2) and hexagon_nominal (1 + 6), 60 s each
    python -m tools.bench.hotspots config/experiments/hexagon_nominal.yaml --duration 20 --top 25
    python -m tools.bench.hotspots --write          # … and the marked section of docs/benchmarks.md
    python -m tools.bench.hotspots --quick          # 2 s runs: the test suite's smoke run

Only the loop is sampled: the profiler starts when the runner's loop begins (``begin_loop``) and stops
when it ends (the first ``stop_all``), so set-up, the kernels' warm-up and the results are left out.
Each case is run ``--repeat`` times without the profiler first and the same window timed, so the
profiler's own cost is printed beside it (*profiled ÷ bare*); the shares, not the profiled seconds,
are the point.

*Own* time is a function's time outside the functions it calls. pyinstrument 5 sees C functions
(``<built-in>``: orjson's ``dumps``, ``list.append``, ``ndarray.tolist``) and a compiled numba kernel as
functions of their own; a kernel's samples carry no Python caller (numba keeps no frames), so its time
is in no caller's *total*. ``__init__`` at ``<string>:2`` is a dataclass's generated constructor (the
frozen messages). *Total* is the time of the samples with the function anywhere on the stack. *By file*
adds up own time per source file (a library's per package, ``<built-in>`` the C functions): whether a
few functions dominate, or the time is spread over the Python between the kernels.

Complements ``python -m tools.bench.breakdown`` (CPU time per named part of the tick, no sampling).
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, TextIO

from .marked import replace_marked, shown_command

REPO: Final = Path(__file__).resolve().parents[2]
DOC: Final = REPO / "docs" / "benchmarks.md"
BEGIN_MARK: Final = "<!-- hotspots:begin (python -m tools.bench.hotspots --write) -->"
END_MARK: Final = "<!-- hotspots:end -->"
HEADING: Final = "## Profiles: the loop's hottest functions (pyinstrument)"
CASES: Final = (
    ("paper_case1_severe", REPO / "config" / "experiments" / "paper_case1_severe.yaml"),
    ("hexagon_nominal", REPO / "config" / "experiments" / "hexagon_nominal.yaml"),
)
NO_FRAME: Final = "(no Python frame)\x00\x00"
"""The samples with no function on the thread's stack, as pyinstrument took them (paper Case 1, 10 s:
4.8 % of the loop, and still 3.7 % with the garbage collector disabled: not mainly the collector)."""
QUICK_S: Final = 2.0
"""Simulated seconds of a ``--quick`` case."""


@dataclass(frozen=True, slots=True)
class Hot:
    """One function of the profile: its own and total sampled time [s]."""

    function: str
    where: str  # file:line of its definition, repository-relative (a library's: from its package)
    own_s: float
    total_s: float


@dataclass(frozen=True, slots=True)
class CaseProfile:
    label: str
    sim_s: float
    bare_loop_s: tuple[float, ...]  # the loop's wall time [s] of each unprofiled run
    profiled_loop_s: float
    samples: int
    interval_s: float
    sampled_s: float  # the samples' time [s] (≈ the profiled loop)
    hot: tuple[Hot, ...]  # by own time, the largest first
    by_file: tuple[tuple[str, float], ...]  # (file or package, own time [s]), the largest first
    kernels_s: float  # own time [s] of the compiled (numba) kernels sampled
    kernel_count: int  # how many kernels were sampled

    @property
    def bare_s(self) -> float:
        return statistics.median(self.bare_loop_s)

    @property
    def overhead(self) -> float:
        """Profiled loop ÷ the bare loop's median."""
        return self.profiled_loop_s / self.bare_s if self.bare_s > 0 else float("nan")


def short_path(path: str) -> str:
    """A source file's path as the tables show it: repository-relative, or from its package on."""
    if "site-packages/" in path:
        return path.split("site-packages/", 1)[1]
    root = str(REPO) + "/"
    if path.startswith(root):
        return path[len(root) :]
    lib = "/lib/python"
    if lib in path:  # the standard library: from its module on
        return path.split(lib, 1)[1].split("/", 1)[-1]
    return path


def file_group(path: str) -> str:
    """What *by file* adds up per: our files one by one, a library per package."""
    if not path:
        return NO_FRAME.split("\x00", 1)[0]
    short = short_path(path)
    if "site-packages/" in path:
        return short.split("/", 1)[0] + " (library)"
    if not path.startswith(str(REPO)) and "/lib/python" in path:
        return "standard library"
    return short


def aggregate(records: Sequence[tuple[Sequence[str], float]]) -> tuple[list[Hot], list[tuple[str, float]]]:
    """pyinstrument's frame records (stack of frame ids root first, time [s]) → every function sampled,
    by own time (the largest first), and own time per :func:`file_group`."""
    from pyinstrument.frame_info import frame_info_get_identifier

    own: defaultdict[str, float] = defaultdict(float)
    total: defaultdict[str, float] = defaultdict(float)
    for stack, t in records:
        # pyinstrument's root is the thread (``MainThread\x00<thread>\x00<id>``): not a function
        ids = [i for i in map(frame_info_get_identifier, stack) if "\x00<thread>\x00" not in i] or [NO_FRAME]
        own[ids[-1]] += t
        for ident in set(ids):  # a recursive function counted once per sample
            total[ident] += t
    files: defaultdict[str, float] = defaultdict(float)
    hot = []
    for ident, t in own.items():
        function, path, line = ([*ident.split("\x00"), "", ""])[:3]
        files[file_group(path)] += t
        hot.append(Hot(function, f"{short_path(path)}:{line}" if path else "–", t, total[ident]))
    hot.sort(key=lambda h: h.own_s, reverse=True)
    return hot, sorted(files.items(), key=lambda kv: kv[1], reverse=True)


def compiled_kernels() -> set[str]:
    """Where (:attr:`Hot.where`) every numba kernel of the program's modules loaded now is defined."""
    from numba.core.dispatcher import Dispatcher

    where = set()
    for name, module in list(sys.modules.items()):
        if module is None or not name.startswith(("ground_station", "drivers", "sim_backends")):
            continue
        for obj in list(vars(module).values()):
            if isinstance(obj, Dispatcher):
                code = obj.py_func.__code__
                where.add(f"{short_path(code.co_filename)}:{code.co_firstlineno}")
    return where


def _run_loop(cfg: Any, on_start: Callable[[], object], on_stop: Callable[[], object]) -> float:
    """Run ``cfg`` (lockstep) in a scratch directory; ``on_start`` when its loop begins, ``on_stop`` when
    it ends; the loop's wall time [s] between the two."""
    from ground_station.runner import ExperimentRunner

    window: list[float] = []
    with tempfile.TemporaryDirectory() as d:
        runner = ExperimentRunner(cfg, Path(d))
        begin_loop, stop_all = runner.begin_loop, runner.stop_all

        def begin(*a: Any, **k: Any) -> None:
            begin_loop(*a, **k)
            window.append(time.perf_counter())
            on_start()

        def stop(*a: Any, **k: Any) -> None:
            if len(window) == 1:  # the first stop_all: the loop has ended
                on_stop()
                window.append(time.perf_counter())
            stop_all(*a, **k)

        # instance attributes shadow the methods for this runner only
        setattr(runner, "begin_loop", begin)  # noqa: B010
        setattr(runner, "stop_all", stop)  # noqa: B010
        runner.run()
    if len(window) != 2:
        raise RuntimeError(f"{cfg.experiment}: the loop's start and end were not both seen ({len(window)} marks)")
    return window[1] - window[0]


def profile_case(label: str, cfg: Any, repeat: int = 3, interval_s: float = 0.0005, top: int = 20) -> CaseProfile:
    """``cfg`` run ``repeat`` times bare, then once sampled by pyinstrument (every ``interval_s``)."""
    from pyinstrument import Profiler

    bare = tuple(_run_loop(cfg, lambda: None, lambda: None) for _ in range(repeat))
    prof = Profiler(interval=interval_s, async_mode="disabled")
    profiled = _run_loop(cfg, prof.start, prof.stop)
    session = prof.last_session
    if session is None:
        raise RuntimeError(f"{label}: pyinstrument recorded no session")
    everything, by_file = aggregate(session.frame_records)
    compiled = compiled_kernels()
    kernels = [h for h in everything if h.where in compiled]
    return CaseProfile(
        label=label,
        sim_s=float(cfg.duration_s),
        bare_loop_s=bare,
        profiled_loop_s=profiled,
        samples=int(session.sample_count),
        interval_s=interval_s,
        sampled_s=sum(t for _, t in session.frame_records),
        hot=tuple(everything[:top]),
        by_file=tuple(by_file),
        kernels_s=sum(h.own_s for h in kernels),
        kernel_count=len(kernels),
    )


def render(p: CaseProfile, files: int = 12) -> str:
    out = [f"### {p.label}", ""]
    bare = ", ".join(f"{s:.2f}" for s in p.bare_loop_s)
    out.append(
        f"Loop {p.sim_s:g} s simulated: bare {p.bare_s:.3f} s wall (median of {bare}; real-time factor "
        f"{p.sim_s / p.bare_s:.1f}×), profiled {p.profiled_loop_s:.3f} s (profiled ÷ bare {p.overhead:.2f}×); "
        f"{p.samples} samples every {p.interval_s * 1e3:g} ms, {p.sampled_s:.3f} s sampled."
    )
    out += ["", "| function | defined at | own [s] | own share | total share |", "|---|---|---:|---:|---:|"]
    for h in p.hot:
        share, total = h.own_s / p.sampled_s * 100, h.total_s / p.sampled_s * 100
        out.append(f"| `{h.function}` | `{h.where}` | {h.own_s:.3f} | {share:.1f} % | {total:.1f} % |")
    shown = sum(h.own_s for h in p.hot)
    kernels = f"the {p.kernel_count} compiled (numba) kernels sampled {p.kernels_s / p.sampled_s * 100:.1f} %"
    out += ["", f"These {len(p.hot)} functions hold {shown / p.sampled_s * 100:.0f} % of the own time; {kernels}.", ""]
    out += ["| by file | own [s] | share |", "|---|---:|---:|"]
    for name, t in p.by_file[:files]:
        out.append(f"| `{name}` | {t:.3f} | {t / p.sampled_s * 100:.1f} % |")
    rest = p.by_file[files:]
    if rest:
        t = sum(t for _, t in rest)
        out.append(f"| {len(rest)} other files | {t:.3f} | {t / p.sampled_s * 100:.1f} % |")
    return "\n".join(out)


def report(profiles: Sequence[CaseProfile], command: str, quick: bool) -> str:
    import numpy
    import pyinstrument

    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = [
        f"Measured {now} with `{command}`" + (" (quick smoke run: tiny durations)" if quick else "") + ".",
        f"Machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
        f"pyinstrument {pyinstrument.__version__}, numpy {numpy.__version__}.",
        "Own time of a function is its time outside the functions it calls (C functions, `<built-in>`, and "
        "numba kernels are functions of their own; a kernel's samples have no Python caller); the shares "
        "are of the sampled loop; `__init__` at `<string>:2` is a dataclass's generated constructor.",
    ]
    return HEADING + "\n\n" + "\n".join(head) + "\n\n" + "\n\n".join(render(p) for p in profiles) + "\n"


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    out = stdout if stdout is not None else sys.stdout
    p = argparse.ArgumentParser(prog="python -m tools.bench.hotspots", description=__doc__.split("\n", 1)[0])
    p.add_argument("configs", nargs="*", type=Path, help="experiments run in lockstep (default: paper Case 1, 1 + 6)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the config's)")
    p.add_argument("--repeat", type=int, default=3, help="bare runs per case, beside the profiled one")
    p.add_argument("--interval", type=float, default=0.0005, help="sampling interval [s]")
    p.add_argument("--top", type=int, default=20, help="functions listed per case")
    p.add_argument("--quick", action="store_true", help=f"{QUICK_S:g} s cases, one bare run (the smoke test)")
    p.add_argument("--write", action="store_true", help="update the marked section of --doc")
    p.add_argument("--doc", type=Path, default=DOC)
    args = p.parse_args(argv)
    if args.repeat < 1 or args.top < 1 or args.interval <= 0:
        p.error("--repeat and --top must be ≥ 1, --interval > 0")
    from ground_station.config import ConfigError, load_config

    duration = QUICK_S if args.quick else args.duration
    repeat = 1 if args.quick else args.repeat
    sets = ["outputs.figures=false", "outputs.report=false", "mode=lockstep"]
    if duration is not None:
        sets.append(f"duration_s={duration}")
    cases = [(c.stem, c) for c in args.configs] if args.configs else list(CASES)
    profiles = []
    for name, path in cases:
        try:
            cfg = load_config(path, sets)
        except (ConfigError, OSError) as exc:  # e.g. a real-time config: sampled here in lockstep only
            print(f"hotspots: {exc}", file=sys.stderr)
            return 2
        label = f"{name} (1 + {len(cfg.followers)}, {cfg.duration_s:g} s)"
        profiles.append(profile_case(label, cfg, repeat, args.interval, args.top))
        print(render(profiles[-1]) + "\n", file=out, flush=True)
    command = shown_command("tools.bench.hotspots", argv if argv is not None else sys.argv[1:])
    if args.write:
        doc: Path = args.doc
        text = doc.read_text() if doc.exists() else "# Benchmarks\n"
        doc.write_text(replace_marked(text, BEGIN_MARK, END_MARK, report(profiles, command, args.quick)))
        print(f"written to {doc}", file=out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
