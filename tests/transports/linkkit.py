"""Builds a ground-station transport and its simulated vehicle end for every transport under test."""

from __future__ import annotations

import math
import os
import socket
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from drivers.base import DriverContext, Transport
from drivers.can_codec import ID_FAULT, ID_WHEEL, CanFrame
from drivers.codec import CodecContext, WireCodec
from drivers.loopback import LoopbackMedium
from drivers.mavlink_codec import MavlinkCodec
from drivers.registry import make_transport
from ground_station.clock import SimClock
from ground_station.messages import (
    Command,
    FaultReport,
    Heartbeat,
    LinkCommand,
    MotorPwmCommand,
    StopAck,
    StopCommand,
    StopReason,
    Telemetry,
    VehicleMessage,
    WheelSpeedCommand,
)
from sim_backends.natnet_server import free_port
from sim_backends.socketcand_broker import SocketcandBroker
from sim_backends.vehicle_links import VehiclePort, make_vehicle_port

VEHICLE = "v1"
INDEX = 0
NEIGHBOUR = "v2"

TRANSPORTS = (
    "loopback-wire",
    "loopback-mavlink",
    "loopback-can",
    "mavlink-udpout",
    "mavlink-udpin",
    "mavlink-signed",
    "mavlink-tcp",
    "mavlink-tcpin",
    "mavlink-serial",
    "mavlink-shared-udpin",
    "mavlink-shared-tcp",
    "mavlink-shared-serial",
    "can-socketcand",
    "can-virtual",
    "zenoh-peer",
)
NETWORK = {
    "mavlink-udpout",
    "mavlink-udpin",
    "mavlink-signed",
    "mavlink-tcp",
    "mavlink-tcpin",
    "mavlink-shared-udpin",
    "mavlink-shared-tcp",
    "can-socketcand",
    "zenoh-peer",
}
SHARED = {f"mavlink-shared-{m}": f"mavlink-{m}" for m in ("udpin", "tcp", "serial")}
"""One endpoint, two vehicles: the link under test (sysid 1) and a neighbour (sysid 2) whose traffic
runs through the same socket or stream on both sides all the while (:class:`Neighbour`)."""
STREAMS = {"mavlink-tcp", "mavlink-tcpin", "mavlink-serial", "mavlink-shared-tcp", "mavlink-shared-serial"}
"""Byte streams: noise sent back to back is one run of skipped bytes (one error)."""
VEHICLE_FIRST = {"mavlink-tcp", "mavlink-serial", "mavlink-shared-tcp", "mavlink-shared-serial"}
"""The vehicle end is made first: it listens (TCP) or makes the serial device (a pseudo-terminal)."""
STOP_REASONS: tuple[StopReason, ...] = (
    "exit",
    "error",
    "estop",
    "link_loss",
    "fault",
    "mocap_loss",
    "operator",
    "hold",
)


def socket_fds() -> set[int]:
    out = set()
    for name in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{name}").startswith("socket:"):
                out.add(int(name))
        except OSError:
            continue
    return out


def wait_until(
    pred: Callable[[], object], timeout: float = 3.0, step: float = 0.0005, *, each: Callable[[], object] | None = None
) -> bool:
    """Poll until ``pred()`` is truthy (calling ``each()`` before every try) or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if each is not None:
            each()
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


def write_key(path: Path, key: bytes | None = None) -> Path:
    path.write_bytes(key if key is not None else os.urandom(32))
    return path


@dataclass
class Neighbour:
    """The other vehicle of a shared endpoint: each pump it sends a heartbeat up and a command down,
    and everything either end gets must be its own."""

    ground: Transport
    vehicle: VehiclePort
    got_commands: list[LinkCommand] = field(default_factory=list)
    got_reports: list[VehicleMessage] = field(default_factory=list)
    n: int = 0

    def pump(self, t_s: float) -> None:
        self.n += 1
        self.vehicle.send(Heartbeat(NEIGHBOUR, t_s, self.n))
        if self.got_reports:  # udpin: the ground station answers once it has heard the vehicle
            kind = self.ground.ctx.codec.kind if self.ground.ctx.codec is not None else "ugv"
            cmd = MotorPwmCommand(NEIGHBOUR, t_s, (0.03,) * 4, self.n) if kind == "uav" else None
            self.ground.send(cmd or WheelSpeedCommand(NEIGHBOUR, t_s, 0.5, -0.5, self.n))
        self.got_commands.extend(self.vehicle.receive())
        self.got_reports.extend(self.ground.poll())
        assert all(m.vehicle == NEIGHBOUR for m in [*self.got_commands, *self.got_reports])

    def close(self) -> None:
        try:
            self.vehicle.close()
        finally:
            self.ground.close()


@dataclass
class Link:
    name: str
    kind: str
    url: str
    ground: Transport
    vehicle: VehiclePort
    clock: SimClock
    run_dir: Path
    medium: LoopbackMedium | None = None
    broker: SocketcandBroker | None = None
    neighbour: Neighbour | None = None
    got_commands: list[LinkCommand] = field(default_factory=list)
    got_reports: list[VehicleMessage] = field(default_factory=list)

    # ---------------------------------------------------------------- pumping

    def pump(self) -> None:
        if self.neighbour is not None and self.ground.is_open:
            self.neighbour.pump(self.clock.now())
        self.got_commands.extend(self.vehicle.receive())
        self.got_reports.extend(self.ground.poll())

    @property
    def errors_up(self) -> int:
        """Bad input the ground side counted: its decode errors and, on a shared endpoint, what the
        endpoint could not give to any vehicle (malformed bytes, packets of unknown system ids)."""
        ep = getattr(self.ground, "endpoint", None)
        extra = ep.malformed + sum(ep.foreign.values()) if ep is not None and ep.shared else 0
        return self.ground.stats.decode_errors + extra

    def wait_commands(self, n: int, timeout: float = 3.0) -> list[LinkCommand]:
        assert wait_until(lambda: len(self.got_commands) >= n, timeout, each=self.pump), (
            f"{self.name}: {len(self.got_commands)} of {n} commands arrived"
        )
        out, self.got_commands = self.got_commands, []
        return out

    def wait_reports(self, n: int, timeout: float = 3.0) -> list[VehicleMessage]:
        assert wait_until(lambda: len(self.got_reports) >= n, timeout, each=self.pump), (
            f"{self.name}: {len(self.got_reports)} of {n} reports arrived"
        )
        out, self.got_reports = self.got_reports, []
        return out

    def settle(self, seconds: float = 0.02) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump()
            time.sleep(0.001)

    def handshake(self, timeout: float = 5.0) -> None:
        """Until one heartbeat went up and one command went down (the peers know each other)."""
        deadline = time.monotonic() + timeout
        up = down = False
        while time.monotonic() < deadline and not (up and down):
            if not up:
                self.vehicle.send(Heartbeat(VEHICLE, self.clock.now(), 0))
            if not down and (up or not self.name.startswith("mavlink-udpin")):
                self.ground.send(StopCommand(VEHICLE, self.clock.now(), "hold"))
            time.sleep(0.003)
            self.pump()
            up = up or any(isinstance(r, Heartbeat) for r in self.got_reports)
            down = down or any(isinstance(c, StopCommand) for c in self.got_commands)
        assert up and down, f"{self.name}: handshake failed (up={up}, down={down})"
        self.settle(0.02)
        self.got_commands.clear()
        self.got_reports.clear()

    def close(self) -> None:
        try:
            self.vehicle.close()
        finally:
            try:
                self.ground.close()
            finally:
                if self.neighbour is not None:
                    self.neighbour.close()

    # ---------------------------------------------------------------- fault injection

    @property
    def ignored_up(self) -> int:
        return int(getattr(self.ground, "ignored", 0))

    @property
    def ignored_down(self) -> int:
        return int(getattr(self.vehicle, "ignored", 0))

    def inject_uplink(self) -> int:
        """Send malformed and foreign packets towards the ground station; returns how many errors they
        make (on a byte stream, noise sent back to back is one run of skipped bytes: one error)."""
        v: Any = self.vehicle
        if self.medium is not None:
            self.medium.push_up(VEHICLE, b"\x00garbage")
            self.medium.push_up(VEHICLE, foreign_report(self.name, self.kind))
            return 2
        if self.name.startswith("mavlink"):
            v.send_raw(b"\xfd\x09\x00garbage!")
            v.send_raw(b"not mavlink at all")
            v.send_raw(foreign_report("mavlink", self.kind))
            return 2 if self.name in STREAMS else 3  # shared: 2 malformed + 1 foreign at the endpoint
        if self.name.startswith("can"):
            node = INDEX + 1
            v.send_raw(CanFrame(ID_FAULT | node, b"\x01"))  # wrong DLC
            v.send_raw(CanFrame(ID_FAULT | (node + 1), bytes(8)))  # another node's frame
            v.send_raw(CanFrame(0x5A5, b"\x01\x02"))  # not ours at all
            return 3
        v.send_raw(b"junk", "fault")
        v.send_raw(WireCodec(CodecContext(VEHICLE, self.kind)).encode_report(Heartbeat(VEHICLE, 0.0)), "fault")
        v.send_raw(b"GS\x02\x11" + bytes(12), "heartbeat")  # a future wire version
        return 3

    def inject_downlink(self) -> int:
        """Send malformed and foreign packets towards the vehicle; returns how many."""
        g: Any = self.ground
        if self.medium is not None:
            self.medium.push_down(VEHICLE, b"\x00garbage")
            self.medium.push_down(VEHICLE, foreign_command(self.name, self.kind))
            return 2
        if self.name.startswith("mavlink"):
            g.send_raw(b"\xfd\x09\x00garbage!")
            g.send_raw(foreign_command("mavlink", self.kind))
            return 2
        if self.name.startswith("can"):
            node = INDEX + 1
            g.send_raw(CanFrame(ID_WHEEL | node, b"\x00"))
            g.send_raw(CanFrame(ID_WHEEL | (node + 1), bytes(5)))
            return 2
        g.send_raw(b"junk")
        g.send_raw(b"GS\x01\x07" + bytes(12))  # type 7 is no command
        return 2


def foreign_report(name: str, kind: str) -> bytes:
    """A well-formed report from the wrong sender (another sysid / node), or a wire packet of a newer version."""
    ctx = CodecContext("intruder", kind, 5)
    if "mavlink" in name:
        return MavlinkCodec(ctx, sysid=99).encode_report(Heartbeat("intruder", 0.0))
    if "can" in name:
        from drivers.can_codec import CanCodec

        return CanCodec(ctx, node=9).encode_report(Heartbeat("intruder", 0.0))
    return b"GS\x02\x11" + bytes(12)


def foreign_command(name: str, kind: str) -> bytes:
    ctx = CodecContext(VEHICLE, kind, INDEX)
    if "mavlink" in name:
        return MavlinkCodec(ctx, gcs_sysid=250).encode_command(StopCommand(VEHICLE, 0.0, "exit"))
    if "can" in name:
        from drivers.can_codec import CanCodec

        return CanCodec(CodecContext(VEHICLE, kind, 7)).encode_command(StopCommand(VEHICLE, 0.0, "exit"))
    return b"GS\x02\x03" + bytes(13)


def build_link(name: str, kind: str, tmp_path: Path, broker: SocketcandBroker | None = None, query: str = "") -> Link:
    """Open the ground-station transport and the vehicle end of ``name`` (see TRANSPORTS)."""
    clock = SimClock(0.001)
    run_dir = tmp_path / "run"
    run_dir.mkdir(exist_ok=True)
    medium: LoopbackMedium | None = None
    extra = query
    base = SHARED.get(name, name)
    if name in SHARED:
        extra = f"sysid=1&{extra}"
    if name.startswith("loopback-"):
        medium = LoopbackMedium()
        url = f"loopback://{VEHICLE}?codec={name.split('-', 1)[1]}"
    elif base == "mavlink-udpout":
        url = f"mavlink+udpout://127.0.0.1:{free_port()}?{extra}"
    elif base == "mavlink-udpin":
        url = f"mavlink+udpin://127.0.0.1:{free_port()}?{extra}"
    elif name == "mavlink-signed":
        key = write_key(tmp_path / "link.key")
        url = f"mavlink+udpout://127.0.0.1:{free_port()}?key_file={key}&{extra}"
    elif base == "mavlink-tcp":
        url = f"mavlink+tcp://127.0.0.1:{free_port(socket.SOCK_STREAM)}?{extra}"
    elif base == "mavlink-tcpin":
        url = f"mavlink+tcpin://127.0.0.1:{free_port(socket.SOCK_STREAM)}?{extra}"
    elif base == "mavlink-serial":
        url = f"mavlink+serial://{tmp_path / 'ttyV1'}?baud=115200&{extra}"
    elif name == "can-socketcand":
        assert broker is not None
        url = f"can+socketcand://127.0.0.1:{broker.port}?channel=vcan0&{extra}"
    elif name == "can-virtual":
        url = f"can+virtual://bus{uuid.uuid4().hex[:8]}?{extra}"
    elif name == "zenoh-peer":
        port = free_port(socket.SOCK_STREAM)
        url = f"zenoh://127.0.0.1:{port}?mode=peer&listen=tcp/127.0.0.1:{port}&{extra}"
    else:
        raise ValueError(name)
    ctx = DriverContext(clock=clock, run_dir=run_dir, medium=medium, codec=CodecContext(VEHICLE, kind, INDEX))
    ground = make_transport(url, VEHICLE, ctx)
    if name in VEHICLE_FIRST:
        vehicle = make_vehicle_port(url, VEHICLE, kind, INDEX, clock=clock, medium=medium)
        try:
            ground.open()
        except BaseException:
            vehicle.close()
            raise
    else:
        ground.open()
        try:
            vehicle = make_vehicle_port(url, VEHICLE, kind, INDEX, clock=clock, medium=medium)
        except BaseException:
            ground.close()
            raise
    neighbour = None
    if name in SHARED:
        try:
            neighbour = _neighbour(url.replace("sysid=1&", "sysid=2&"), kind, ctx, name in VEHICLE_FIRST)
        except BaseException:
            vehicle.close()
            ground.close()
            raise
    return Link(name, kind, url, ground, vehicle, clock, run_dir, medium, broker, neighbour)


def _neighbour(url: str, kind: str, ctx: DriverContext, vehicle_first: bool) -> Neighbour:
    """The second vehicle of ``url``'s endpoint (both ends join the endpoints the link opened)."""
    nctx = replace(ctx, codec=CodecContext(NEIGHBOUR, kind, INDEX + 1))
    ground = make_transport(url, NEIGHBOUR, nctx)
    if vehicle_first:
        vehicle = make_vehicle_port(url, NEIGHBOUR, kind, INDEX + 1, clock=ctx.clock)
    ground.open()
    if not vehicle_first:
        vehicle = make_vehicle_port(url, NEIGHBOUR, kind, INDEX + 1, clock=ctx.clock)
    return Neighbour(ground, vehicle)


@contextmanager
def open_link(name: str, kind: str, tmp_path: Path, broker: SocketcandBroker | None = None) -> Iterator[Link]:
    """:func:`build_link`, handshaken; closed on exit."""
    lk = build_link(name, kind, tmp_path, broker)
    try:
        lk.handshake()
        yield lk
    finally:
        lk.close()


# ------------------------------------------------------------------------------------------ samples


def sample_commands(kind: str) -> list[Command]:
    t = 1.25
    out: list[Command] = []
    if kind == "uav":
        out += [
            MotorPwmCommand(VEHICLE, t, (0.010, 0.020, 0.030, 0.040), 1),
            MotorPwmCommand(VEHICLE, t, (0.0, 0.05, 0.0286, 0.001), 2),
        ]
    else:
        out += [WheelSpeedCommand(VEHICLE, t, 3.0, -2.0, 1), WheelSpeedCommand(VEHICLE, t, -11.5, 0.25, 2)]
    out += [StopCommand(VEHICLE, t, r, 3 + i) for i, r in enumerate(STOP_REASONS)]
    return out


def sample_reports(kind: str) -> list[VehicleMessage]:
    n = 4 if kind == "uav" else 2
    gamma = (0.0, 0.35, 1.0, 0.125)[:n]
    return [
        FaultReport(VEHICLE, 2.5, gamma, 11),
        Heartbeat(VEHICLE, 2.5, 12),
        Telemetry(VEHICLE, 2.5, (("battery_v", 11.5),)),
        StopAck(VEHICLE, 2.55, "fault", 7),
        FaultReport(VEHICLE, 2.6, tuple(0.5 for _ in range(n)), 13),
        StopAck(VEHICLE, 2.65, "exit", 8),
        StopAck(VEHICLE, 2.7, "geofence", 9),
    ]


def close(a: float, b: float, tol: float) -> bool:
    return math.isclose(a, b, rel_tol=0, abs_tol=tol)


def same_command(sent: Command, got: LinkCommand) -> bool:
    """Same meaning (tolerances: float32 and the protocols' fixed-point scales)."""
    if type(sent) is not type(got) or got.vehicle != sent.vehicle:
        return False
    if isinstance(sent, StopCommand):
        assert isinstance(got, StopCommand)
        return got.reason == sent.reason
    if isinstance(sent, MotorPwmCommand):
        assert isinstance(got, MotorPwmCommand)
        return all(close(a, b, 2e-6) for a, b in zip(sent.pwm, got.pwm, strict=True))
    assert isinstance(sent, WheelSpeedCommand) and isinstance(got, WheelSpeedCommand)
    return close(sent.right_radps, got.right_radps, 1e-3) and close(sent.left_radps, got.left_radps, 1e-3)


def same_report(sent: VehicleMessage, got: VehicleMessage) -> bool:
    if type(sent) is not type(got) or got.vehicle != sent.vehicle:
        return False
    if isinstance(sent, FaultReport):
        assert isinstance(got, FaultReport)
        return len(got.gamma) == len(sent.gamma) and all(
            close(a, b, 3e-4) for a, b in zip(sent.gamma, got.gamma, strict=True)
        )
    if isinstance(sent, StopAck):
        assert isinstance(got, StopAck)
        return got.reason == sent.reason  # the reason crosses every protocol (MAVLink: result_param2)
    if isinstance(sent, Telemetry):
        assert isinstance(got, Telemetry)
        return [k for k, _ in got.values] == [k for k, _ in sent.values] and all(
            close(a, b, 1e-5) for (_, a), (_, b) in zip(sent.values, got.values, strict=True)
        )
    return True
