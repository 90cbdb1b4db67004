"""The simulated fleet's child processes (real time, ``spawn_fleet``): the groups started together, each
awaited until it prints READY; one that exits or stays silent refuses the run by its deadline, and every
child is stopped."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from ground_station.runner import ExperimentRunner
from tools.bench.teams import team_config


def _runner(tmp_path: Path) -> ExperimentRunner:
    return ExperimentRunner(team_config(2, 1.0, mcap=False), tmp_path)


def _child(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_children_start_together_and_each_is_awaited_until_ready(tmp_path: Path) -> None:
    runner = _runner(tmp_path)
    t0 = time.monotonic()
    # each takes 0.8 s to get ready, and says something first (stdout, in two writes)
    code = "import time; print('warming up', flush=True); time.sleep(0.8); print('READY', flush=True); time.sleep(30)"
    for name in ("main", "f1+f2"):
        runner._launch_child(name, _child(code))
    deadline = runner.wall.now() + 10.0
    try:
        for name in ("main", "f1+f2"):
            runner._await_child(name, deadline)
        took = time.monotonic() - t0
        assert took < 1.5, took  # together: 0.8 s, not one after the other (1.6 s)
        started = [e["group"] for e in runner.log.events if e["type"] == "fleet_started"]
        assert started == ["main", "f1+f2"]
    finally:
        procs = [p for p, _ in runner.fleet.values()]
        runner._stop_fleet()
    assert all(p.poll() is not None for p in procs) and not runner.fleet


def test_a_silent_child_refuses_the_run_at_its_deadline_and_every_child_is_stopped(tmp_path: Path) -> None:
    runner = _runner(tmp_path)
    runner._launch_child("main", _child("import time; print('READY', flush=True); time.sleep(30)"))
    runner._launch_child("f1", _child("import time; print('loading', flush=True); time.sleep(30)"))
    procs = [p for p, _ in runner.fleet.values()]
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match=r"fleet 'f1' did not start: not ready within 20 s .*last output 'loading'"):
        deadline = runner.wall.now() + 0.7
        runner._await_child("main", deadline)
        runner._await_child("f1", deadline)
    assert time.monotonic() - t0 < 5.0  # its deadline, not its 30 s of silence
    assert all(p.poll() is not None for p in procs) and not runner.fleet  # both stopped


def test_a_child_that_exits_refuses_the_run_with_its_last_words(tmp_path: Path) -> None:
    runner = _runner(tmp_path)
    runner._launch_child("main", _child("import sys; print('no such vehicle: f9'); sys.exit(2)"))
    why = r"fleet 'main' did not start: exited with code 2 .*fleet-main\.log.*'no such vehicle: f9'"
    with pytest.raises(RuntimeError, match=why):
        runner._await_child("main", runner.wall.now() + 10.0)
    assert not runner.fleet
    assert [e for e in runner.log.events if e["type"] == "fleet_exited" and e["returncode"] == 2]


def test_a_child_runs_on_the_fleet_cpus_from_its_start(tmp_path: Path) -> None:
    import os

    cpu = min(os.sched_getaffinity(0))
    cfg = team_config(2, 1.0, mcap=False)
    sched = cfg.realtime.scheduling.model_copy(update={"fleet_cpus": [cpu]})
    runner = ExperimentRunner(
        cfg.model_copy(update={"realtime": cfg.realtime.model_copy(update={"scheduling": sched})}), tmp_path
    )
    runner._launch_child(
        "main", _child("import os, time; print('READY', sorted(os.sched_getaffinity(0)), flush=True); time.sleep(30)")
    )
    try:
        proc = runner.fleet["main"][0]
        assert os.sched_getaffinity(proc.pid) == {cpu}
        assert proc.stdout is not None
        assert proc.stdout.readline() == f"READY [{cpu}]\n".encode()  # what the child itself saw
    finally:
        runner._stop_fleet()
