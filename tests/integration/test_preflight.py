"""Preflight refusals: each no-go names its reason, and nothing moves."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from ground_station.config import ConfigError, load_config
from ground_station.preflight import IdLocks, static_checks
from ground_station.runner import ExperimentRunner, PreflightRefused

HIL = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_case1_hil.yaml"
BASE = ["duration_s=5", "outputs.figures=false", "realtime.preflight.enabled=true", "simulation.faults=[]"]


def refused(tmp_path: Path, gs_overrides: list[str], fleet_overrides: list[str] | None = None,
            during: object = None) -> str:  # fmt: skip
    cfg = load_config(HIL, [*BASE, *gs_overrides])
    runner = ExperimentRunner(
        cfg,
        tmp_path,
        config_path=HIL,
        overrides=[*BASE, *(gs_overrides if fleet_overrides is None else fleet_overrides)],
    )
    if callable(during):
        threading.Thread(target=during, args=(runner,), daemon=True).start()
    with pytest.raises(PreflightRefused) as ei:
        runner.run()
    # nothing moved: no command but the stops of the exit path was sent (one, and its repeats)
    assert runner.stop_repeat_ticks == 13
    for name, tr in runner.transports.items():
        assert tr.stats.sent <= 1 + runner.stop_repeat_ticks, (name, tr.stats.sent)
    with open(tmp_path / "log.mcap", "rb") as fh:
        topics = [channel.topic for _, channel, _ in make_reader(fh).iter_messages()]
    assert not [t for t in topics if t.startswith("/command/")]  # not one setpoint
    assert {t for t in topics if t.startswith("/stop/")} <= {f"/stop/{name}" for name in runner.transports}
    assert (tmp_path / "preflight.txt").read_text().rstrip().endswith("PREFLIGHT: NO-GO")
    return str(ei.value)


@pytest.mark.slow
@pytest.mark.network
def test_missing_rigid_body_is_a_no_go(tmp_path: Path) -> None:
    text = refused(tmp_path, ["vehicles.f1.rigid_body_id=9"], fleet_overrides=[])
    assert "mocap   f1       NO-GO  rigid body 9 not seen" in text


@pytest.mark.slow
@pytest.mark.network
def test_dead_link_is_a_no_go(tmp_path: Path) -> None:
    dead = "vehicles.f2.transport=zenoh://127.0.0.1:7671?mode=peer&prefix=ftcc&listen=tcp/127.0.0.1:7671"
    text = refused(tmp_path, [dead], fleet_overrides=[])
    assert "link    f2       NO-GO  zenoh: nothing heard" in text  # the header widens the subject column


@pytest.mark.slow
@pytest.mark.network
def test_stale_mocap_stream_is_a_no_go(tmp_path: Path) -> None:
    def freeze_mocap(runner: ExperimentRunner) -> None:
        while runner.preflight_started is None or runner.mocap.stats.received < 40:
            time.sleep(0.005)  # the preflight window has begun and frames flow...
        time.sleep(0.3)
        # ...now they stop
        pid = runner.fleet["main"][0].pid
        os.kill(pid, signal.SIGSTOP)
        time.sleep(2.5)
        os.kill(pid, signal.SIGCONT)

    text = refused(tmp_path, [], during=freeze_mocap)
    assert "stale: last frame" in text


def test_duplicated_vehicle_id_is_a_no_go() -> None:
    cfg = load_config(HIL, ["vehicles.f1.transport=mavlink+udpout://127.0.0.1:14662?sysid=1"])
    checks = {(c.check, c.subject): c for c in static_checks(cfg, None)}
    assert not checks[("ids", "f1")].ok
    assert "mavlink-sysid:1 also used by leader" in checks[("ids", "f1")].detail
    # on the leader's own endpoint the config refuses it before any check
    with pytest.raises(ConfigError, match=r"sysid 1 is also leader's on udpout:127.0.0.1:14661"):
        load_config(HIL, ["vehicles.f1.transport=mavlink+udpout://127.0.0.1:14661?sysid=1"])


def test_serial_and_tcp_links_have_their_own_identities_and_a_line_row() -> None:
    sets = [
        "vehicles.leader.transport=mavlink+serial:///dev/ttyACM0?baud=921600&sysid=1",
        "vehicles.f1.transport=mavlink+serial:///dev/ttyUSB1?baud=57600&sysid=2",
        "vehicles.f2.transport=mavlink+tcp://10.0.0.5:5760?sysid=3",
    ]
    checks = {(c.check, c.subject): c for c in static_checks(load_config(HIL, sets), None)}
    assert all(checks[("ids", n)].ok for n in ("leader", "f1", "f2"))
    assert "serial:/dev/ttyACM0" in checks[("ids", "leader")].detail
    assert "tcp:10.0.0.5:5760" in checks[("ids", "f2")].detail
    # the share of each serial line the commands take (200 Hz PWM and 50 Hz poses; 50 Hz wheels)
    assert checks[("line", "leader")].ok and checks[("line", "leader")].detail == "serial at 921600 baud: 15% in use"
    assert checks[("line", "f1")].ok and checks[("line", "f1")].detail == "serial at 57600 baud: 48% in use"
    assert ("line", "f2") not in checks
    # two followers on one radio share its line: refused at 57600 baud (96 %), fine at 115200 (48 %)
    one_radio = "vehicles.f2.transport=mavlink+serial:///dev/ttyUSB1?baud=57600&sysid=3"
    with pytest.raises(ConfigError) as err:
        load_config(HIL, [*sets[:2], one_radio, "realtime.fleet_groups=[[f1, f2]]"])
    assert (
        "the serial line shared by f1, f2 is too slow: f1's commands at 50 Hz 48 % + f2's commands at 50 Hz 48 % "
        "need 96 % of it (at most 80 %)"
    ) in str(err.value)
    fast = [s.replace("57600", "115200") for s in [sets[1], one_radio]]
    same = load_config(HIL, [sets[0], *fast, "realtime.fleet_groups=[[f1, f2]]"])
    checks = {(c.check, c.subject): c for c in static_checks(same, None)}
    assert checks[("ids", "f1")].ok and checks[("ids", "f2")].ok
    for n in ("f1", "f2"):
        assert checks[("line", n)].ok
        assert checks[("line", n)].detail == "serial at 115200 baud: 48% in use (shared by f1, f2)"
    # their simulated ends are one pseudo-terminal: one fleet process
    with pytest.raises(ConfigError, match=r"share one end: put them in the same realtime.fleet_groups entry"):
        load_config(HIL, [sets[0], *fast])


def test_another_ground_station_on_the_same_ids_is_a_no_go(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import ground_station.preflight as pf

    monkeypatch.setattr(pf, "LOCK_DIR", tmp_path / "locks")
    cfg = load_config(HIL)
    first = IdLocks()
    try:
        assert all(c.ok for c in static_checks(cfg, first))
        second = static_checks(cfg, IdLocks())
        bad = [c for c in second if not c.ok]
        assert {c.subject for c in bad} == {"leader", "f1", "f2"}
        assert f"held by another ground station (pid {os.getpid()})" in bad[0].detail
    finally:
        first.release()
    assert all(c.ok for c in static_checks(cfg, IdLocks()))  # released: free again
