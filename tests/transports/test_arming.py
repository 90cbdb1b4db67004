"""Arm / disarm over every transport (loopback × 3 codecs, MAVLink udpout/udpin/signed, CAN socketcand and
virtual, Zenoh; UAV and UGV), on 127.0.0.1 with ports the tests pick: the request reaches the vehicle as an
ArmCommand, the vehicle's ArmAck comes back into ``Transport.arm_ack`` (never into ``poll()``), and a
simulated vehicle that requires arming ignores setpoints until it is armed."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from linkkit import NETWORK, TRANSPORTS, VEHICLE, Link, open_link, wait_until

from ground_station.messages import ArmAck, ArmCommand, Command, MotorPwmCommand, StopCommand, WheelSpeedCommand
from ground_station.params import QuadrotorParams, UnicycleParams
from sim_backends.world import MocapSimSpec, SimVehicleSpec, SimWorld


@pytest.fixture(
    params=[
        pytest.param((n, k), id=f"{n}-{k}", marks=[pytest.mark.network] if n in NETWORK else [])
        for n in TRANSPORTS
        for k in ("uav", "ugv")
    ]
)
def arm_link(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Link]:
    name, kind = request.param
    with open_link(name, kind, tmp_path, request.getfixturevalue("broker") if name == "can-socketcand" else None) as lk:
        yield lk


def test_arm_and_disarm_are_acknowledged_and_acks_stay_out_of_poll(arm_link: Link) -> None:
    g, v, clock = arm_link.ground, arm_link.vehicle, arm_link.clock
    assert g.arm_requested is None and g.arm_ack is None and not g.armed
    v.send(ArmAck(VEHICLE, clock.now(), True))  # nobody asked: dropped
    arm_link.settle(0.1)
    assert g.arm_ack is None and not g.armed
    # (over loopback-mavlink an unsolicited COMMAND_ACK maps to no report: a datagram there must be one)
    errors0 = g.stats.decode_errors
    for armed in (True, False):
        g.arm(armed, seq=40 + armed)
        (cmd,) = arm_link.wait_commands(1)
        assert isinstance(cmd, ArmCommand) and cmd.armed is armed and cmd.vehicle == VEHICLE, cmd
        v.send(ArmAck(VEHICLE, clock.now(), armed, True, cmd.seq))
        assert wait_until(lambda: g.arm_ack is not None, each=arm_link.pump), f"{arm_link.name}: no ack"
        assert g.arm_ack is not None and g.arm_ack.accepted and g.arm_ack.armed is armed
        assert g.armed is armed and g.arm_requested is armed
    g.arm(True)  # refused: the answer says so, and the state stays disarmed
    arm_link.wait_commands(1)
    v.send(ArmAck(VEHICLE, clock.now(), False, False))
    assert wait_until(lambda: g.arm_ack is not None, each=arm_link.pump)
    assert g.arm_ack is not None and not g.arm_ack.accepted and not g.armed
    assert not any(isinstance(r, ArmAck) for r in arm_link.got_reports)  # the loop never sees acks
    assert g.stats.decode_errors == errors0 and v.stats.decode_errors == 0


# ------------------------------------------------------------------------------ a simulated vehicle


def _world(link: Link) -> SimWorld:
    uav = link.kind == "uav"
    spec = SimVehicleSpec(
        VEHICLE, "uav" if uav else "ugv", 1, (0.0, 0.0, 0.0, 0.0),
        quad=QuadrotorParams() if uav else None, ugv=None if uav else UnicycleParams(),
    )  # fmt: skip
    ports: dict[str, Any] = {VEHICLE: link.vehicle}  # the world takes any VehiclePort
    return SimWorld([spec], ports, link.clock, MocapSimSpec(100.0, 0.0, 0.0, 0.0, 0.0), require_arm=True)


def _motion(link: Link) -> Command:
    if link.kind == "uav":  # well above hover (0.0286): climbs when armed
        return MotorPwmCommand(VEHICLE, link.clock.now(), (0.04, 0.04, 0.04, 0.04))
    return WheelSpeedCommand(VEHICLE, link.clock.now(), 6.0, 6.0)


def _pos(world: SimWorld) -> tuple[float, float, float]:
    p = world.true_poses()[0][0]
    return (float(p[0]), float(p[1]), float(p[2]))


def _drive(link: Link, world: SimWorld, until: Callable[[], bool], send: bool = True, timeout_s: float = 5.0) -> bool:
    """Run the world 1 ms at a time (the ground end polled, a setpoint every 5 ms) until ``until()``."""
    deadline = time.monotonic() + timeout_s
    k = 0
    while time.monotonic() < deadline:
        if send and k % 5 == 0:
            link.ground.send(_motion(link))
        world.advance(1)
        link.ground.poll()
        if until():
            return True
        k += 1
        if k % 20 == 0:
            time.sleep(0.0005)  # let the network deliver
    return until()


def test_a_disarmed_vehicle_ignores_setpoints_until_it_is_armed(arm_link: Link) -> None:
    world = _world(arm_link)
    ob = world.onboard[VEHICLE]
    p0 = _pos(world)
    # disarmed: setpoints arrive and are ignored, the vehicle does not move
    assert _drive(arm_link, world, lambda: ob.ignored_disarmed >= 10), f"{arm_link.name}: setpoints did not arrive"
    assert math.dist(_pos(world), p0) < 1e-9 and not ob.armed
    # armed on request (acknowledged), the same setpoints move it
    arm_link.ground.arm(True)
    assert _drive(arm_link, world, lambda: arm_link.ground.arm_ack is not None, send=False)
    assert arm_link.ground.armed and ob.armed
    n_ignored = ob.ignored_disarmed
    assert _drive(arm_link, world, lambda: math.dist(_pos(world), p0) > 0.05), f"{arm_link.name}: did not move"
    assert ob.ignored_disarmed == n_ignored
    arm_link.ground.arm(False)
    assert _drive(arm_link, world, lambda: arm_link.ground.arm_ack is not None, send=False)
    ack = arm_link.ground.arm_ack
    assert ack is not None
    if arm_link.kind == "uav":  # in the air: disarming is refused (it must land first)
        assert not ack.accepted and ack.armed and ob.armed and _pos(world)[2] > 0.05
        return
    assert ack.accepted and not ack.armed and not ob.armed and not arm_link.ground.armed
    p1 = _pos(world)
    assert _drive(arm_link, world, lambda: ob.ignored_disarmed >= n_ignored + 10)
    assert math.dist(_pos(world), p1) < 1e-9  # disarmed again: setpoints ignored, it stays put


def test_an_estop_disarms_and_arming_after_a_latched_stop_is_refused(tmp_path: Path) -> None:
    with open_link("loopback-wire", "ugv", tmp_path) as lk:
        world = _world(lk)
        lk.ground.arm(True)
        assert _drive(lk, world, lambda: lk.ground.armed, send=False)
        lk.ground.send(StopCommand(VEHICLE, lk.clock.now(), "estop"))
        assert _drive(lk, world, lambda: not world.onboard[VEHICLE].armed, send=False)
        lk.ground.arm(False)  # already disarmed by the e-stop: a repeated request is answered as such
        assert _drive(lk, world, lambda: lk.ground.arm_ack is not None, send=False)
        assert lk.ground.arm_ack is not None and lk.ground.arm_ack.accepted and not lk.ground.armed
        lk.ground.arm(True)
        assert _drive(lk, world, lambda: lk.ground.arm_ack is not None, send=False)
        ack = lk.ground.arm_ack
        assert ack is not None and not ack.accepted and not ack.armed and not lk.ground.armed


def test_an_estop_after_a_removal_cannot_be_lifted_by_an_arm_request(tmp_path: Path) -> None:
    """A robot removed for a fault (a stop an arm request may lift: the operator's rejoin), then
    e-stopped: the e-stop's latch wins, and arming is refused."""
    with open_link("loopback-wire", "ugv", tmp_path) as lk:
        world = _world(lk)
        lk.ground.arm(True)
        assert _drive(lk, world, lambda: lk.ground.armed, send=False)
        ob = world.onboard[VEHICLE]
        lk.ground.send(StopCommand(VEHICLE, lk.clock.now(), "fault"))
        assert _drive(lk, world, lambda: ob.latched, send=False)
        assert ob.latch_reason == "fault"
        lk.ground.send(StopCommand(VEHICLE, lk.clock.now(), "estop"))
        assert _drive(lk, world, lambda: not ob.armed, send=False)
        assert ob.latch_reason == "estop"
        lk.ground.arm(True)
        assert _drive(lk, world, lambda: lk.ground.arm_ack is not None, send=False)
        ack = lk.ground.arm_ack
        assert ack is not None and not ack.accepted and not ack.armed and ob.latched

