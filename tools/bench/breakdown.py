"""Where a lockstep run's time goes: CPU time per part of the loop, without a profiler's distortion.

::

    python -m tools.bench.breakdown                                   # paper Case 1 (60 s)
    python -m tools.bench.breakdown config/experiments/hexagon_nominal.yaml
    python -m tools.bench.breakdown --team 50 --duration 10           # a generated 1 + 50 team
    python -m tools.bench.breakdown config/experiments/hexagon_hil.yaml --realtime --duration 60

Each named part (the simulator's ``SimWorld.advance``, the runner's tick and control tick, the MPC, the
coordinator, the log, …) is wrapped to add up its **thread CPU time** (``time.thread_time``, which other
processes on a loaded machine do not inflate, unlike wall time) and its call count. Parts nest (the
indentation shows the nesting), so a parent's time includes its children's. The wrappers cost ≈ 1 µs a
call, a few per cent of the total; results and figures are not written (``outputs.figures/report=false``).
The last line sets the total beside the budget of the issue's lockstep target (``--target-rtf``).

*max* is the longest single call of a part (CPU time). ``--realtime`` runs a real-time config as the
operator would (its simulated fleet spawned, the real transports; the simulator rows stay empty, the
fleet runs in its own processes, and the transports' ``send`` is timed instead of loopback's): which
part the slowest ticks of a real-time run spend their time in, or whether they are spread over all of
them (the machine's, not one part's).
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final, TextIO

REPO: Final = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG: Final = REPO / "config" / "experiments" / "paper_case1_severe.yaml"


def _parts(realtime: bool = False) -> list[tuple[int, Any, str, str]]:
    """(depth, owner, attribute, label) of every part timed, in display order."""
    from drivers.base import Transport
    from drivers.loopback import LoopbackTransport
    from ground_station import coordinator, estimation, results, runlog, runner
    from ground_station.control import ugv
    from sim_backends import world

    R = runner.ExperimentRunner
    return [
        (0, results, "write_results", "results: summary, figures, report (after the loop; not in the total)"),
        (0, world.SimWorld, "advance", "simulator: SimWorld.advance (physics, mocap, vehicle ends)"),
        (1, world.SimWorld, "_sample_mocap", "simulated mocap frame"),
        (1, world.SimWorld, "_receive", "vehicle ends read their commands"),
        (0, R, "_tick", "ground station: ExperimentRunner._tick"),
        (1, R, "_outer_tick", "control tick (50 Hz): supervisor … MPC, FL, wheel commands"),
        (2, coordinator.TeamCoordinator, "control_tick", "coordinator: supervisor, re-planner, impedance"),
        (2, coordinator.TeamCoordinator, "leader_reference", "leader reference (re-planned)"),
        (2, runner.ugvc, "ugv_control_step", "followers: MPC + CBF filter + FL + wheels"),
        (3, ugv.FormationMpc, "solve", "MPC solve (active set, or OSQP if configured)"),
        (2, runner.uavc, "outer_step", "leader outer loop (LQR x/y)"),
        (1, runner.uavc, "inner_step", "leader inner loop (SMC)"),
        (1, estimation.PoseTracker, "update", "pose tracker"),
        (1, R, "_drain_reports", "reports from the links"),
        *_per_link("_poll", "reports", realtime),
        (1, Transport if realtime else LoopbackTransport, "send", "commands encoded and sent"),
        *_per_link("_send", "commands", realtime),
        (1, R, "_record", "series for results and figures, after the commands"),
        # every record goes through RunLog.write_many (write, write_bytes, write_poses call it)
        (
            1,
            runlog.RunLog,
            "write_many",
            "log records (JSON + MCAP): every write_many call (a tick's, a control tick's)",
        ),
        (1, runlog.RunLog, "write_poses", "log: foxglove poses (a control tick's, one call; in the row above too)"),
    ]


def _per_link(attr: str, what: str, realtime: bool) -> list[tuple[int, Any, str, str]]:
    """Real time: the row above split by protocol (each transport's ``_send`` / ``_poll``)."""
    if not realtime:
        return []
    from drivers.can_link import CanTransport
    from drivers.mavlink import MavlinkTransport
    from drivers.zenoh_link import ZenohTransport

    kinds = (("MAVLink", MavlinkTransport), ("CAN", CanTransport), ("Zenoh", ZenohTransport))
    return [(2, cls, attr, f"{what} over {name}") for name, cls in kinds]


Row = tuple[int, str, float, int, float]
"""(depth, label, CPU s, calls, longest call's CPU s)"""


def measure(
    cfg: Any, realtime: bool = False, config_path: Path | None = None, overrides: list[str] | None = None
) -> tuple[float, float, list[Row]]:
    """Run ``cfg`` (loaded from ``config_path`` with ``overrides``: a real-time run's fleet loads it
    too); (simulated s, total CPU s of the loop, rows)."""
    from ground_station.runner import ExperimentRunner

    acc: dict[str, float] = collections.defaultdict(float)
    most: dict[str, float] = collections.defaultdict(float)
    cnt: collections.Counter[str] = collections.Counter()
    restore: list[tuple[Any, str, Any]] = []

    def wrap(owner: Any, name: str, label: str) -> None:
        f: Callable[..., Any] = getattr(owner, name)
        tt = time.thread_time

        def timed(*a: Any, **k: Any) -> Any:
            t0 = tt()
            try:
                return f(*a, **k)
            finally:
                dt = tt() - t0
                acc[label] += dt
                cnt[label] += 1
                if dt > most[label]:
                    most[label] = dt

        restore.append((owner, name, owner.__dict__.get(name)))  # None: inherited, deleted afterwards
        setattr(owner, name, timed)

    parts = _parts(realtime)
    for _, owner, name, label in parts:
        wrap(owner, name, label)
    try:
        with tempfile.TemporaryDirectory() as d:
            runner = ExperimentRunner(cfg, Path(d), config_path=config_path, overrides=overrides or [])
            t0 = time.thread_time()
            runner.run()
            total = time.thread_time() - t0 - acc[parts[0][3]]
    finally:
        for owner, name, f in reversed(restore):
            if f is None:
                delattr(owner, name)
            else:
                setattr(owner, name, f)
    rows = [(depth, label, acc[label], cnt[label], most[label]) for depth, _, _, label in parts[1:]]
    return float(cfg.duration_s), total, rows


def render(sim_s: float, total: float, rows: list[Row], label: str, target: float) -> str:
    out = [f"### Where the time goes: {label}", ""]
    out.append("| part | CPU [s] | share | calls | per call [µs] | max [ms] |")
    out.append("|---|---:|---:|---:|---:|---:|")
    for depth, name, t, n, top in rows:
        indent = "&nbsp;&nbsp;" * depth
        per = f"{t / n * 1e6:.1f}" if n else "–"
        mx = f"{top * 1e3:.3f}" if n else "–"
        out.append(f"| {indent}{name} | {t:.3f} | {t / total * 100:.0f} % | {n} | {per} | {mx} |")
    out.append("")
    budget = sim_s / target
    out.append(
        f"Loop total {total:.3f} s CPU for {sim_s:g} s simulated (real-time factor {sim_s / total:.1f}× on CPU time, "
        f"results and figures excluded); the {target:g}× target leaves {budget:.3f} s, "
        f"i.e. {budget / total * 100:.0f} % of today's total."
    )
    return "\n".join(out)


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    out = stdout if stdout is not None else sys.stdout
    p = argparse.ArgumentParser(prog="python -m tools.bench.breakdown", description=__doc__.split("\n", 1)[0])
    p.add_argument("config", nargs="?", type=Path, default=DEFAULT_CONFIG)
    p.add_argument("--team", type=int, default=0, help="a generated 1 + N team instead of a config file")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the config's)")
    p.add_argument("--target-rtf", type=float, default=50.0)
    p.add_argument("--realtime", action="store_true", help="run the config in real time (its fleet spawned)")
    args = p.parse_args(argv)
    from ground_station.config import load_config

    sets = ["outputs.figures=false", "outputs.report=false"]
    if args.team:
        from .teams import team_config

        cfg = team_config(args.team, args.duration or 20.0)
        label = f"1 + {args.team} (generated, {cfg.duration_s:g} s)"
    else:
        if args.duration is not None:
            sets.append(f"duration_s={args.duration}")
        cfg = load_config(args.config, sets)
        label = f"{cfg.experiment} ({cfg.duration_s:g} s)"
    if args.realtime:
        if args.team:
            p.error("--realtime runs a config file (its fleet), not a generated team")
        sets.append("mode=realtime")
        cfg = load_config(args.config, sets)
        label = f"{cfg.experiment} in real time ({cfg.duration_s:g} s)"
    sim_s, total, rows = measure(cfg, args.realtime, args.config, sets)
    print(render(sim_s, total, rows, label, args.target_rtf), file=out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
