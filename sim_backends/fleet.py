"""The simulated fleet as its own process, for real-time loopback runs (HIL rehearsal).

``python -m sim_backends.fleet EXPERIMENT.yaml [--set k=v ...] --epoch-ns N --natnet-port P``

One process owns the physics of every simulated vehicle (:class:`~sim_backends.world.SimWorld`),
listens on each vehicle's real transport (the vehicle end of its URL, see
:mod:`sim_backends.vehicle_links`), and serves the vehicles' poses as real NatNet datagrams with the
:class:`~sim_backends.natnet_server.NatNetServerEmulator` on 127.0.0.1, so the ground station's real
NatNet client, encoders and decoders are exercised exactly as in the lab. When a vehicle talks CAN
through socketcand, the process also runs the user-space socketcand broker.

Time: the fleet's simulated clock follows ``CLOCK_MONOTONIC`` from the ground station's epoch
(``--epoch-ns``), so vehicle timestamps and ground-station timestamps share one time base, as a lab
synchronises its machines. The process prints ``READY`` on stdout once every port is open, and exits
on SIGTERM/SIGINT or after ``--duration`` seconds, closing everything.

:func:`world_from_config` is also what lockstep runs use to build their in-process world.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Collection, Mapping, Sequence
from typing import Any

from drivers.url import DriverUrl
from ground_station.clock import MonotonicClock, SimClock
from ground_station.config import ExperimentConfig, UavVehicleConfig, load_config
from ground_station.rt_priority import apply_scheduling, process_thread_ids

from .vehicle_links import VehiclePort, make_vehicle_port
from .world import BatterySpec, FddSimSpec, MocapSimSpec, ScheduledFault, SimVehicleSpec, SimWorld

log = logging.getLogger(__name__)


def world_from_config(
    cfg: ExperimentConfig,
    clock: SimClock,
    ports: Mapping[str, Any],
    realtime: bool = False,
    vehicles: Collection[str] | None = None,
) -> SimWorld:
    """The simulated fleet of an experiment (or of the ``vehicles`` subset): vehicles, initial poses,
    mocap, FDD, faults, outages."""
    mine = {v.name for v in cfg.vehicles if v.enabled and (vehicles is None or v.name in vehicles)}
    specs = []
    for v in cfg.vehicles:
        if v.name not in mine:
            continue
        ip = v.initial_pose
        pose0 = (ip.x_m, ip.y_m, ip.z_m, math.radians(ip.heading_deg))
        if isinstance(v, UavVehicleConfig):
            specs.append(SimVehicleSpec(v.name, "uav", v.rigid_body_id, pose0, quad=v.quadrotor_params()))
        else:
            specs.append(SimVehicleSpec(v.name, "ugv", v.rigid_body_id, pose0, ugv=v.unicycle_params()))
    sim = cfg.simulation
    m = sim.mocap
    body = {v.name: v.rigid_body_id for v in cfg.vehicles}
    outages = tuple((body[o.vehicle], o.start_s, o.end_s) for o in m.outages)
    fdd = sim.fdd
    return SimWorld(
        specs=specs,
        ports=dict(ports),
        clock=clock,
        # In real time the NatNet emulator adds the transport latency itself; the world adds none.
        mocap=MocapSimSpec(
            m.rate_hz,
            m.noise_pos_m,
            math.radians(m.noise_rot_deg),
            0.0 if realtime else m.latency_s,
            m.dropout_prob,
            outages,
        ),
        fdd=FddSimSpec(fdd.detection_delay_s, fdd.noise_std, fdd.report_rate_hz, fdd.heartbeat_rate_hz),
        faults=tuple(ScheduledFault(f.t_s, f.vehicle, tuple(f.gamma)) for f in sim.faults if f.vehicle in mine),
        link_outages=tuple((o.vehicle, o.start_s, o.end_s) for o in sim.link_outages if o.vehicle in mine),
        miswired=tuple((w.vehicle, w.t_s, w.kind) for w in sim.miswired if w.vehicle in mine),
        batteries=tuple(
            BatterySpec(b.vehicle, b.start_v, b.drain_v_per_s, b.rate_hz, b.drop_at_s, b.drop_v)
            for b in sim.batteries
            if b.vehicle in mine
        ),
        seed=cfg.seed,
        watchdog_s=sim.watchdog_s,
        require_arm=realtime,  # real-time vehicles start disarmed: the runner arms them after preflight
    )


def vehicle_ports(
    cfg: ExperimentConfig, medium: Any = None, clock: Any = None, vehicles: Collection[str] | None = None
) -> dict[str, VehiclePort]:
    """The vehicle end of every enabled vehicle's transport (or of the ``vehicles`` subset)."""
    ports: dict[str, VehiclePort] = {}
    try:
        for i, v in enumerate(cfg.vehicles):
            if v.enabled and (vehicles is None or v.name in vehicles):
                ports[v.name] = make_vehicle_port(v.transport, v.name, v.kind, i, clock=clock, medium=medium)
    except Exception:
        for p in ports.values():
            p.close()
        raise
    return ports


def _socketcand_endpoints(cfg: ExperimentConfig) -> set[tuple[str, int]]:
    out = set()
    for v in cfg.vehicles:
        u = DriverUrl.parse(v.transport)
        if u.scheme == "can+socketcand":
            out.add((u.host or "127.0.0.1", u.port or 29536))
    return out


def wait_for_endpoints(endpoints: Collection[tuple[str, int]], timeout_s: float, poll_s: float = 0.05) -> None:
    """Return once a TCP connection to each ``(host, port)`` is accepted (a connection opened and closed
    again): a group process started together with the main one waits here for the main one's
    socketcand brokers. ``TimeoutError`` names the endpoint still refused after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    for host, port in sorted(endpoints):
        while True:
            try:
                socket.create_connection((host, port), timeout=max(0.05, deadline - time.monotonic())).close()
                break
            except OSError as exc:
                if time.monotonic() + poll_s > deadline:
                    why = f"socketcand broker {host}:{port} not reachable within {timeout_s:g} s: {exc}"
                    raise TimeoutError(why) from exc
                time.sleep(poll_s)


_POSE = struct.Struct("<H3f4f?")


class FleetProcess:
    """Runs the world on the wall clock; see the module docstring.

    The *main* fleet process (``pose_listen_port``) serves NatNet for every body: its own, and those
    that *group* processes (``pose_feed``) send it over UDP on 127.0.0.1 at the mocap rate. A group
    process that dies leaves its robot where it was, still seen by the mocap, and silent on its link:
    exactly a vehicle whose computer crashed.
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        epoch_ns: int,
        natnet_port: int | None,
        natnet_version: str = "3.1",
        multicast: bool = False,
        data_port: int = 1511,
        vehicles: Collection[str] | None = None,
        pose_listen_port: int | None = None,
        pose_feed: tuple[str, int] | None = None,
    ) -> None:
        self.cfg = cfg
        self.wall = MonotonicClock(epoch_ns=epoch_ns)
        # The world runs from launch (before the run's t = 0: vehicles at rest, heartbeating, tracked).
        self.sim_clock = SimClock(1.0 / cfg.simulation.physics_rate_hz, start_s=min(self.wall.now(), 0.0))
        self.brokers: list[Any] = []
        if natnet_port is not None:  # the main process also hosts the socketcand broker(s)
            for host, port in sorted(_socketcand_endpoints(cfg)):
                from .socketcand_broker import SocketcandBroker

                self.brokers.append(SocketcandBroker(host=host, port=port).start())
        else:  # a group process, started with the main one: its CAN links need the main one's brokers
            wait_for_endpoints(_socketcand_endpoints(cfg), cfg.realtime.startup_timeout_s)
        self.ports = vehicle_ports(cfg, clock=self.wall, vehicles=vehicles)
        self.world = world_from_config(cfg, self.sim_clock, self.ports, realtime=True, vehicles=vehicles)
        self._lock = threading.Lock()
        self._served: dict[int, Any] = {}
        self._feed_out: socket.socket | None = None
        self._feed_in: socket.socket | None = None
        self.pose_feed = pose_feed
        if pose_feed is not None:
            self._feed_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if pose_listen_port is not None:
            self._feed_in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._feed_in.bind(("127.0.0.1", pose_listen_port))
            self._feed_in.setblocking(False)
        self.emulator: Any = None
        if natnet_port is not None:
            from .natnet_server import NatNetServerEmulator

            self.emulator = NatNetServerEmulator(
                version=natnet_version,
                bodies=self._bodies,
                command_port=natnet_port,
                data_port=data_port,
                multicast=multicast,
                rate_hz=cfg.simulation.mocap.rate_hz,
                latency_s=cfg.simulation.mocap.latency_s,
                clock=MonotonicClock(),  # the server's own clock, like Motive's: from launch, never negative
            )
        self._stop = threading.Event()

    def _bodies(self, _t: float) -> tuple[Any, ...]:
        with self._lock:
            return tuple(self._served[k] for k in sorted(self._served))

    def _publish(self) -> None:
        from .natnet_server import ServedBody

        frames = self.world.released_frames(self.sim_clock.now())
        if frames:
            bodies = frames[-1].bodies
            if self._feed_out is not None and self.pose_feed is not None:
                data = b"".join(_POSE.pack(b.body_id, *b.pos_m, *b.quat_xyzw, b.tracking_valid) for b in bodies)
                try:
                    self._feed_out.sendto(data, self.pose_feed)
                except OSError as exc:
                    log.warning("pose feed: %s", exc)
            served = {
                b.body_id: ServedBody(b.body_id, b.name, b.pos_m, b.quat_xyzw, 0.0002, b.tracking_valid) for b in bodies
            }
            with self._lock:
                self._served.update(served)
        while self._feed_in is not None:
            try:
                data = self._feed_in.recv(65535)
            except BlockingIOError:
                break
            if len(data) % _POSE.size:
                continue  # not a pose feed datagram
            remote = {}
            for off in range(0, len(data), _POSE.size):
                bid, x, y, z, qx, qy, qz, qw, valid = _POSE.unpack_from(data, off)
                remote[bid] = ServedBody(bid, f"body{bid}", (x, y, z), (qx, qy, qz, qw), 0.0002, valid)
            with self._lock:
                self._served.update(remote)

    def run(self, duration_s: float, ready: Any = None) -> None:
        if self.emulator is not None:
            self.emulator.start()
        self._schedule()
        # Serve the initial poses before the ground station starts listening.
        self.world.advance(1)
        self._publish()
        if ready is not None:
            ready()
        dt = self.sim_clock.step_s
        chunk = max(1, round(1.0 / (self.cfg.simulation.mocap.rate_hz * dt)))
        parent = os.getppid()
        next_check = 0.0
        while not self._stop.is_set() and self.wall.now() < duration_s:
            if self.wall.now() >= next_check:  # the ground station gone (killed): nobody is left to serve,
                next_check = self.wall.now() + 0.5  # the ports are freed for the next run
                if os.getppid() != parent:
                    log.warning("fleet: the ground station (pid %d) is gone; exiting", parent)
                    break
            lag = self.wall.now() - self.sim_clock.now()
            n = int(lag / dt)
            if n <= 0:
                time.sleep(min(dt, 0.0005))
                continue
            self.world.advance(min(n, chunk))
            self._publish()

    def _schedule(self) -> None:
        """Every thread of this process under ``realtime.scheduling.policy`` at ``fleet_priority`` (below
        the ground station's loop), so that other load on the machine cannot starve the simulated
        vehicles and their mocap stream; a refusal is logged and the fleet runs on."""
        sc = self.cfg.realtime.scheduling
        if sc.fleet_priority is None or sc.policy == "other":
            return
        out = apply_scheduling(process_thread_ids(), sc.policy, sc.fleet_priority, None)
        if not out.applied:
            log.warning("fleet: real-time scheduling not applied: %s", out.reason)

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        if self.emulator is not None:
            self.emulator.stop()
        for p in self.ports.values():
            try:
                p.close()
            except Exception as exc:
                log.warning("closing a vehicle port: %s", exc)
        for b in self.brokers:
            b.stop()
        for sock in (self._feed_in, self._feed_out):
            if sock is not None:
                sock.close()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_backends.fleet", description=__doc__)
    p.add_argument("file")
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE")
    p.add_argument("--epoch-ns", type=int, required=True, help="CLOCK_MONOTONIC ns of the ground station's t = 0")
    p.add_argument("--natnet-port", type=int, help="main process: serve NatNet on this 127.0.0.1 command port")
    p.add_argument("--vehicles", help="comma list: simulate only these vehicles (default all)")
    p.add_argument("--pose-listen", type=int, help="main process: receive group processes' poses on this port")
    p.add_argument("--pose-feed", type=int, help="group process: send poses to 127.0.0.1 on this port")
    p.add_argument("--natnet-version", default="3.1")
    p.add_argument("--natnet-multicast", action="store_true", help="multicast on loopback instead of unicast")
    p.add_argument("--natnet-data-port", type=int, default=1511)
    p.add_argument("--duration", type=float, default=3600.0, help="exit after this many seconds of run time")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="fleet %(levelname)s %(name)s: %(message)s")
    logging.getLogger("sim_backends.world").setLevel(logging.INFO)  # every stop a vehicle receives
    cfg = load_config(a.file, a.set)
    fleet = FleetProcess(
        cfg,
        a.epoch_ns,
        a.natnet_port,
        a.natnet_version,
        a.natnet_multicast,
        a.natnet_data_port,
        vehicles=a.vehicles.split(",") if a.vehicles else None,
        pose_listen_port=a.pose_listen,
        pose_feed=("127.0.0.1", a.pose_feed) if a.pose_feed else None,
    )

    def on_signal(_sig: int, _frame: object) -> None:
        fleet.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        fleet.run(a.duration, ready=lambda: print("READY", flush=True))
    finally:
        fleet.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
