"""Real-time loopback (HIL rehearsal): the fleet in its own process, real MAVLink/CAN/Zenoh/NatNet on 127.0.0.1."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import can
import pytest

from ground_station.cli import main
from ground_station.config import load_config

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


BATTERY = "{warn_v: 11.1, critical_v: 10.0}"


def _run_and_rejoin(overrides: list[str], run_dir: Path, names: tuple[str, ...]) -> tuple[dict[str, Any], list[str]]:
    """Run paper_case1_hil with ``overrides`` in real time while an operator, from a second process,
    waits for the last of ``names`` to be removed, then 3 s more (their links back at 10 s), and asks
    ``ctl rejoin`` for each; (the run's summary, the operator's answers)."""
    import json
    import subprocess
    import sys
    import threading
    import time

    from ground_station.runner import ExperimentRunner

    cfg = load_config(EXP / "paper_case1_hil.yaml", overrides)
    runner = ExperimentRunner(cfg, run_dir, config_path=EXP / "paper_case1_hil.yaml", overrides=overrides)
    answers: list[str] = []

    def removed() -> bool:
        path = run_dir / "events.jsonl"
        events = [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.exists() else []
        return any(e.get("decision") == "reassign" and names[-1] in (e.get("removed") or {}) for e in events)

    def operator() -> None:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and not removed():
            time.sleep(0.1)
        time.sleep(3.0)  # the links are back at 10 s (removed at ≈ 8.5 s)
        for name in names:
            answers.append(subprocess.run([sys.executable, "-m", "ground_station.cli", "ctl", "rejoin", name,
                                           "--run", str(run_dir)], capture_output=True, text=True).stdout)  # fmt: skip

    th = threading.Thread(target=operator)
    th.start()
    try:
        summary = runner.run()
    finally:
        th.join()
    return summary, answers


@pytest.mark.slow
@pytest.mark.network
def test_paper_case1_in_real_time_over_the_real_protocols(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    out = tmp_path / "run"
    rc = main(
        [
            "run",
            str(EXP / "paper_case1_hil.yaml"),
            "--out",
            str(out),
            "-q",
            "--set",
            "duration_s=16",
            "--set",
            "simulation.faults=[{t_s: 7.0, vehicle: f2, gamma: [0.0, 0.9]}]",
            "--set",
            "outputs.figures=false",
            # batteries reported over each protocol (MAVLink NAMED_VALUE_FLOAT, CAN FTCC_Telemetry, Zenoh)
            *("--set", "simulation.batteries=[{vehicle: leader, start_v: 12.4, drain_v_per_s: 0.01},"
              " {vehicle: f1, start_v: 11.5, drain_v_per_s: 0.05}, {vehicle: f2, start_v: 12.0}]"),
            *[x for n in ("leader", "f1", "f2") for x in ("--set", f"vehicles.{n}.battery={BATTERY}")],
        ]
    )  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "realtime"
    # the voltages arrived over every link: f1's fell below its warning at 8 s (11.5 V − 0.05 V/s)
    bat = s["battery"]
    assert set(bat) == {"leader", "f1", "f2"} and bat["f2"]["min_v"] == pytest.approx(12.0, abs=1e-5)
    # read to the end of the experiment (16 s) at least, the landing included at most
    assert 12.4 - 0.01 * s["sim_time_s"] - 0.01 <= bat["leader"]["min_v"] <= 12.4 - 0.01 * 16
    assert bat["f1"]["low_at_s"] == pytest.approx(8.0, abs=0.6) and bat["f1"]["critical_at_s"] is None
    assert [e["vehicle"] for e in s["events"] if e["type"] == "battery_low"] == ["f1"]
    # the severe fault report crossed Zenoh, the decision was taken, the survivor re-assigned
    (d,) = [e for e in s["events"] if e.get("decision") == "reassign"]
    assert d["removed"] == {"f2": "fault"}
    assert d["slot_map"] == {"f1": {"distance_m": 0.75, "angle_deg": 90.0}}
    assert s["vehicles"]["f2"]["status"] == "removed"
    # every link carried traffic both ways, nothing undecodable
    for name in ("leader", "f1", "f2"):
        link = s["links"][name]
        assert link["sent"] > 100 and link["received"] > 5, (name, link)
        assert link["decode_errors"] == 0
    # every stop was confirmed by its vehicle over its protocol (MAVLink COMMAND_ACK, CAN FTCC_StopAck,
    # Zenoh <prefix>/<vehicle>/stopped): f2's removal and everyone's at the end
    assert s["stops"]["f2"]["stops"] == 2 and s["stops"]["leader"]["stops"] == s["stops"]["f1"]["stops"] == 1
    # within the configured window (safety.stop_repeat_s, 0.25 s: past it a stop is reported unconfirmed).
    # No tighter wall-time bound here: on a loaded 2-core CI machine a confirmation once took 0.103 s.
    window = load_config(EXP / "paper_case1_hil.yaml").safety.stop_repeat_s
    for name, c in s["stops"].items():
        assert c["confirmed"] == c["stops"] and c["unconfirmed"] == 0, (name, c)
        assert 0 < c["max_after_s"] < window, (name, c, window)
    confirmed = [e for e in s["events"] if e["type"] == "stop_confirmed"]
    assert len(confirmed) == sum(c["stops"] for c in s["stops"].values())
    assert not [e for e in confirmed if e["late"]], confirmed
    assert not [e for e in s["events"] if e["type"] == "stop_unconfirmed"]
    # mocap came from real NatNet datagrams
    assert s["mocap"]["received"] > 1000 and s["mocap"]["decode_errors"] == 0
    # loop timing was measured, not assumed
    assert s["loop"]["lateness_ms"] is not None and s["loop"]["ticks"] > 1000
    # the UAV flew (tracking its altitude reference, take-off and landing included) and landed at the end
    assert s["uav"]["max_altitude_error_m_after_takeoff"] < 0.1
    assert s["vehicles"]["leader"]["final_pose"]["z_m"] < 0.1
    assert [e["message"] for e in s["events"] if e["type"] == "landed"] == ["landed at the end of the experiment"]
    assert not [e for e in s["events"] if e["type"] == "abort"]  # a normal end, not an abort
    # raw traffic recorded in standard formats
    assert (out / "mavlink.tlog").stat().st_size > 10_000
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(out / "mavlink.tlog"), dialect="common")
    n = 0
    while tlog.recv_match(blocking=False) is not None:
        n += 1
    assert n > 1000
    frames = list(can.LogReader(str(out / "can.log")))
    assert len(frames) > 100
    # every stop was repeated over the real links (safety.stop_repeat_s = 0.25: 13 more, one a control
    # period): f2's after its removal, and everyone's at the end, after the landing
    from mcap.reader import make_reader

    stops: dict[str, list[float]] = {}
    with open(out / "log.mcap", "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(topics=["/stop/leader", "/stop/f1", "/stop/f2"]):
            assert schema is not None and schema.name == "gs.Stop"
            stops.setdefault(channel.topic.rsplit("/", 1)[1], []).append(message.log_time / 1e9)
    t_removed = d["t_s"]
    f2_removal = [t for t in stops["f2"] if t < t_removed + 1.0]
    assert len(f2_removal) == 14 and f2_removal[0] == pytest.approx(t_removed, abs=1e-3), stops["f2"]
    for name in ("leader", "f1", "f2"):
        at_exit = [t for t in stops[name] if t > t_removed + 1.0]
        assert len(at_exit) == 14, (name, at_exit)
        assert at_exit[-1] - at_exit[0] == pytest.approx(0.26, abs=0.02), (name, at_exit)
    # the real-time run replays exactly: its measured control periods, the fault reports and the
    # decision at their recorded ticks, the landing from its recorded start
    capsys.readouterr()
    assert main(["replay", str(out)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["identical"] and rep["first_differences"] == [], rep
    assert all(v["replayed"] > 100 and v["differing"] == 0 for v in rep["vehicles"].values()), rep


@pytest.mark.slow
@pytest.mark.network
def test_killing_a_vehicle_process_mid_run(tmp_path: Path) -> None:
    """f2's process is killed: it is declared lost within the link timeout, f1 is re-assigned, the run ends cleanly."""
    import json
    import threading

    from ground_station.runner import ExperimentRunner

    overrides = ["duration_s=18", "simulation.faults=[]", "outputs.figures=false"]
    cfg = load_config(EXP / "paper_case1_hil.yaml", overrides)
    runner = ExperimentRunner(cfg, tmp_path, config_path=EXP / "paper_case1_hil.yaml", overrides=overrides)
    killed: dict[str, float] = {}

    done = threading.Event()

    def kill() -> None:
        # 6 s into the loop (not from the call: a loaded machine can take seconds to start the fleet,
        # pass preflight and arm, and a kill then would refuse the start instead)
        while not runner.in_loop and not done.wait(0.01):
            pass
        if done.wait(6.0):
            return
        proc, _ = runner.fleet["f2"]
        proc.kill()
        killed["t"] = runner.clock.now()

    killer = threading.Thread(target=kill)
    killer.start()
    try:
        summary = runner.run()
    finally:
        done.set()
        killer.join()
    assert "t" in killed
    (d,) = [e for e in summary["events"] if e.get("decision") == "reassign"]
    assert d["removed"] == {"f2": "link_loss"}
    timeout = runner.coord.settings.link_timeout_s
    assert killed["t"] < d["t_s"] <= killed["t"] + timeout + 0.5
    assert d["slot_map"] == {"f1": {"distance_m": 0.75, "angle_deg": 90.0}}
    exited = [e for e in summary["events"] if e["type"] == "fleet_exited"]
    assert [e["group"] for e in exited] == ["f2"]
    # the logs are intact: the journal parses, the MCAP has its summary
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    tail = [e["type"] for e in events[-8:]]
    assert "stop_all" in tail and tail[-2:] == ["disarmed", "fleet_exited"]
    # the end's stops: the two running vehicles confirmed theirs, the killed one is reported
    after = events[[e["type"] for e in events].index("stop_all") :]
    assert sorted(e["vehicle"] for e in after if e["type"] == "stop_confirmed" and e["reason"] == "exit") == [
        "f1",
        "leader",
    ]
    assert [(e["vehicle"], e["level"]) for e in after if e["type"] == "stop_unconfirmed"] == [("f2", 4)]
    from mcap.reader import make_reader

    with open(tmp_path / "log.mcap", "rb") as fh:
        assert make_reader(fh).get_summary() is not None
    # the other links kept their commands flowing
    assert summary["links"]["f1"]["sent"] > 800 and summary["links"]["leader"]["sent"] > 3000


@pytest.mark.slow
@pytest.mark.network
def test_hil_outcome_matches_lockstep(tmp_path: Path) -> None:
    """paper_case1_hil (real time, real protocols) ends where paper_case1_severe (lockstep) ends: 5 cm, 5°."""
    import json

    assert main(["run", str(EXP / "paper_case1_severe.yaml"), "--out", str(tmp_path / "ls"), "-q",
                 "--set", "outputs.figures=false"]) == 0  # fmt: skip
    assert main(["run", str(EXP / "paper_case1_hil.yaml"), "--out", str(tmp_path / "rt"), "-q",
                 "--set", "outputs.figures=false"]) == 0  # fmt: skip
    ls = json.loads((tmp_path / "ls" / "summary.json").read_text())
    rt = json.loads((tmp_path / "rt" / "summary.json").read_text())
    # Every follower's outcome matches to 5 cm / 5°: the survivor in its new slot, the removed robot where
    # it stopped. Both runs report FDD estimates on the same 10 Hz grid of the shared t = 0, and the
    # real-time mission follows the clock through overruns (measured under load: formation within 5 mm
    # and 1.1°, f2's stopping point within 10–30 mm).
    for name in ("f1", "f2"):
        a, b = ls["formation"][name], rt["formation"][name]
        assert abs(a["final_distance_m"] - b["final_distance_m"]) < 0.05, (name, a, b)
        assert abs((a["final_angle_deg"] - b["final_angle_deg"] + 180) % 360 - 180) < 5.0, (name, a, b)
        assert ls["vehicles"][name]["status"] == rt["vehicles"][name]["status"]
    p, q = ls["vehicles"]["f2"]["final_pose"], rt["vehicles"]["f2"]["final_pose"]
    assert math.hypot(p["x_m"] - q["x_m"], p["y_m"] - q["y_m"]) < 0.05, (p, q)
    # (a loaded machine can also produce hold/resume pairs from late mocap frames: not compared)
    (d_ls,) = [e for e in ls["events"] if e.get("decision") == "reassign"]
    (d_rt,) = [e for e in rt["events"] if e.get("decision") == "reassign"]
    assert d_rt["decision"] == d_ls["decision"] == "reassign"
    # The same FDD report confirms the fault (in the same control tick: a mocap-synchronised tick runs on
    # its frame, up to a period before the deadline lockstep stamps it), or the next one, 0.1 s later,
    # when the arrival-stamped reports span a hair under the 0.3 s confirmation window; plus a stall
    # (measured up to 70 ms on this machine under load).
    assert -0.0055 <= d_rt["t_s"] - d_ls["t_s"] < 0.2, (d_ls["t_s"], d_rt["t_s"])
    # the loop's timing figures are there and plausible (ms)
    loop = rt["loop"]
    for key in ("tick_compute_ms", "lateness_ms", "e2e_latency_ms"):
        assert set(loop[key]) == {"p50", "p99", "max"}, (key, loop[key])
        assert 0.0 <= loop[key]["p50"] <= loop[key]["p99"] <= loop[key]["max"], (key, loop[key])
    assert loop["lateness_ms"]["p50"] < 1.0, loop  # the loop wakes on time
    # a NatNet frame's commands leave within a tick period (5 ms) of its arrival, typically one compute time
    assert 0.0 < loop["e2e_latency_ms"]["p50"] < 5.0, loop
    assert loop["tick_compute_ms"]["p50"] < 5.0, loop  # one tick fits its period
    duration_ticks = 60 * loop["inner_rate_hz"]  # plus the landing
    assert loop["ticks"] + loop["skipped_ticks"] >= duration_ticks, loop
    assert loop["ticks"] > 0.9 * duration_ticks, loop  # overruns are the exception
    assert len([e for e in rt["events"] if e["type"] == "overrun"]) == min(loop["overruns"], 50)  # the first 50 in full


@pytest.mark.slow
@pytest.mark.network
def test_a_real_time_run_pinned_to_one_cpu_and_its_fleet_to_the_other(tmp_path: Path) -> None:
    """``realtime.scheduling.cpus`` / ``fleet_cpus``: every thread of the ground station on its CPU (the
    summary says which), the fleet's processes on theirs, the run as usual; afterwards this process
    may run everywhere again (the test session goes on in it)."""
    import json

    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        pytest.skip("needs two CPUs")
    gs, fleet = allowed[-1], allowed[0]
    assert main(["run", str(EXP / "hexagon_hil.yaml"), "--out", str(tmp_path), "-q", "--yes",
                 "--set", "duration_s=4", "--set", "outputs.figures=false", "--set", "outputs.report=false",
                 "--set", f"realtime.scheduling.cpus=[{gs}]",
                 "--set", f"realtime.scheduling.fleet_cpus=[{fleet}]"]) == 0  # fmt: skip
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["loop"]["scheduling"]["cpus"] == [gs], summary["loop"]["scheduling"]
    assert sorted(os.sched_getaffinity(0)) == allowed  # put back
    assert all(v["status"] == "active" for v in summary["vehicles"].values()), summary["vehicles"]
    assert summary["loop"]["ticks"] > 0.9 * 4 * summary["loop"]["inner_rate_hz"]
    assert all(s["confirmed"] >= 1 for s in summary["stops"].values()), summary["stops"]


@pytest.mark.slow
@pytest.mark.network
def test_estop_from_a_second_terminal_stops_every_vehicle_within_100_ms(tmp_path: Path) -> None:
    import json
    import re
    import subprocess
    import sys
    import threading
    import time

    from ground_station.runner import ExperimentRunner

    overrides = ["duration_s=30", "simulation.faults=[]", "outputs.figures=false"]
    cfg = load_config(EXP / "paper_case1_hil.yaml", overrides)
    runner = ExperimentRunner(cfg, tmp_path, config_path=EXP / "paper_case1_hil.yaml", overrides=overrides)
    answers: list[str] = []

    def operator() -> None:
        # 3 s of control ticks (50 Hz) recorded first, however long the fleet took to start: a fixed
        # 3 s after the channel opened left f1 83 commands on a loaded machine (the fleet still starting)
        deadline = time.monotonic() + 20.0
        while not (tmp_path / "control.json").exists() or len(runner.series.t) < 150:
            if time.monotonic() > deadline:
                return  # no answers: the test fails below, naming this
            time.sleep(0.05)
        # a forged command (wrong key) is refused and changes nothing
        forged = dict(json.loads((tmp_path / "control.json").read_text()), key="00" * 32)
        (tmp_path / "forged").mkdir()
        (tmp_path / "forged" / "control.json").write_text(json.dumps(forged))
        answers.append(subprocess.run([sys.executable, "-m", "ground_station.cli", "ctl", "estop", "--run",
                                       str(tmp_path / "forged")], capture_output=True, text=True).stdout)  # fmt: skip
        time.sleep(0.5)
        answers.append(subprocess.run([sys.executable, "-m", "ground_station.cli", "ctl", "estop", "--run",
                                       str(tmp_path)], capture_output=True, text=True).stdout)  # fmt: skip

    th = threading.Thread(target=operator)
    th.start()
    t0 = time.monotonic()
    summary = runner.run()
    th.join()
    assert len(answers) == 2, "the run did not record 3 s of control ticks within 20 s of opening its channel"
    assert time.monotonic() - t0 < 25  # the run ended at the e-stop, not at 30 s
    assert '"ok": false' in answers[0] and '"ok": true' in answers[1]
    (ev,) = [e for e in summary["events"] if e["type"] == "operator_command"]
    assert ev["cmd"] == "estop"
    t_estop = ev["t_s"]
    assert next(e for e in summary["events"] if e["type"] == "abort")["message"] == "operator e-stop"
    # every simulated vehicle (three processes) logged the e-stop's arrival, within 100 ms
    received = {}
    for log in tmp_path.glob("fleet-*.log"):
        for m in re.finditer(r"vehicle (\w+): stop \((\w+)\) received at t=([-\d.]+)", log.read_text()):
            received.setdefault(m.group(1), (m.group(2), float(m.group(3))))
    assert set(received) == {"leader", "f1", "f2"}, received
    for name, (reason, t) in received.items():
        assert reason == "estop", (name, reason)
        # the fleet stamps receipt with its physics clock, which runs up to one 5 ms chunk behind the wall
        assert -0.006 <= t - t_estop < 0.1, (name, t - t_estop)
    assert (tmp_path / "summary.json").exists() and (tmp_path / "events.jsonl").exists()
    assert not (tmp_path / "control.json").exists()  # the channel was closed with the run
    # and the run replays exactly, the e-stop applied at the tick it was
    from ground_station.replay import replay

    rep = replay(tmp_path, rate=None)
    assert rep["identical"] and rep["first_differences"] == [], rep
    for name, v in rep["vehicles"].items():  # everything but the e-stop's 13 repeats at the exit (not replayed)
        assert v["replayed"] > 100 and v["replayed"] == v["recorded"] - 13, (name, v)


@pytest.mark.slow
@pytest.mark.network
def test_sigterm_to_a_real_time_run_stops_and_disarms_every_vehicle(tmp_path: Path) -> None:
    """``kill PID`` mid-flight: the run takes the Ctrl-C path over the real links (stops repeated,
    fleet disarmed and shut down), writes its results, exits 143."""
    import json
    import signal
    import subprocess
    import sys
    import time

    from ground_station.logread import LogScan

    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "ground_station.cli", "run", str(EXP / "paper_case1_hil.yaml"), "--out", str(run),
           "-q", "--set", "duration_s=30", "--set", "simulation.faults=[]",
           "--set", "outputs.figures=false"]  # fmt: skip
    default = lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL)  # noqa: E731 - whatever this process inherited
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=default)
    try:
        deadline = time.monotonic() + 120.0
        while True:  # until the leader has taken off (a few seconds after t = 0)
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the run did not get going"
            events = (run / "events.jsonl").read_text() if (run / "events.jsonl").exists() else ""
            if '"type": "start"' in events and (run / "log.mcap").stat().st_size > 1_500_000:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + signal.SIGTERM, err
    s = json.loads((run / "summary.json").read_text())
    types = [(e["type"], e.get("signal"), e.get("reason")) for e in s["events"]]
    assert ("interrupted", "SIGTERM", None) in types and ("stop_all", None, "operator") in types
    stops: dict[str, int] = {}
    scan = LogScan(run / "log.mcap")
    for _, channel, _ in scan:
        if channel.topic.startswith("/stop/"):
            stops[channel.topic] = stops.get(channel.topic, 0) + 1
    assert scan.end is not None and scan.end.complete
    assert stops == {"/stop/leader": 14, "/stop/f1": 14, "/stop/f2": 14}  # each stop and its 13 repeats
    # the robots disarmed; the UAV, told to land, may still be in the air and refuse (it lands on its own)
    (disarm,) = [e for e in s["events"] if e["type"] == "disarmed"]
    assert disarm["vehicles"]["f1"] == disarm["vehicles"]["f2"] == "disarmed", disarm
    assert disarm["vehicles"]["leader"] in ("disarmed", "refused (still armed)"), disarm


@pytest.mark.slow
@pytest.mark.network
def test_paper_case1_in_real_time_over_a_serial_line_and_tcp(tmp_path: Path) -> None:
    """The leader's MAVLink over a serial line (921600 baud, signed; the fleet's end is a
    pseudo-terminal linked where the config names the device), f1's over TCP to the vehicle, f2's
    over TCP from it (tcpin: the vehicle dials in; its fault report comes that way): the same
    mission as over UDP, CAN and Zenoh, every packet framed, the stops repeated at the end."""
    import json
    import socket

    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    tcp_port, tcpin_port = ports
    tty = tmp_path / "dev" / "ttyLeader"
    out = tmp_path / "run"
    overrides = [
        f"vehicles[0].transport=mavlink+serial://{tty}?baud=921600&sysid=1&key_file=config/keys/sim_leader.key",
        f"vehicles[1].transport=mavlink+tcp://127.0.0.1:{tcp_port}?sysid=2",
        f"vehicles[2].transport=mavlink+tcpin://127.0.0.1:{tcpin_port}?sysid=3",
        "duration_s=14",
        "simulation.faults=[{t_s: 6.0, vehicle: f2, gamma: [0.0, 0.9]}]",
        "outputs.figures=false",
    ]
    args = ["run", str(EXP / "paper_case1_hil.yaml"), "--out", str(out), "-q"]
    assert main(args + [x for o in overrides for x in ("--set", o)]) == 0
    s = json.loads((out / "summary.json").read_text())
    (d,) = [e for e in s["events"] if e.get("decision") == "reassign"]
    assert d["removed"] == {"f2": "fault"} and d["slot_map"] == {"f1": {"distance_m": 0.75, "angle_deg": 90.0}}
    for name, least in (("leader", 2000), ("f1", 400), ("f2", 200)):  # 200 Hz PWM on the line, 50 Hz wheels
        link = s["links"][name]
        assert link["sent"] > least and link["received"] > 5, (name, link)
        # tcpin: what went before the vehicle dialled in (a heartbeat, an arm request, repeated) is dropped
        most = 5 if name == "f2" else 0
        assert link["decode_errors"] == 0 and link["dropped"] <= most and link["disconnects"] == 0, (name, link)
    assert s["uav"]["max_altitude_error_m_after_takeoff"] < 0.1  # it flew on the serial line's commands
    assert s["vehicles"]["leader"]["final_pose"]["z_m"] < 0.1
    assert not tty.exists() and not tty.is_symlink()  # the fleet removed its device link
    # every stop confirmed over the serial line and the two TCP links
    assert all(c["confirmed"] == c["stops"] > 0 and c["unconfirmed"] == 0 for c in s["stops"].values()), s["stops"]
    from mcap.reader import make_reader

    stops: dict[str, int] = {}
    with open(out / "log.mcap", "rb") as fh:
        for _, channel, _ in make_reader(fh).iter_messages(topics=["/stop/leader", "/stop/f1", "/stop/f2"]):
            stops[channel.topic] = stops.get(channel.topic, 0) + 1
    assert stops == {"/stop/leader": 14, "/stop/f1": 14, "/stop/f2": 28}  # f2: at its removal and at the end
    assert [e["type"] for e in s["events"] if e.get("vehicle") == "f2" and e["type"].startswith("link_")] == [
        "link_connected"
    ]


@pytest.mark.slow
@pytest.mark.network
def test_robots_whose_links_came_back_rejoin_over_can_and_zenoh(tmp_path: Path) -> None:
    """f1 (CAN) and f2 (Zenoh) lose their radios for 6 s and are removed; once the links are back the
    operator takes them back with ``ctl rejoin`` from a second terminal: each re-armed over its own
    protocol and re-assigned, the team whole again."""
    from ground_station.replay import replay

    overrides = [
        "duration_s=24",
        "simulation.faults=[]",
        "outputs.figures=false",
        "simulation.link_outages=[{vehicle: f1, start_s: 4.0, end_s: 10.0}, {vehicle: f2, start_s: 4.0, end_s: 10.0}]",
    ]
    summary, answers = _run_and_rejoin(overrides, tmp_path, ("f1", "f2"))
    assert all('"ok": true' in a for a in answers), answers
    ev = summary["events"]
    removed = {n: c for e in ev if e.get("decision") == "reassign" for n, c in e["removed"].items()}
    assert removed == {"f1": "link_loss", "f2": "link_loss"}
    asked = {e["vehicle"]: e["t_s"] for e in ev if e["type"] == "rejoin_requested"}
    back = {e["vehicle"]: e for e in ev if e.get("decision") == "rejoin"}
    assert set(asked) == set(back) == {"f1", "f2"}, [e for e in ev if "rejoin" in str(e.get("type"))]
    for name in ("f1", "f2"):
        assert 0 < back[name]["t_s"] - asked[name] < 0.5, (name, back[name], asked[name])  # re-armed over its link
    assert back["f2"]["slot_map"] == {
        "f1": {"distance_m": 0.75, "angle_deg": 120.0},
        "f2": {"distance_m": 0.75, "angle_deg": 240.0},
    }
    assert summary["vehicles"]["f1"]["status"] == summary["vehicles"]["f2"]["status"] == "active"
    assert not [e for e in ev if e["type"] in ("rejoin_refused", "rejoin_failed")]
    # their removal's stops went out while the radios were silent: unconfirmed, said so; the end's confirmed
    unconfirmed = [(e["vehicle"], e["t_s"] < 10.0) for e in ev if e["type"] == "stop_unconfirmed"]
    assert sorted(unconfirmed) == [("f1", True), ("f2", True)], unconfirmed
    assert all(summary["stops"][n]["confirmed"] >= 1 for n in ("leader", "f1", "f2")), summary["stops"]
    for name in ("f1", "f2"):  # back in formation by the end (10 s after the rejoin)
        f = summary["formation"][name]
        assert f["max_error_m_last_window"] < 0.1, (name, f)
    rep = replay(tmp_path, rate=None)
    assert rep["identical"] and rep["first_differences"] == [], rep


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.parametrize("mode", ["udpin", "tcp"])
def test_two_robots_behind_one_mavlink_endpoint_and_one_of_them_rejoins(mode: str, tmp_path: Path) -> None:
    """f1 and f2 behind one MAVLink endpoint (``udpin``: one UDP port, the fleet answering from one
    address as mavlink-router does; ``tcp``: one connection to a bridge): f1's radio is cut for 6 s
    and it is removed while f2 drives on over the same endpoint; the operator takes f1 back with
    ``ctl rejoin`` (re-armed over MAVLink: COMMAND_LONG and its COMMAND_ACK through the endpoint)."""
    import socket

    from ground_station.replay import replay

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM if mode == "tcp" else socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    overrides = [
        f"vehicles[1].transport=mavlink+{mode}://127.0.0.1:{port}?sysid=2",
        f"vehicles[2].transport=mavlink+{mode}://127.0.0.1:{port}?sysid=3",
        "realtime.fleet_groups=[[f1, f2]]",
        "duration_s=24",
        "simulation.faults=[]",
        "outputs.figures=false",
        "simulation.link_outages=[{vehicle: f1, start_s: 4.0, end_s: 10.0}]",
    ]
    summary, answers = _run_and_rejoin(overrides, tmp_path, ("f1",))
    assert all('"ok": true' in a for a in answers) and answers, answers
    ev = summary["events"]
    removed = {n: c for e in ev if e.get("decision") == "reassign" for n, c in e["removed"].items()}
    assert removed == {"f1": "link_loss"}  # f2, on the same endpoint, was never lost
    assert not [e for e in ev if e.get("vehicle") == "f2" and e["type"] in ("link_lost", "vehicle_lost")]
    (asked,) = [e["t_s"] for e in ev if e["type"] == "rejoin_requested"]
    (back,) = [e for e in ev if e.get("decision") == "rejoin"]
    assert back["vehicle"] == "f1" and 0 < back["t_s"] - asked < 0.5, (back, asked)
    assert summary["vehicles"]["f1"]["status"] == summary["vehicles"]["f2"]["status"] == "active"
    for name in ("f1", "f2"):
        link = summary["links"][name]
        assert link["decode_errors"] == 0 and link["received"] > 50 and link["sent"] > 400, (name, link)
        assert link["shared"] == {"endpoint": f"{mode}:127.0.0.1:{port}", "sysids": [2, 3],
                                  "foreign_packets": {}, "malformed": 0, "overflow": 0}, (name, link)  # fmt: skip
        f = summary["formation"][name]  # both in their slots at the end (f2 came back from 90° to 240°)
        assert abs(f["final_distance_m"] - 0.75) < 0.02 and abs(f["final_angle_deg"] - f["slot"]["angle_deg"]) < 3, f
        assert summary["stops"][name]["confirmed"] >= 1, summary["stops"]
    assert summary["formation"]["f1"]["max_error_m_last_window"] < 0.1, summary["formation"]
    slow = summary["loop"]["slowest_ticks"]  # with what the kernel counted for the loop thread in each
    assert len(slow) == 10 and all(t["sys_ms"] >= 0 and t["minor_faults"] >= 0 and t["preempted"] >= 0 for t in slow)
    assert all(0 <= t["gc_ms"] <= t["ms"] for t in slow)  # the collector's share of each, never more than it
    assert all(0 < t["to_commands_ms"] <= t["ms"] for t in slow)  # up to the last command, then the rest
    rep = replay(tmp_path, rate=None)
    assert rep["identical"] and rep["first_differences"] == [], rep


def test_a_link_that_cannot_open_refuses_the_run_with_a_message_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The lab (no spawned fleet) with f1's socketcand daemon not there: the run is refused before the
    loop (exit 2), saying which link and why; the other links get their stops, and the run's record
    stays (events, summary)."""
    import json

    rc = main(["run", str(EXP / "paper_case1_hil.yaml"), "--out", str(tmp_path), "-q", "--yes",
               "--set", "realtime.spawn_fleet=false", "--set", "outputs.figures=false",
               "--set", "vehicles.f1.transport=can+socketcand://127.0.0.1:1?channel=vcan0"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "error: can[f1]: cannot open can+socketcand://127.0.0.1:1" in err and "nothing was moved" in err
    assert "Traceback" not in err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [e["type"] for e in summary["events"] if e["type"] in ("start", "error")] == ["error"]  # no loop


def test_a_second_ground_station_for_the_same_vehicles_is_refused_before_its_fleet_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The vehicles' identities are locked first thing: held by another ground station (here a lock on
    the leader's rigid body), the run is refused with exit 2 before any fleet process or link starts
    (a second testbed's fleet used to join the first run's links and feed it its vehicles' poses)."""
    from ground_station.preflight import IdLocks

    other = IdLocks()
    assert other.acquire("rigid-body:1") is None
    try:
        rc = main(["run", str(EXP / "paper_case1_hil.yaml"), "--out", str(tmp_path), "-q", "--yes",
                   "--set", "outputs.figures=false"])  # fmt: skip
    finally:
        other.release()
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "another ground station drives these vehicles: leader: rigid-body:1 held by" in err
    assert not list(tmp_path.glob("fleet-*.log"))  # no fleet process was started


def test_an_estop_while_the_run_waits_for_t0_stops_it_before_the_loop(tmp_path: Path) -> None:
    """The control channel is open from arming on; an e-stop sent while the run waits for t = 0 (a
    spawned fleet's start delay) is taken at once: nothing flies (it was taken only at the first tick,
    seconds later, and dropped once older than the channel's 5 s limit)."""
    import subprocess
    import sys
    import threading
    import time

    from ground_station.runner import ExperimentRunner

    overrides = ["duration_s=10", "outputs.figures=false", "realtime.start_delay_s=12"]
    cfg = load_config(EXP / "paper_case1_hil.yaml", overrides)
    runner = ExperimentRunner(cfg, tmp_path, config_path=EXP / "paper_case1_hil.yaml", overrides=overrides)
    answer: list[str] = []
    sent_at: list[float] = []

    def operator() -> None:
        deadline = time.monotonic() + 30.0
        while not (tmp_path / "control.json").exists():  # the channel opens once every vehicle is armed
            if time.monotonic() > deadline:
                return
            time.sleep(0.05)
        sent_at.append(runner.clock.now())
        answer.append(subprocess.run([sys.executable, "-m", "ground_station.cli", "ctl", "estop", "--run",
                                      str(tmp_path)], capture_output=True, text=True).stdout)  # fmt: skip

    th = threading.Thread(target=operator)
    th.start()
    summary = runner.run()
    th.join()
    assert answer and '"ok": true' in answer[0], answer
    assert sent_at[0] < -1.0  # sent well before t = 0
    (ev,) = [e for e in summary["events"] if e["type"] == "operator_command"]
    assert ev["cmd"] == "estop" and ev["t_s"] < 0.0  # taken before t = 0
    assert summary["loop"]["ticks"] == 0  # not one tick ran: nothing was commanded to move
    assert set(runner.stop_sent.values()) == {"estop"}
