"""``kill PID`` (SIGTERM) or a closed terminal (SIGHUP) ends a run as Ctrl-C does: every vehicle is sent
its stops, the results are written and the log is closed, complete."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ground_station.logread import LogScan
from ground_station.termination import Terminated, signals_as_interrupt

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


def _default_signals() -> None:
    """In the child: the signals at their defaults, whatever this test process inherited (a job started
    in the background has SIGINT ignored, ``nohup`` SIGHUP; an ignored signal stays ignored)."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signalled_run_stops_every_vehicle_and_writes_its_outputs(tmp_path: Path, sig: signal.Signals) -> None:
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "ground_station.cli", "run", str(EXP / "paper_case1_severe.yaml"), "--out", str(run),
           "-q", "--set", "outputs.figures=false", "--set", "outputs.report=false"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_signals)
    try:
        deadline = time.monotonic() + 120.0
        log = run / "log.mcap"
        while not (log.exists() and log.stat().st_size > 2_000_000):  # some seconds into the experiment
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the run did not get going"
            time.sleep(0.02)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + sig, err
    assert f"interrupted ({sig.name}): every vehicle was sent a stop" in err

    summary = json.loads((run / "summary.json").read_text())
    assert summary["sim_time_s"] < 55.0  # it ended early, on the signal
    types = [(e["type"], e.get("signal"), e.get("reason")) for e in summary["events"]]
    assert ("interrupted", sig.name, None) in types
    assert ("stop_all", None, "operator") in types
    scan = LogScan(log)
    stops = {c.topic for _, c, _ in scan if c.topic.startswith("/stop/")}
    assert scan.end is not None and scan.end.complete  # closed with its summary
    assert stops == {"/stop/leader", "/stop/f1", "/stop/f2"}


def test_signals_as_interrupt_raises_once_then_ignores_and_restores() -> None:
    saved = {s: signal.signal(s, signal.SIG_DFL) for s in (signal.SIGTERM, signal.SIGHUP)}
    before = signal.getsignal(signal.SIGTERM)
    with signals_as_interrupt():
        with pytest.raises(Terminated) as ei:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler runs at the next bytecode
        assert ei.value.signal_name == "SIGTERM" and ei.value.signum == signal.SIGTERM
        os.kill(os.getpid(), signal.SIGHUP)  # the shutdown is under way: ignored
        time.sleep(0.05)
    assert signal.getsignal(signal.SIGTERM) is before
    for s, h in saved.items():
        signal.signal(s, h)


def test_a_signal_during_the_shutdown_is_ignored() -> None:
    saved = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    shutting_down, deferred, reached = [False], [], []
    try:
        with signals_as_interrupt(active=lambda: not shutting_down[0], defer=lambda s: deferred.append(s) is None):
            assert signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, signal.SIG_IGN)  # ours
            shutting_down[0] = True
            os.kill(os.getpid(), signal.SIGTERM)  # e.g. while the results are written: must not cut that short
            time.sleep(0.05)
            reached.append(True)  # no Terminated raised
    finally:
        signal.signal(signal.SIGTERM, saved)
    assert reached == [True] and deferred == []  # neither raised nor handed to the loop


def test_outside_the_main_thread_it_changes_nothing() -> None:
    before = signal.getsignal(signal.SIGTERM)
    seen: list[object] = []

    def body() -> None:
        with signals_as_interrupt():
            seen.append(signal.getsignal(signal.SIGTERM))

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen == [before]


def test_a_signal_ignored_at_start_stays_ignored() -> None:
    """``nohup`` starts the ground station with SIGHUP ignored: a closed terminal must not end the run."""
    before = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    term_before = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with signals_as_interrupt():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.05)
            assert signal.getsignal(signal.SIGTERM) != signal.SIG_DFL  # SIGTERM (at its default) is taken
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGHUP, before)
        signal.signal(signal.SIGTERM, term_before)


def test_while_the_loop_runs_a_signal_is_deferred_to_the_next_tick() -> None:
    saved = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    requests: list[int] = []
    try:
        with signals_as_interrupt(defer=lambda s: requests.append(s) is None):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # no exception here: the loop raises it at its next tick
        assert requests == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, saved)


def test_the_loop_raises_a_requested_stop_at_the_start_of_a_tick(tmp_path: Path) -> None:
    from ground_station.config import load_config
    from ground_station.runner import ExperimentRunner

    overrides = ["duration_s=5", "outputs.figures=false", "outputs.report=false"]
    cfg = load_config(EXP / "paper_case1_severe.yaml", overrides)
    runner = ExperimentRunner(cfg, tmp_path)
    assert runner.request_stop(signal.SIGTERM) is False  # before the loop: the caller raises at once
    orig = runner._tick

    def tick(k: int, now: float) -> object:
        if k == 100:
            assert runner.request_stop(signal.SIGTERM) is True  # as the handler would, mid-tick
        return orig(k, now)

    runner._tick = tick  # type: ignore[method-assign]
    with pytest.raises(Terminated):
        runner.run()
    assert len(runner.tick_ms) == 101  # tick 100 ran whole; 101 never started
    scan = LogScan(tmp_path / "log.mcap")
    ticks = [c.topic for _, c, _ in scan].count("/tick")
    assert scan.end is not None and scan.end.complete and ticks == 101
