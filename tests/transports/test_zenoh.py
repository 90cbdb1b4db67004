"""Zenoh specifics: liveliness, the shared session, poses, client mode through a router, the URL."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from linkkit import VEHICLE, build_link, free_port, wait_until

from drivers import zenoh_link
from drivers.base import DriverContext
from drivers.codec import CodecContext
from drivers.url import DriverUrl, DriverUrlError
from drivers.zenoh_link import ZenohOptions, ZenohTransport, decode_pose, encode_pose
from ground_station.clock import SimClock
from ground_station.messages import FaultReport, Heartbeat, RigidBodyPose, WheelSpeedCommand
from sim_backends.vehicle_links import ZenohVehiclePort, vehicle_zenoh_options

pytestmark = pytest.mark.network


def test_url_options_and_the_vehicle_mapping() -> None:
    u = DriverUrl.parse("zenoh://127.0.0.1:7447?mode=peer&prefix=lab/ftcc&listen=tcp/127.0.0.1:7447")
    o = ZenohOptions.from_url(u)
    assert (o.mode, o.prefix, o.listen, o.connect, o.multicast_scouting) == (
        "peer",
        "lab/ftcc",
        ("tcp/127.0.0.1:7447",),
        (),
        False,
    )
    assert json.loads(o.config().get_json("scouting/multicast/enabled")) is False
    v = vehicle_zenoh_options(u)
    assert (v.mode, v.connect, v.listen) == ("peer", ("tcp/127.0.0.1:7447",), ())
    c = vehicle_zenoh_options(DriverUrl.parse("zenoh://127.0.0.1:7447?mode=client"))
    assert (c.mode, c.connect, c.listen) == ("client", ("tcp/127.0.0.1:7447",), ())
    p = vehicle_zenoh_options(DriverUrl.parse("zenoh://h:1?connect=tcp/127.0.0.1:9,tcp/127.0.0.1:10"))
    assert (p.mode, p.listen) == ("peer", ("tcp/127.0.0.1:9", "tcp/127.0.0.1:10"))
    with pytest.raises(DriverUrlError):
        ZenohOptions.from_url(DriverUrl.parse("zenoh://127.0.0.1:1?mode=client&listen=tcp/127.0.0.1:2"))
    with pytest.raises(DriverUrlError):
        ZenohOptions.from_url(DriverUrl.parse("zenoh://127.0.0.1:1?prefix=a*b"))


def test_pose_payload_round_trips() -> None:
    pose = RigidBodyPose(4, (1.0, -2.0, 0.5), (0.0, 0.0, 0.0, 1.0), False)
    t, got = decode_pose(encode_pose(3.5, pose))
    assert t == 3.5 and got.pos_m == pose.pos_m and got.quat_xyzw == pose.quat_xyzw and not got.tracking_valid


def test_a_vanished_token_is_a_lost_vehicle_at_once(tmp_path: Path) -> None:
    lk = build_link("zenoh-peer", "ugv", tmp_path)
    try:
        lk.handshake()
        ground: Any = lk.ground
        assert wait_until(lambda: ground.present, each=ground.poll)
        assert ground.link_alive(lk.clock.now())
        lk.vehicle.close()  # the process "dies": its session and token go
        assert wait_until(lambda: ground.present is False, each=ground.poll)
        assert not ground.link_alive(lk.clock.now()) and ground.lost  # no need to wait 3 s
        # a new vehicle process comes back
        lk.vehicle = ZenohVehiclePort(DriverUrl.parse(lk.url), VEHICLE, "ugv", 0, lk.clock)
        assert wait_until(lambda: ground.present, each=ground.poll)
        assert ground.link_alive(lk.clock.now()) and not ground.lost
        assert ground.liveness.recovered_count == 1
    finally:
        lk.close()


def test_vehicle_sees_the_ground_station_token(tmp_path: Path) -> None:
    lk = build_link("zenoh-peer", "uav", tmp_path)
    try:
        lk.handshake()
        vehicle: Any = lk.vehicle
        assert wait_until(vehicle.gs_alive, each=vehicle.receive)
        lk.ground.close()
        assert wait_until(lambda: not vehicle.gs_alive(), each=vehicle.receive)
    finally:
        lk.close()


def test_one_session_per_process_is_shared_and_reference_counted(tmp_path: Path) -> None:
    port = free_port(socket.SOCK_STREAM)
    url = f"zenoh://127.0.0.1:{port}?listen=tcp/127.0.0.1:{port}"
    clock = SimClock(0.001)
    assert zenoh_link.open_session_count() == 0
    trs = [
        ZenohTransport(DriverUrl.parse(url), name, DriverContext(clock=clock, codec=CodecContext(name, "ugv", i)))
        for i, name in enumerate(("a", "b", "c"))
    ]
    vehicles: list[ZenohVehiclePort] = []
    try:
        for t in trs:
            t.open()
        assert zenoh_link.open_session_count() == 1
        vehicles = [ZenohVehiclePort(DriverUrl.parse(url), t.vehicle, "ugv", i, clock) for i, t in enumerate(trs)]
        assert zenoh_link.open_session_count() == 2  # the vehicles' end shares one session too
        trs[0].close()
        assert zenoh_link.open_session_count() == 2
        got: list[Any] = []

        def exchange() -> None:
            trs[2].send(WheelSpeedCommand("c", 0.0, 1.0, 2.0))
            got.extend(vehicles[2].receive())

        assert wait_until(lambda: got, each=exchange)
        assert got[0].vehicle == "c"
        for name in ("a", "b"):
            assert not [c for c in vehicles[("a", "b").index(name)].receive()]  # nothing crossed over
    finally:
        for v in vehicles:
            v.close()
        for t in trs:
            t.close()
    assert zenoh_link.open_session_count() == 0


def test_client_mode_through_a_router(tmp_path: Path) -> None:
    port = free_port(socket.SOCK_STREAM)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(cfg)
    try:
        url = f"zenoh://127.0.0.1:{port}?mode=client&prefix=ci"
        clock = SimClock(0.001)
        ctx = DriverContext(clock=clock, codec=CodecContext(VEHICLE, "uav", 0))
        ground = ZenohTransport(DriverUrl.parse(url), VEHICLE, ctx)
        ground.open()
        vehicle = ZenohVehiclePort(DriverUrl.parse(url), VEHICLE, "uav", 0, clock)
        try:
            reports: list[Any] = []

            def exchange() -> None:
                vehicle.send(FaultReport(VEHICLE, 0.0, (0.0, 0.0, 0.3, 0.0)))
                reports.extend(ground.poll())

            assert wait_until(lambda: reports, each=exchange)
            assert isinstance(reports[0], FaultReport)
            ground.send_pose(1.0, RigidBodyPose(1, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0)))
            assert wait_until(lambda: vehicle.latest_pose, each=vehicle.receive)
            assert vehicle.latest_pose is not None and vehicle.latest_pose[1].pos_m == (0.0, 0.0, 1.0)
        finally:
            vehicle.close()
            ground.close()
    finally:
        router.close()
        time.sleep(0.05)


def test_heartbeats_count_as_liveness_without_a_token_subscription(tmp_path: Path) -> None:
    lk = build_link("zenoh-peer", "ugv", tmp_path)
    try:
        lk.handshake()
        ground: Any = lk.ground
        lk.clock.advance(2000)
        lk.vehicle.send(Heartbeat(VEHICLE, 0.0, 3))
        (hb,) = lk.wait_reports(1)
        assert isinstance(hb, Heartbeat) and hb.t_s == pytest.approx(2.0)  # stamped on arrival
        assert ground.liveness.last_heartbeat_s == pytest.approx(2.0)
    finally:
        lk.close()
