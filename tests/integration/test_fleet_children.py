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


def test_a_group_process_waits_for_the_main_ones_broker_then_its_links_work(tmp_path: Path) -> None:
    """The children start together: a group's CAN links connect to the socketcand broker the main
    child hosts, which may not be listening yet (``sim_backends.fleet.wait_for_endpoints``)."""
    import socket
    import threading

    from ground_station.messages import WheelSpeedCommand
    from sim_backends.fleet import wait_for_endpoints
    from sim_backends.socketcand_broker import SocketcandBroker
    from tools.bench.can_drain import _links  # three CAN links and their vehicle ends over one broker

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nothing listens on it now
    brokers: list[SocketcandBroker] = []
    later = threading.Timer(0.4, lambda: brokers.append(SocketcandBroker(port=port).start()))
    t0 = time.monotonic()
    later.start()
    try:
        wait_for_endpoints([("127.0.0.1", port)], timeout_s=10.0)
        assert 0.35 < time.monotonic() - t0 < 5.0  # waited for it, returned once it listened
        # the broker took the probe's connection and its close in its stride: real links work over it
        grounds, vehicles = _links(port, tmp_path, share=False)
        try:
            got: list[object] = []
            grounds[0].send(WheelSpeedCommand(grounds[0].vehicle, 0.0, 0.5, -0.5, 1))
            until = time.monotonic() + 5.0
            while not got and time.monotonic() < until:
                got.extend(vehicles[0].receive())
                time.sleep(0.01)
            assert [(c.vehicle, c.seq) for c in got] == [(grounds[0].vehicle, 1)]  # type: ignore[attr-defined]
        finally:
            for link in (*grounds, *vehicles):
                link.close()
    finally:
        later.cancel()
        for b in brokers:
            b.stop()


def test_a_broker_that_never_comes_is_named_at_the_deadline() -> None:
    import socket

    from sim_backends.fleet import wait_for_endpoints

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match=rf"socketcand broker 127.0.0.1:{port} not reachable within 0.3 s"):
        wait_for_endpoints([("127.0.0.1", port)], timeout_s=0.3)
    assert time.monotonic() - t0 < 2.0


def _state(pid: int) -> str:
    """A process's state letter ('Z': exited, not yet reaped), '' when it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return ""


@pytest.mark.network
def test_the_fleet_exits_when_the_ground_station_that_started_it_is_killed(tmp_path: Path) -> None:
    """kill -9 of the ground station leaves no simulated fleet behind holding the lab ports (it ran on
    for its whole duration and the next run failed: address already in use)."""
    import os
    import signal
    import subprocess

    from sim_backends.natnet_server import free_udp_port

    cfg = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_case1_hil.yaml"
    fleet = [
        sys.executable, "-m", "sim_backends.fleet", str(cfg), "--epoch-ns", str(time.monotonic_ns()),
        "--natnet-port", str(free_udp_port()), "--natnet-data-port", str(free_udp_port()),
        "--vehicles", "leader", "--duration", "120",
    ]  # fmt: skip
    # a stand-in for the ground station: starts the fleet, waits for READY, says its pid, waits
    parent_code = (
        "import subprocess, sys, time\n"
        f"p = subprocess.Popen({fleet!r}, stdout=subprocess.PIPE, start_new_session=True)\n"
        "assert p.stdout is not None\n"
        "for line in p.stdout:\n"
        "    if line.strip() == b'READY':\n"
        "        break\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(120)\n"
    )
    repo = cfg.parents[2]  # the config's paths (its signing key) are the repository's
    parent = subprocess.Popen([sys.executable, "-c", parent_code], stdout=subprocess.PIPE, cwd=repo)
    assert parent.stdout is not None
    pid = 0
    try:
        line = parent.stdout.readline()
        assert line.strip().isdigit(), f"the fleet did not start: {line!r}"
        pid = int(line)
        assert _state(pid) not in ("", "Z")  # serving
        parent.kill()
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while _state(pid) not in ("", "Z") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _state(pid) in ("", "Z"), "the fleet outlived its ground station"
    finally:
        if parent.poll() is None:
            parent.kill()
        if pid and _state(pid) not in ("", "Z"):
            os.kill(pid, signal.SIGKILL)
