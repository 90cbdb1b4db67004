"""One contract, every transport: loopback × {wire, mavlink, can}, MAVLink over UDP (udpout, udpin,
signed), TCP (both ways), a serial line and one endpoint shared by two vehicles (UDP, TCP, serial),
CAN (socketcand through the user-space broker, python-can virtual) and Zenoh peer ↔ peer, all on
127.0.0.1."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from linkkit import (
    NETWORK,
    TRANSPORTS,
    VEHICLE,
    Link,
    open_link,
    same_command,
    same_report,
    sample_commands,
    sample_reports,
    wait_until,
)

from drivers.base import DriverError
from ground_station.messages import Heartbeat, StopCommand, WheelSpeedCommand
from sim_backends.socketcand_broker import SocketcandBroker

PARAMS = [
    pytest.param((name, kind), id=f"{name}-{kind}", marks=[pytest.mark.network] if name in NETWORK else [])
    for name in TRANSPORTS
    for kind in ("uav", "ugv")
]


@pytest.fixture(params=PARAMS)
def link(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Link]:
    name, kind = request.param
    broker = request.getfixturevalue("broker") if name == "can-socketcand" else None
    with open_link(name, kind, tmp_path, broker) as lk:
        yield lk
        if lk.neighbour is not None:  # the other vehicle's traffic ran through the same endpoint all along
            assert lk.neighbour.got_reports and lk.neighbour.got_commands, f"{name}: the neighbour heard nothing"


def test_every_command_round_trips_in_order(link: Link) -> None:
    sent = sample_commands(link.kind)
    for cmd in sent:
        link.ground.send(cmd)
    got = link.wait_commands(len(sent))
    assert len(got) == len(sent)
    for s, g in zip(sent, got, strict=True):
        assert same_command(s, g), f"{link.name}: sent {s}, got {g}"
    assert link.ground.stats.sent >= len(sent)
    assert link.vehicle.stats.decode_errors == 0


def test_every_report_round_trips_in_order(link: Link) -> None:
    sent = sample_reports(link.kind)
    for msg in sent:
        link.vehicle.send(msg)
    got = link.wait_reports(len(sent))
    assert len(got) == len(sent)
    for s, g in zip(sent, got, strict=True):
        assert same_report(s, g), f"{link.name}: sent {s}, got {g}"
    assert link.ground.stats.decode_errors == 0


def test_a_burst_keeps_its_order(link: Link) -> None:
    if link.kind == "uav":
        pytest.skip("one kind is enough for ordering")
    sent = [WheelSpeedCommand(VEHICLE, 0.0, 0.01 * i, -0.01 * i, i) for i in range(200)]
    for cmd in sent:
        link.ground.send(cmd)
    got = link.wait_commands(len(sent))
    assert [round(c.right_radps, 3) for c in got if isinstance(c, WheelSpeedCommand)] == [
        round(c.right_radps, 3) for c in sent
    ]


def test_malformed_and_foreign_input_is_counted_not_raised(link: Link) -> None:
    g0 = link.errors_up + link.ignored_up
    v0 = link.vehicle.stats.decode_errors + link.ignored_down
    n_up = link.inject_uplink()
    n_down = link.inject_downlink()
    # the link still works afterwards, and what was injected is accounted for
    link.vehicle.send(Heartbeat(VEHICLE, 0.0, 99))
    link.ground.send(StopCommand(VEHICLE, 0.0, "estop"))
    assert any(isinstance(r, Heartbeat) for r in link.wait_reports(1))
    cmds = link.wait_commands(1)
    assert [c.reason for c in cmds if isinstance(c, StopCommand)] == ["estop"]
    link.settle(0.05)
    assert link.errors_up + link.ignored_up - g0 >= n_up
    assert link.vehicle.stats.decode_errors + link.ignored_down - v0 >= n_down
    assert link.errors_up > 0 and link.vehicle.stats.decode_errors > 0
    assert not link.got_commands and not link.got_reports  # nothing forged got through


def test_close_is_clean_and_final(link: Link) -> None:
    link.close()
    link.close()  # idempotent
    assert not link.ground.is_open
    with pytest.raises(DriverError):
        link.ground.send(StopCommand(VEHICLE, 0.0))
    with pytest.raises(DriverError):
        link.ground.poll()
    with pytest.raises(DriverError):
        link.ground.open()


def test_heartbeat_loss_is_detected_and_recovery_reported(link: Link) -> None:
    tr = link.ground
    if not hasattr(tr, "link_alive"):
        pytest.skip("loopback has no liveness (the lockstep runner owns it)")
    clock = link.clock
    link.vehicle.send(Heartbeat(VEHICLE, clock.now(), 1))
    link.wait_reports(1)
    assert tr.link_alive(clock.now())
    clock.advance(2500)  # 2.5 s: under the 3 × 1 s limit
    link.pump()
    assert tr.link_alive(clock.now()) and not tr.lost  # type: ignore[attr-defined]
    clock.advance(1000)  # 3.5 s without a heartbeat
    link.pump()
    assert not tr.link_alive(clock.now())
    assert tr.lost  # type: ignore[attr-defined]
    assert tr.liveness.lost_count == 1  # type: ignore[attr-defined]
    link.vehicle.send(Heartbeat(VEHICLE, clock.now(), 2))
    link.wait_reports(1)
    assert tr.link_alive(clock.now()) and not tr.lost  # type: ignore[attr-defined]
    assert tr.liveness.recovered_count == 1  # type: ignore[attr-defined]


def test_ground_station_heartbeats_reach_the_vehicle_at_1_hz(link: Link) -> None:
    vehicle: Any = link.vehicle
    if not hasattr(vehicle, "gs_liveness"):
        pytest.skip("this transport signals the ground station's presence otherwise")
    clock = link.clock
    link.settle(0.02)
    n0 = vehicle.gcs_heartbeats
    for _ in range(3):
        clock.advance(1000)
        for _ in range(5):  # polling often within one period must not send more heartbeats
            link.pump()
        assert wait_until(lambda: vehicle.gs_liveness.last_heartbeat_s >= clock.now(), each=link.pump)
    link.settle(0.02)
    assert vehicle.gcs_heartbeats - n0 == 3
    assert vehicle.gs_alive(clock.now())
    clock.advance(3500)
    vehicle.receive()
    assert not vehicle.gs_alive(clock.now())


def test_a_restarted_bus_daemon_is_reported_down_then_up_and_traffic_resumes(link: Link) -> None:
    """The daemon between the two ends (socketcand: the broker) restarts on the same port: both ends
    report the connection lost at once, never block meanwhile, reconnect by themselves, and traffic
    flows again both ways."""
    if link.broker is None:
        pytest.skip("no daemon between the two ends (connectionless, or a kernel/in-process bus)")
    tr: Any = link.ground
    vehicle: Any = link.vehicle
    clock = link.clock
    vehicle.send(Heartbeat(VEHICLE, clock.now(), 1))
    link.wait_reports(1)
    assert tr.link_alive(clock.now()) and tr.stats.connected and vehicle.stats.connected
    port = link.broker.port
    link.broker.stop()
    # lost: seen by the next calls, both ends, without waiting
    assert wait_until(lambda: not tr.stats.connected and not vehicle.stats.connected, each=link.pump)
    assert not tr.link_alive(clock.now()) and tr.lost and tr.liveness.lost_count == 1
    assert tr.stats.disconnects == 1 and vehicle.stats.disconnects == 1
    assert not vehicle.gs_alive(clock.now())
    took_s = []
    dropped0 = tr.stats.dropped
    for i in range(50):  # a second of 50 Hz ticks while the daemon is away: nothing waits
        t0 = time.perf_counter()
        tr.send(WheelSpeedCommand(VEHICLE, clock.now(), 1.0, 1.0, i))
        tr.poll()
        vehicle.send(Heartbeat(VEHICLE, clock.now(), 2))
        vehicle.receive()
        took_s.append(time.perf_counter() - t0)
        time.sleep(0.02)
    # A call that waits (a connect attempt, a blocking send, a handshake) would do so every tick, for
    # tens of ms to seconds; a loaded 2-core machine preempts a single tick by a few ms now and then.
    took_s.sort()
    assert took_s[25] < 0.005, f"a send/poll took {took_s[25] * 1e3:.1f} ms (median) while the daemon was down"
    assert took_s[-1] < 0.05, f"a send/poll took {took_s[-1] * 1e3:.1f} ms while the daemon was down"
    assert tr.stats.dropped - dropped0 >= 50  # counted, not queued
    assert not tr.stats.connected
    with SocketcandBroker("127.0.0.1", port) as restarted:
        link.broker = restarted
        assert wait_until(lambda: tr.stats.connected and vehicle.stats.connected, timeout=5.0, each=link.pump)
        assert tr.stats.reconnects == 1 and vehicle.stats.reconnects == 1
        link.settle(0.15)  # the broker holds a new client's frames for 100 ms after its handshake
        link.got_commands.clear()
        link.got_reports.clear()
        # frames flow again, both ways; the link is alive with the vehicle's next heartbeat
        vehicle.send(Heartbeat(VEHICLE, clock.now(), 3))
        assert any(isinstance(r, Heartbeat) for r in link.wait_reports(1))
        assert tr.link_alive(clock.now()) and not tr.lost and tr.liveness.recovered_count == 1
        tr.send(WheelSpeedCommand(VEHICLE, clock.now(), 2.5, -2.5, 99))
        (cmd,) = link.wait_commands(1)
        assert isinstance(cmd, WheelSpeedCommand) and cmd.right_radps == pytest.approx(2.5)
        assert wait_until(lambda: vehicle.gs_alive(clock.now()), each=link.pump)
        link.close()
