"""Lockstep runs with the run's files written directly against written by background threads, side by side.

::

    python -m tools.bench.writers_ab                      # hexagon_nominal, 20 s, 3 runs each
    python -m tools.bench.writers_ab config/experiments/paper_case1_severe.yaml --repeat 5

A lockstep run writes ``log.mcap``, ``events.jsonl`` and its spill files directly
(:class:`drivers.background_io.DirectWriter`); a real-time run through writer threads
(:class:`drivers.background_io.BackgroundWriter`), so that no disk stall reaches a tick. This runs the
same lockstep experiment both ways, alternating, and prints the loop's wall time (``summary.json`` →
``wall_time_s``) of each and the ratio of the medians. Results and figures are not written.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final, TextIO

from tools.bench.ab_report import run_ab

REPO: Final = Path(__file__).resolve().parents[2]


@contextlib.contextmanager
def threaded_writers() -> Iterator[None]:
    """Inside: every run file opened by the log and the series is written by a background thread."""
    import drivers.background_io as bio
    from ground_station import runlog, series

    def always_background(*a: Any, **k: Any) -> Any:
        k["background"] = True
        return bio.open_writer(*a, **k)

    saved = runlog.open_writer, series.open_writer
    runlog.open_writer = series.open_writer = always_background
    try:
        yield
    finally:
        runlog.open_writer, series.open_writer = saved


def wall_s(cfg: Any) -> float:
    from ground_station.runner import ExperimentRunner

    with tempfile.TemporaryDirectory() as d:
        return float(ExperimentRunner(cfg, Path(d)).run()["wall_time_s"])


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    out = stdout if stdout is not None else sys.stdout
    p = argparse.ArgumentParser(prog="python -m tools.bench.writers_ab", description=__doc__.split("\n", 1)[0])
    p.add_argument("config", nargs="?", type=Path, default=REPO / "config/experiments/hexagon_nominal.yaml")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    from ground_station.config import load_config

    cfg = load_config(args.config, ["outputs.figures=false", "outputs.report=false", f"duration_s={args.duration}"])

    def threaded(_: int) -> float:
        with threaded_writers():
            return wall_s(cfg)

    title = f"{cfg.experiment}, {cfg.duration_s:g} s simulated"
    variants = ("direct writers (the program)", lambda _: wall_s(cfg)), ("writer threads", threaded)
    md, mt = run_ab(out, title, args.repeat, *variants)
    print(f"  threads / direct: {mt / md:.3f}", file=out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
