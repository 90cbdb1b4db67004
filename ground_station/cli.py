"""``ground-station`` command line: validate, run, replay, ctl (operator commands), natnet tools.

Exit codes: 0 success; 1 run failed (replay: commands differ); 2 bad configuration or usage; 3 preflight no-go;
4 a vehicle did not acknowledge arming (real time: nothing started, every vehicle stopped and disarmed).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import logging
import math
import os
import shutil
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from .config import ConfigError, ExperimentConfig, config_warnings, load_config
from .control_channel import COMMANDS


def _cmd_validate(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.file, args.set or [])
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        f"{args.file}: ok (experiment {cfg.experiment!r}, {len(cfg.vehicles)} vehicles, {cfg.duration_s} s, {cfg.mode})"
    )
    _print_warnings(cfg)
    return 0


def _print_warnings(cfg: ExperimentConfig) -> None:
    for path, why in config_warnings(cfg):
        print(f"warning: {path}: {why}", file=sys.stderr)


def _cmd_probe(args: argparse.Namespace) -> int:
    from .preflight import go, table
    from .probe import probe

    try:
        cfg = load_config(args.file, args.set or [])
        checks, links = probe(cfg, args.seconds, args.vehicle or [], mocap=not args.no_mocap)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        rows = [
            {"check": c.check, "subject": c.subject, "ok": c.ok, "detail": c.detail}
            | ({"stats": links[c.subject].stats.as_dict()} if c.check == "link" and c.subject in links else {})
            for c in checks
        ]
        print(json.dumps(rows, indent=2))
    elif checks:
        print(table(checks, "PROBE"))
    return 0 if go(checks) else 1


def _print_table(summary: dict[str, object]) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    tab = Table(title=f"{summary['experiment']} — results")
    for col in ("follower", "slot", "final distance (m)", "final angle (°)", "RMS error last window (m)"):
        tab.add_column(col)
    formation = summary["formation"]
    assert isinstance(formation, dict)
    for name, f in formation.items():
        if f.get("status") == "removed":
            tab.add_row(name, "removed", f"{f['final_distance_m']:.3f}", f"{f['final_angle_deg']:.1f}", "—")
            continue
        tab.add_row(
            name,
            f"{f['slot']['distance_m']} m, {f['slot']['angle_deg']}°",
            f"{f['final_distance_m']:.3f}",
            f"{f['final_angle_deg']:.1f}",
            f"{f['rms_error_m']:.4f}",
        )
    con.print(tab)
    for ev in summary["events"]:  # type: ignore[attr-defined]
        if ev["type"] in ("decision", "abort"):
            extra = {k: ev[k] for k in ("gamma", "cause", "since_fault_s", "recovery_s") if ev.get(k) is not None}
            con.print(f"t={ev['t_s']:.2f} s  {ev.get('decision', ev['type'])} {ev['vehicle']}  {extra}")
    loop = summary["loop"]
    uav = summary["uav"]
    assert isinstance(loop, dict) and isinstance(uav, dict)
    con.print(
        f"min ground separation {summary['min_ground_separation_m']} m · UAV max altitude error after take-off "
        f"{uav['max_altitude_error_m_after_takeoff']} m · tick compute p50/p99 {loop['tick_compute_ms']['p50']}/"
        f"{loop['tick_compute_ms']['p99']} ms · {summary['sim_time_s']} s simulated in {summary['wall_time_s']} s"
    )


def _ask_operator() -> bool:
    if not sys.stdin.isatty():
        print("preflight: GO, but stdin is not a terminal: pass --yes to start without confirmation", file=sys.stderr)
        return False
    return input("Preflight GO. Start the experiment? Type 'yes': ").strip().lower() == "yes"


def _cmd_run(args: argparse.Namespace) -> int:
    from .runner import default_run_dir

    overrides = list(args.set or [])
    if args.realtime:
        overrides.append("mode=realtime")
    if args.shadow:
        overrides.append("realtime.shadow=true")
    try:
        cfg = load_config(args.file, overrides)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    _print_warnings(cfg)
    run_dir = Path(args.out) if args.out else default_run_dir(cfg)
    refusal = _claim_run_dir(run_dir, args.overwrite)
    hold = None if refusal else _hold_run_dir(run_dir)
    if hold is None:
        print(f"error: {refusal or _running_in(run_dir)}", file=sys.stderr)
        return 2
    try:
        return _run_in(args, cfg, run_dir, overrides)
    finally:
        hold.close()  # the lock goes with it
        (run_dir / RUNNING).unlink(missing_ok=True)


def _run_in(args: argparse.Namespace, cfg: ExperimentConfig, run_dir: Path, overrides: list[str]) -> int:
    """``run`` in the run directory it holds (:func:`_hold_run_dir`)."""
    from rich.live import Live
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from drivers.base import DriverError

    from .arming import ArmRefused
    from .runner import ExperimentRunner, PreflightRefused, StartRefused
    from .termination import Terminated, signals_as_interrupt

    interactive = sys.stderr.isatty() and not args.quiet
    status_view = interactive and cfg.mode == "realtime"
    prog = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.1f}/{task.total:.0f} s"),
        TimeRemainingColumn(),
        disable=not interactive or status_view,
    )
    task = prog.add_task(cfg.experiment, total=cfg.duration_s)
    live = None
    if args.view is not None:
        from .liveview import LiveView

        try:
            live = LiveView(port=args.view).start()
        except RuntimeError as exc:  # the port is taken
            print(f"error: {exc}", file=sys.stderr)
            return 2
        prog.console.print(f"live view: connect Foxglove to {live.url} (layout: config/foxglove/layout.json)")
    try:
        runner = ExperimentRunner(cfg, run_dir, config_path=Path(args.file), overrides=overrides, liveview=live)
    except ConfigError as exc:  # valid, but not on this machine (e.g. realtime.scheduling.cpus)
        if live is not None:
            live.stop()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    runner.on_preflight = lambda text: prog.console.print(text, markup=False, highlight=False)
    if not args.yes:
        runner.confirm = _ask_operator
    keys = None
    board: Live | None = None
    if status_view:
        from .console import KeyReader, status_table

        runner.show_status = True
        board = Live(console=prog.console, refresh_per_second=4, transient=False)
        runner.progress = lambda _t, _d: board.update(status_table(runner)) if board is not None else None
        keys = KeyReader(runner.operator_queue)
    else:
        runner.progress = lambda t, _d: prog.update(task, completed=t)
    try:
        with prog:
            if board is not None:
                board.start()
            if keys is not None:
                keys.start()
            try:
                with signals_as_interrupt(active=lambda: not runner.shutting_down, defer=runner.request_stop):
                    summary = runner.run()
            finally:
                if keys is not None:
                    keys.stop()
                if board is not None:
                    board.stop()
                if live is not None:
                    live.stop()
            prog.update(task, completed=cfg.duration_s)
    except PreflightRefused as exc:
        print(f"preflight: no-go, nothing was moved (see {run_dir / 'preflight.txt'})", file=sys.stderr)
        print(str(exc).splitlines()[-1], file=sys.stderr)
        return 3
    except ArmRefused as exc:
        print(f"error: {exc} (see {run_dir / 'events.jsonl'})", file=sys.stderr)
        return 4
    except (StartRefused, DriverError) as exc:  # a port in use, a link that cannot open or fails
        moved = "every vehicle was sent a stop" if runner.loop_started else "nothing was moved"
        print(f"error: {exc} ({moved}; outputs in {run_dir}/)", file=sys.stderr)
        return 2 if not runner.loop_started else 1
    except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM, SIGHUP: the run stopped every vehicle and wrote its outputs
        name = exc.signal_name if isinstance(exc, Terminated) else "SIGINT"
        print(f"interrupted ({name}): every vehicle was sent a stop; outputs in {run_dir}/", file=sys.stderr)
        return 128 + (exc.signum if isinstance(exc, Terminated) else signal.SIGINT)
    if not args.quiet:
        _print_table(summary)
        print(f"outputs in {run_dir}/ (summary.json, report.html, log.mcap, events.jsonl, figures/)")
    return 0


RUNNING = ".running"
"""A run directory's lock file: held (``flock``) by the process running in it, removed when it ends."""


def _hold_run_dir(run_dir: Path) -> IO[str] | None:
    """Lock ``run_dir`` for this process's run (:data:`RUNNING`); None if another process holds it."""
    run_dir.mkdir(parents=True, exist_ok=True)
    fh = open(run_dir / RUNNING, "a+")  # noqa: SIM115 - held for the run, closed by the caller
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        return None
    fh.seek(0)
    fh.truncate()
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    return fh


def _running_in(run_dir: Path) -> str:
    """Why ``run_dir`` may not be used if a process holds it (its lock), else ""."""
    lock = run_dir / RUNNING
    if not lock.exists():
        return ""
    fh = _hold_run_dir(run_dir)
    if fh is not None:  # left by a run that died: nobody holds it
        fh.close()
        return ""
    pid = lock.read_text().strip() or "?"
    return f"a run is still going in {run_dir} (pid {pid}): stop it (ctl estop / land) or wait for it to end"


def _claim_run_dir(run_dir: Path, overwrite: bool) -> str:
    """Make sure a run never overwrites another's records: ``run_dir`` must be new or empty; with
    ``overwrite``, a previous run in it (it holds ``config.json`` or ``events.jsonl``) is deleted first.
    Returns why not ("" if the directory may be used)."""
    if run_dir.exists() and not run_dir.is_dir():
        return f"--out {run_dir} is a file, not a directory"
    if busy := _running_in(run_dir) if run_dir.is_dir() else "":  # never delete a run that is going on
        return busy
    held = sorted(p.name for p in run_dir.iterdir() if p.name != RUNNING) if run_dir.is_dir() else []
    if not held:
        return ""
    listed = ", ".join(held[:4]) + (", …" if len(held) > 4 else "")
    if not overwrite:
        return (f"{run_dir} already holds {listed}: a run never overwrites another's records "
                "(choose another --out, or --overwrite to replace the run in it)")  # fmt: skip
    if not ((run_dir / "config.json").exists() or (run_dir / "events.jsonl").exists()):
        return f"{run_dir} holds {listed} but no run (no config.json, no events.jsonl): --overwrite only replaces a run"
    shutil.rmtree(run_dir)
    return ""


def _cmd_replay(args: argparse.Namespace) -> int:
    from .config import ConfigError
    from .replay import ReplayError, load_recording, replay

    if args.view is None and (args.rate is not None or args.no_wait):
        print("error: --rate and --no-wait go with --view", file=sys.stderr)
        return 2
    live = None
    try:
        if args.view is not None:
            load_recording(Path(args.run))  # refuse a bad run directory before anyone connects
            from .liveview import LiveView

            live = LiveView(port=args.view).start()
            say = f"live view: connect Foxglove to {live.url} (layout: config/foxglove/layout.json)"
            print(say, file=sys.stderr)
            if not args.no_wait:
                print("live view: waiting for a client to subscribe (--no-wait starts at once)", file=sys.stderr)
                live.wait_for_subscriber()
        rate = 1.0 if args.rate is None else None if math.isinf(args.rate) else args.rate
        rep = replay(Path(args.run), tolerance=args.tolerance, overrides=args.set or [], view=live, rate=rate)
    except (ReplayError, ConfigError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("replay interrupted", file=sys.stderr)
        return 130
    finally:
        if live is not None:
            live.stop()
    print(json.dumps(rep, indent=2))
    return 0 if rep["identical"] else 1


def _cmd_recover(args: argparse.Namespace) -> int:
    from .logread import LogReadError, recover
    from .recovery import RecoveryError, recover_results

    src = Path(args.run)
    src = src if src.suffix == ".mcap" else src / "log.mcap"
    dest = Path(args.out) if args.out else src.with_name(src.stem + ".recovered.mcap")
    try:
        if not src.is_file():
            raise LogReadError(f"{src}: no such log (a run directory holds log.mcap)")
        end = recover(src, dest)
    except (LogReadError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out: dict[str, Any] = {"log": str(src), "complete": end.complete, "messages": end.messages}
    if end.complete:
        out["written"] = None
        print(f"{src}: complete, nothing to recover", file=sys.stderr)
    else:
        out.update(written=str(dest), lost_bytes=end.lost_bytes, last_log_time_s=end.last_log_time_ns / 1e9)
        print(f"{src}: {end.describe()}; written to {dest} (complete, indexed)", file=sys.stderr)
    out["summary"] = None
    if not args.log_only:
        try:
            summary = recover_results(src.parent)
        except RecoveryError as exc:
            print(f"{src.parent}: results not rebuilt: {exc}", file=sys.stderr)
        except (ValueError, OSError) as exc:
            print(f"error: results not rebuilt: {exc}", file=sys.stderr)
            print(json.dumps(out))
            return 2
        else:
            out["summary"] = str(src.parent / "summary.json")
            rc = summary["recovered"]
            print(f"{src.parent}: summary.json and report rebuilt from {rc['ticks_replayed']} ticks "
                  f"(replay identical: {rc['replay_identical']})", file=sys.stderr)  # fmt: skip
    print(json.dumps(out))
    return 0


def _number(text: str, ok: Callable[[float], bool], expected: str) -> float:
    """An option's number, accepted by ``ok``; otherwise argparse's usage error saying what was ``expected``."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not ok(value):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def _rate(text: str) -> float:
    """``--rate``: a speed factor > 0, or ``max`` (infinite: as fast as the replay computes)."""
    if text.strip().lower() == "max":
        return math.inf
    return _number(text, lambda v: 0 < v < math.inf, "a speed factor > 0 (1 = real time) or 'max'")


def _port(text: str) -> int:
    """A TCP port for ``--view``: 0 (any free one) to 65535."""
    return int(_number(text, lambda v: v.is_integer() and 0 <= v <= 65535, "a port 0..65535 (0: a free one)"))


def _seconds(text: str) -> float:
    """A duration > 0 [s]."""
    return _number(text, lambda v: 0 < v < math.inf, "a duration > 0 s")


def _tolerance(text: str) -> float:
    """``replay --tolerance``: a finite difference ≥ 0."""
    return _number(text, lambda v: 0 <= v < math.inf, "a finite difference >= 0")


def _add_view_option(p: argparse.ArgumentParser) -> None:
    """``--view [PORT]``, the same on ``run`` and ``replay``."""
    p.add_argument("--view", type=_port, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the live view (Foxglove WebSocket) on 127.0.0.1:PORT (8765; 0: a free one)")  # fmt: skip


def _cmd_ctl(args: argparse.Namespace) -> int:
    from .control_channel import find_run, send

    try:
        run_dir = Path(args.run) if args.run else find_run(Path(args.runs))
        answer = send(run_dir, args.command, tuple(args.args))
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(answer))
    return 0 if answer.get("ok") else 1


def _cmd_natnet(args: argparse.Namespace) -> int:
    from tools.natnet_cli import main as natnet_main

    rc: int = natnet_main(args.rest)
    return rc


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ground-station", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("validate", help="check an experiment file and exit (0 ok, 2 problems)")
    v.add_argument("file")
    v.add_argument("--set", action="append", metavar="PATH=VALUE", help="override a config value")
    v.set_defaults(func=_cmd_validate)
    r = sub.add_parser("run", help="run an experiment")
    r.add_argument("file")
    r.add_argument("--out", help="run directory (default runs/<experiment>-<UTC time>/)")
    r.add_argument("--set", action="append", metavar="PATH=VALUE", help="override a config value")
    r.add_argument("--realtime", action="store_true", help="pace the loop on the wall clock")
    r.add_argument("--yes", action="store_true", help="start after a GO preflight without asking")
    r.add_argument("--shadow", action="store_true", help="compute and log every command, send none")
    r.add_argument("--overwrite", action="store_true", help="replace the run already in --out (deleted first)")
    _add_view_option(r)
    r.add_argument("-q", "--quiet", action="store_true")
    r.set_defaults(func=_cmd_run)
    rp = sub.add_parser("replay", help="re-run a recorded run's controllers on its mocap; exit 1 if commands differ")
    rp.add_argument("run", help="run directory (or its log.mcap)")
    rp.add_argument("--tolerance", type=_tolerance, default=0.0, help="allowed absolute difference per value")
    rp.add_argument("--set", action="append", metavar="PATH=VALUE", help="change the config for the replay")
    _add_view_option(rp)
    rp.add_argument("--rate", type=_rate, default=None, metavar="X",
                    help="with --view: speed, 1 = real time (default), 10 = ten times faster, or max")  # fmt: skip
    rp.add_argument("--no-wait", action="store_true", help="with --view: start at once, not on the first client")
    rp.set_defaults(func=_cmd_replay)
    rc = sub.add_parser(
        "recover", help="a run that died (crash, kill): a complete copy of its log, its summary.json and report rebuilt"
    )
    rc.add_argument("run", help="run directory (or its log.mcap)")
    rc.add_argument("--out", help="where to write the log (default: log.recovered.mcap beside it)")
    rc.add_argument("--log-only", action="store_true", help="recover the log only (no summary, figures, report)")
    rc.set_defaults(func=_cmd_recover)
    pb = sub.add_parser(
        "probe", help="check an experiment's mocap and vehicle links without running it (nothing armed, no setpoint)"
    )
    pb.add_argument("file")
    pb.add_argument("--vehicle", action="append", metavar="NAME", help="only this vehicle (repeatable)")
    pb.add_argument("--seconds", type=_seconds, default=3.0, help="how long to watch (default 3 s: 3 heartbeats)")
    pb.add_argument("--set", action="append", metavar="PATH=VALUE", help="override a config value")
    pb.add_argument("--no-mocap", action="store_true", help="the vehicle links only")
    pb.add_argument("--json", action="store_true", help="one JSON object per check (links: with their counters)")
    pb.set_defaults(func=_cmd_probe)
    c = sub.add_parser("ctl", help="operator commands to a running ground station (authenticated, 127.0.0.1)")
    c.add_argument("command", choices=list(COMMANDS))
    c.add_argument(
        "args",
        nargs="*",
        help="inject: VEHICLE G1,G2 (loss of effectiveness per actuator); rejoin: VEHICLE (a removed robot, back)",
    )
    c.add_argument("--run", help="run directory of the ground station (default: the latest running one)")
    c.add_argument("--runs", default="runs", help="where to look for running ground stations")
    c.set_defaults(func=_cmd_ctl)
    n = sub.add_parser("natnet", help="NatNet tools: decode captures, listen to a stream", add_help=False)
    n.add_argument("rest", nargs=argparse.REMAINDER)
    n.set_defaults(func=_cmd_natnet)
    return p


def main(argv: list[str] | None = None) -> int:
    """The ``ground-station`` command. Output piped into a reader that stops early (``… | head``) ends
    the command quietly, with the shell's code for a broken pipe (141), not a traceback."""
    try:
        return _main(argv)
    except BrokenPipeError:
        # the reader is gone: what is still buffered for stdout cannot be written either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["natnet"]:  # the NatNet tools own their whole argument list (incl. --help)
        from tools.natnet_cli import main as natnet_main

        logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
        rc_n: int = natnet_main(argv[1:])
        return rc_n
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    rc: int = args.func(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["build_parser", "main"]
