"""Several vehicles behind one MAVLink endpoint (``drivers.mavlink_endpoint``): a fleet behind
mavlink-router on one UDP port, one TCP connection, one radio. On 127.0.0.1 only."""

from __future__ import annotations

import itertools
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from linkkit import wait_until

from drivers.base import DriverContext, DriverError
from drivers.codec import CodecContext
from drivers.mavlink import MavlinkTransport
from drivers.mavlink_codec import MavlinkCodec
from drivers.mavlink_endpoint import split_packets
from drivers.registry import make_transport
from ground_station.clock import SimClock
from ground_station.linkcheck import LinkWatch, verdict
from ground_station.messages import FaultReport, Heartbeat, StopCommand, WheelSpeedCommand
from sim_backends.natnet_server import free_port
from sim_backends.vehicle_links import MavlinkVehiclePort, make_vehicle_port


def codec(name: str, sysid: int, index: int) -> MavlinkCodec:
    return MavlinkCodec(CodecContext(name, "ugv", index), sysid=sysid)


class RawVehicle:
    """A vehicle with a socket of its own (as each SITL, or each vehicle behind its own router port)."""

    def __init__(self, name: str, sysid: int, index: int, gs_port: int) -> None:
        self.codec = codec(name, sysid, index)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.connect(("127.0.0.1", gs_port))
        self.sock.setblocking(False)
        self.got: list[Any] = []
        self.heartbeats = 0

    def send(self, msg: Any) -> None:
        self.sock.send(self.codec.encode_report(msg))

    def receive(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            down = self.codec.decode_downlink(data)
            assert not down.errors, down.errors  # nothing meant for the other vehicle reaches us
            self.got += down.commands
            self.heartbeats += down.gcs_heartbeats

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[tuple[SimClock, list[MavlinkTransport], list[RawVehicle], int]]:
    clock = SimClock(0.001)
    port = free_port()
    links: list[MavlinkTransport] = []
    vehicles: list[RawVehicle] = []
    try:
        for i, name in enumerate(("f1", "f2")):
            ctx = DriverContext(clock=clock, run_dir=tmp_path, codec=CodecContext(name, "ugv", i))
            tr = make_transport(f"mavlink+udpin://127.0.0.1:{port}?sysid={i + 1}", name, ctx)
            assert isinstance(tr, MavlinkTransport)
            tr.open()
            links.append(tr)
            vehicles.append(RawVehicle(name, i + 1, i, port))
        yield clock, links, vehicles, port
    finally:
        for v in vehicles:
            v.close()
        for tr in links:
            tr.close()


def test_split_packets_cuts_a_datagram_at_each_header_and_counts_the_rest() -> None:
    a = codec("f1", 1, 0).encode_report(Heartbeat("f1", 0.0, 1))
    b = codec("f2", 2, 1).encode_report(FaultReport("f2", 0.5, (0.0, 0.4), 3))
    packets, rest = split_packets(a + b + b"\xfd\x09\x00trunc")
    assert [s for s, _ in packets] == [1] + [2] * (len(packets) - 1) and b"".join(p for _, p in packets) == a + b
    assert rest == len(b"\xfd\x09\x00trunc")
    assert split_packets(b"") == ([], 0) and split_packets(b"not mavlink")[1] == 11


def test_one_udp_port_for_two_vehicles_each_gets_its_own(fleet: Any) -> None:
    clock, (l1, l2), (v1, v2), _ = fleet
    got: dict[str, list[Any]] = {"f1": [], "f2": []}

    def pump() -> None:
        got["f1"] += l1.poll()
        got["f2"] += l2.poll()
        v1.receive()
        v2.receive()

    v1.send(FaultReport("f1", 0.1, (0.0, 0.9), 1))
    v2.send(FaultReport("f2", 0.1, (0.3, 0.0), 1))
    assert wait_until(lambda: len(got["f1"]) >= 1 and len(got["f2"]) >= 1, each=pump)
    assert all(m.vehicle == "f1" for m in got["f1"]) and all(m.vehicle == "f2" for m in got["f2"])
    f1 = [m for m in got["f1"] if isinstance(m, FaultReport)]
    f2 = [m for m in got["f2"] if isinstance(m, FaultReport)]
    assert f1[0].gamma == pytest.approx((0.0, 0.9), abs=1e-6) and f2[0].gamma == pytest.approx((0.3, 0.0), abs=1e-6)
    # each answered at the address its own packets came from
    l1.send(WheelSpeedCommand("f1", 0.2, 1.0, -1.0, 1))
    l2.send(StopCommand("f2", 0.2, "fault"))
    assert wait_until(lambda: v1.got and v2.got, each=pump)
    assert [type(c) for c in v1.got] == [WheelSpeedCommand] and [type(c) for c in v2.got] == [StopCommand]
    assert l1.stats.decode_errors == l2.stats.decode_errors == 0
    assert l1.shared_link() == {"endpoint": f"udpin:127.0.0.1:{fleet[3]}", "sysids": [1, 2],
                                "foreign_packets": {}, "malformed": 0, "overflow": 0}  # fmt: skip
    # one ground-station heartbeat a period to each vehicle's address (a heartbeat names no vehicle;
    # behind one router's address it would go once: the contract tests' shared links)
    h1, h2 = v1.heartbeats, v2.heartbeats
    for _ in range(3):
        clock.advance(1000)
        pump()
    pump()
    assert wait_until(lambda: v1.heartbeats - h1 >= 3 and v2.heartbeats - h2 >= 3, each=pump)
    assert v1.heartbeats - h1 == 3 and v2.heartbeats - h2 == 3


def test_a_stranger_and_junk_on_a_shared_port_are_counted_and_named_by_probe(fleet: Any) -> None:
    clock, (l1, l2), (v1, _), port = fleet
    stranger = RawVehicle("x", 7, 6, port)
    try:
        for seq in range(4):
            stranger.send(Heartbeat("x", 0.0, seq))
        stranger.sock.send(b"\xfd\x30\x00cut short")
        stranger.sock.send(b"no mavlink here")
        v1.send(Heartbeat("f1", 0.0, 1))
        got: list[Any] = []
        assert wait_until(lambda: got and sum(l1.endpoint.foreign.values()) >= 4, each=lambda: got.extend(l1.poll()))
        l2.poll()
        assert wait_until(lambda: l1.endpoint.malformed >= 2, each=l1.poll)
        assert [m.vehicle for m in got] == ["f1"]  # the stranger's heartbeats reach no vehicle
        assert l1.endpoint.foreign == {7: 4} and l1.endpoint.malformed == 2
        assert l2.stats.decode_errors == 0 and not l2.poll()
        watch = LinkWatch()
        ok, detail = verdict(l2, watch, 1.0, clock.now())  # f2 silent: say what the endpoint heard instead
        assert not ok
        assert "sysids 7 (4 packets) heard on udpin:127.0.0.1:" in detail and "check the URL's sysid=" in detail
        assert "2 malformed datagrams or noise runs" in detail
    finally:
        stranger.close()


def test_vehicles_that_disagree_on_the_endpoint_are_refused_and_the_last_one_closes_it(tmp_path: Path) -> None:
    clock = SimClock(0.001)
    port = free_port()

    def link(name: str, i: int, extra: str = "") -> Any:
        ctx = DriverContext(clock=clock, run_dir=tmp_path, codec=CodecContext(name, "ugv", i))
        return make_transport(f"mavlink+udpin://127.0.0.1:{port}?sysid={i + 1}{extra}", name, ctx)

    a, b = link("f1", 0), link("f2", 1)
    a.open()
    try:
        differs = r"f3: shares udpin:127.0.0.1:\d+ with sysids \(1,\) but differs in dialect"
        with pytest.raises(DriverError, match=differs):
            link("f3", 2, "&dialect=ardupilotmega").open()
        with pytest.raises(DriverError, match="sysid 1 is already a vehicle on"):
            link("f1bis", 0).open()
        b.open()
        assert a.endpoint is b.endpoint and a.endpoint.members == (1, 2)
        a.close()
        assert b.endpoint is not None and b.endpoint.members == (2,)
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with pytest.raises(OSError):
            probe.bind(("127.0.0.1", port))  # still open for f2
        probe.close()
    finally:
        a.close()
        b.close()
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", port))  # the last user closed it
    free.close()


@pytest.mark.parametrize("mode", ["udpout", "tcp", "serial"])
def test_simulated_vehicles_behind_one_endpoint_share_their_end_too(mode: str, tmp_path: Path) -> None:
    """The simulated fleet's end of a shared endpoint (as a router's): one socket, pseudo-terminal or
    TCP server; each vehicle takes what names it, and what names the other is no error."""
    clock = SimClock(0.001)
    if mode == "serial":
        base = f"mavlink+serial://{tmp_path / 'radio'}?baud=115200&"
    else:
        kind = socket.SOCK_STREAM if mode == "tcp" else socket.SOCK_DGRAM
        base = f"mavlink+{mode}://127.0.0.1:{free_port(kind)}?"
    names = ("f1", "f2")
    vehicles: list[MavlinkVehiclePort] = []
    links: list[Any] = []
    try:
        for i, n in enumerate(names):
            port = make_vehicle_port(f"{base}sysid={i + 1}", n, "ugv", i, clock=clock)
            assert isinstance(port, MavlinkVehiclePort)
            vehicles.append(port)
        assert vehicles[0].endpoint is vehicles[1].endpoint
        for i, n in enumerate(names):
            ctx = DriverContext(clock=clock, run_dir=tmp_path, codec=CodecContext(n, "ugv", i))
            links.append(make_transport(f"{base}sysid={i + 1}", n, ctx))
            links[-1].open()
        got: dict[str, list[Any]] = {n: [] for n in names}
        ups: dict[str, list[Any]] = {n: [] for n in names}

        def pump() -> None:
            for n, v, tr in zip(names, vehicles, links, strict=True):
                v.send(Heartbeat(n, clock.now(), 1))
                got[n] += v.receive()
                ups[n] += tr.poll()

        assert wait_until(lambda: all(ups.values()), each=pump)
        links[0].send(WheelSpeedCommand("f1", 0.1, 2.0, 2.0, 1))
        links[1].send(StopCommand("f2", 0.1, "hold"))
        assert wait_until(lambda: all(got.values()), each=pump)
        assert [type(c) for c in got["f1"]] == [WheelSpeedCommand] and [type(c) for c in got["f2"]] == [StopCommand]
        assert all(m.vehicle == n for n in names for m in ups[n])
        assert all(v.stats.decode_errors == 0 for v in vehicles)
        assert all(tr.stats.decode_errors == 0 for tr in links)
    finally:
        for tr in links:
            tr.close()
        for v in vehicles:
            v.close()


def test_a_member_that_stops_taking_never_makes_the_endpoint_grow(fleet: Any) -> None:
    from drivers import mavlink_endpoint

    _, (l1, l2), (v1, v2), _ = fleet
    n = mavlink_endpoint.MAX_INBOX + 300
    got: list[Any] = []
    for batch in range(0, n, 50):  # in batches the socket buffer holds; f1 polls between them, f2 never
        for _ in range(batch, min(n, batch + 50)):
            v2.send(Heartbeat("f2", 0.0, 0))
        v1.send(Heartbeat("f1", 0.0, 0))  # after f2's: once f1 has it, f2's batch was read too
        k = len(got)
        assert wait_until(lambda: len(got) > k, each=lambda: got.extend(l1.poll()))  # noqa: B023
    assert l1.endpoint.overflow == n - mavlink_endpoint.MAX_INBOX
    seqs = [m.seq for m in l2.poll() if isinstance(m, Heartbeat)]  # MAVLink's packet sequence, mod 256
    assert len(seqs) == mavlink_endpoint.MAX_INBOX and seqs[-1] == (n - 1) % 256  # the newest kept, in order
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))


def test_a_shared_tcp_connection_lost_and_back_is_each_vehicles_event(tmp_path: Path) -> None:
    """One TCP connection carries f1 and f2: when it breaks both are lost at once (``link_lost``), the
    link reconnects by itself, both say ``link_reconnected``, and traffic flows again to each."""
    clock = SimClock(0.001)
    url = f"mavlink+tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}?reconnect_s=0.05&"
    events: list[tuple[str, str]] = []
    vehicles = [make_vehicle_port(f"{url}sysid={i + 1}", n, "ugv", i, clock=clock) for i, n in enumerate(("f1", "f2"))]
    links: list[Any] = []
    try:
        for i, n in enumerate(("f1", "f2")):
            ctx = DriverContext(clock=clock, run_dir=tmp_path, codec=CodecContext(n, "ugv", i),
                                events=lambda t, typ, v, **kw: events.append((typ, v)))  # fmt: skip
            links.append(make_transport(f"{url}sysid={i + 1}", n, ctx))
            links[-1].open()
        ups: dict[str, list[Any]] = {"f1": [], "f2": []}

        def pump() -> None:
            for n, v, tr in zip(("f1", "f2"), vehicles, links, strict=True):
                v.send(Heartbeat(n, clock.now(), 1))
                v.receive()
                ups[n] += tr.poll()

        assert wait_until(lambda: ups["f1"] and ups["f2"], each=pump)
        ep: Any = vehicles[0]
        ep.endpoint.link._lost("test: the bridge dropped the connection")
        assert wait_until(lambda: sum(t == "link_lost" for t, _ in events) == 2, each=pump)
        assert wait_until(lambda: sum(t == "link_reconnected" for t, _ in events) == 2, each=pump)
        assert sorted(events) == [("link_lost", "f1"), ("link_lost", "f2"),
                                  ("link_reconnected", "f1"), ("link_reconnected", "f2")]  # fmt: skip
        assert all(tr.stats.disconnects == 1 and tr.stats.reconnects == 1 for tr in links)
        ups = {"f1": [], "f2": []}
        assert wait_until(lambda: ups["f1"] and ups["f2"], each=pump)
        assert all(m.vehicle == n for n in ("f1", "f2") for m in ups[n])
    finally:
        for tr in links:
            tr.close()
        for v in vehicles:
            v.close()
