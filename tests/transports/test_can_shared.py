"""The ground station's CAN links to one socketcand daemon share one connection (drivers.can_bus.SharedSocketcand)."""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path
from typing import Any

import pytest
from linkkit import wait_until

from drivers import can_bus
from drivers.base import DriverContext
from drivers.can_link import CanTransport
from drivers.codec import CodecContext
from drivers.url import DriverUrl, DriverUrlError
from ground_station.clock import MonotonicClock
from ground_station.messages import FaultReport, WheelSpeedCommand
from sim_backends.socketcand_broker import SocketcandBroker
from sim_backends.vehicle_links import CanVehiclePort
from tools.bench.can_drain import _links, close_links  # three ground links and their vehicle ends on one bus

pytestmark = pytest.mark.network
NAMES = ("f1", "f2", "f3")


def _traffic(grounds: list[CanTransport], vehicles: list[CanVehiclePort], seq: int) -> None:
    """Every link sends its robot a command and gets that robot's fault report, and only its own."""
    for g in grounds:
        g.send(WheelSpeedCommand(g.vehicle, 0.0, float(seq), -1.0, seq))
    got: dict[str, list[Any]] = {n: [] for n in NAMES}

    def receive_all() -> None:
        for v in vehicles:
            got[v.vehicle].extend(v.receive())

    assert wait_until(lambda: all(got.values()), each=receive_all)
    for v in vehicles:
        assert [c.right_radps for c in got[v.vehicle] if isinstance(c, WheelSpeedCommand)] == [float(seq)]
        v.send(FaultReport(v.vehicle, 0.0, (0.25, 0.5), seq))
    reports: dict[str, list[Any]] = {n: [] for n in NAMES}

    def poll_all() -> None:
        for g in grounds:
            reports[g.vehicle].extend(r for r in g.poll() if isinstance(r, FaultReport))

    assert wait_until(lambda: all(reports.values()), each=poll_all)
    time.sleep(0.02)
    poll_all()
    for name in NAMES:
        assert [(r.vehicle, r.seq) for r in reports[name]] == [(name, seq)], reports


def test_three_links_share_one_connection_and_each_gets_only_its_own_frames(tmp_path: Path) -> None:
    with SocketcandBroker(port=0) as broker:
        grounds, vehicles = _links(broker.port, tmp_path, share=True)
        try:
            # one connection for the three ground links, one per vehicle end
            assert wait_until(lambda: len(broker._clients) == 1 + len(NAMES))
            members = [g.port._bus for g in grounds]
            assert all(isinstance(m, can_bus.SocketcandMember) for m in members)
            assert len({id(m._conn) for m in members if isinstance(m, can_bus.SocketcandMember)}) == 1
            _traffic(grounds, vehicles, 1)
            _traffic(grounds, vehicles, 2)
            # each link ignored the others' reports (the connection read them once, for all three)
            assert all(g.ignored >= 2 * (len(NAMES) - 1) for g in grounds), [g.ignored for g in grounds]
            assert all(g.stats.decode_errors == 0 for g in grounds)
            # a member is a python-can bus too: recv() gives its own frames only
            vehicles[1].send(FaultReport("f2", 0.0, (0.5, 0.5), 9))
            member = members[1]
            assert isinstance(member, can_bus.SocketcandMember)
            got: list[Any] = []

            def recv_one() -> None:
                msg = member.recv(timeout=0.0)
                if msg is not None:
                    got.append(msg)

            assert wait_until(lambda: got, each=recv_one)
            assert got[0].arbitration_id in grounds[1].codec.uplink_ids and got[0].is_rx
        finally:
            close_links(grounds, vehicles)
        # the last link closed the shared connection
        assert wait_until(lambda: len(broker._clients) == 0)
        assert ("127.0.0.1", broker.port, "vcan0") not in can_bus._SHARED


def test_share_false_gives_each_link_its_own_connection(tmp_path: Path) -> None:
    with SocketcandBroker(port=0) as broker:
        grounds, vehicles = _links(broker.port, tmp_path, share=False)
        try:
            assert wait_until(lambda: len(broker._clients) == 2 * len(NAMES))
            assert all(isinstance(g.port._bus, can_bus.SocketcandClient) for g in grounds)
            _traffic(grounds, vehicles, 1)
        finally:
            close_links(grounds, vehicles)
    with pytest.raises(DriverUrlError, match="share='maybe' is not true/false"):
        CanTransport(
            DriverUrl.parse("can+socketcand://127.0.0.1:1?share=maybe"),
            "f1",
            DriverContext(MonotonicClock(), codec=CodecContext("f1", "ugv", 0)),
        )


def test_a_restarted_daemon_is_rejoined_by_every_link_over_one_new_connection(tmp_path: Path) -> None:
    broker = SocketcandBroker(port=0).start()
    port = broker.port
    grounds, vehicles = _links(port, tmp_path, share=True)
    try:
        _traffic(grounds, vehicles, 1)
        broker.stop()

        def lost(g: CanTransport) -> bool:
            g.poll()
            return not g.stats.connected

        def back(g: CanTransport) -> bool:
            g.poll()
            return g.stats.reconnects == 1

        def vehicle_back(v: CanVehiclePort) -> bool:
            v.receive()
            return v.port.connected

        for g in grounds:  # each link sees the loss at its next call
            assert wait_until(partial(lost, g))
        assert all(g.stats.disconnects == 1 for g in grounds)
        broker = SocketcandBroker(port=port).start()
        for v in vehicles:  # the vehicle ends reconnect on their own; wait for them
            assert wait_until(partial(vehicle_back, v), timeout=5.0)
        for g in grounds:
            assert wait_until(partial(back, g), timeout=5.0)
        members = [g.port._bus for g in grounds]
        assert len({id(m._conn) for m in members if isinstance(m, can_bus.SocketcandMember)}) == 1
        assert wait_until(lambda: len(broker._clients) == 1 + len(NAMES))
        _traffic(grounds, vehicles, 2)
    finally:
        close_links(grounds, vehicles)
        broker.stop()


def test_held_writes_go_out_together_at_the_release(tmp_path: Path) -> None:
    with SocketcandBroker(port=0) as broker:
        grounds, vehicles = _links(broker.port, tmp_path, share=True)
        try:
            _traffic(grounds, vehicles, 1)  # every end connected and heard
            client = grounds[0].port._bus._conn.client  # type: ignore[union-attr]
            for g in grounds:  # as the runner holds a control tick's follower commands
                g.hold_writes()
            for g in grounds:
                g.send(WheelSpeedCommand(g.vehicle, 0.0, 7.0, -7.0, 7))
            assert client._tx.count(b"< send ") == len(NAMES)  # queued, not written
            time.sleep(0.05)
            assert all(v.receive() == [] for v in vehicles)  # nothing reached the daemon
            grounds[0].release_writes()
            grounds[1].release_writes()
            assert client._tx  # still held by the third link
            grounds[2].release_writes()
            assert not client._tx  # written in one go
            got: dict[str, list[Any]] = {n: [] for n in NAMES}

            def receive_all() -> None:
                for v in vehicles:
                    got[v.vehicle].extend(c for c in v.receive() if isinstance(c, WheelSpeedCommand))

            assert wait_until(lambda: all(got.values()), each=receive_all)
            assert all([c.seq for c in got[n]] == [7] for n in NAMES), got
            # an unmatched release changes nothing; a send after it is written at once
            grounds[0].release_writes()
            grounds[0].send(WheelSpeedCommand("f1", 0.0, 1.0, 1.0, 8))
            assert not client._tx
        finally:
            close_links(grounds, vehicles)
