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


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signalled_run_stops_every_vehicle_and_writes_its_outputs(tmp_path: Path, sig: signal.Signals) -> None:
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "ground_station.cli", "run", str(EXP / "paper_case1_severe.yaml"), "--out", str(run),
           "-q", "--set", "outputs.figures=false", "--set", "outputs.report=false"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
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
    before = signal.getsignal(signal.SIGTERM)
    with signals_as_interrupt():
        with pytest.raises(Terminated) as ei:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler runs at the next bytecode
        assert ei.value.signal_name == "SIGTERM" and ei.value.signum == signal.SIGTERM
        os.kill(os.getpid(), signal.SIGHUP)  # the shutdown is under way: ignored
        time.sleep(0.05)
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_signal_during_the_shutdown_is_ignored() -> None:
    shutting_down = [False]
    with signals_as_interrupt(active=lambda: not shutting_down[0]):
        shutting_down[0] = True
        os.kill(os.getpid(), signal.SIGTERM)  # e.g. while the results are written: must not cut that short
        time.sleep(0.05)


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
