"""The real-time start/end sequence (arm after preflight, disarm after the landing) through the real runner
and loopback transports, with no sockets and no wall clock: the run's clock is a simulated one whose
``sleep_until`` advances an in-process world of vehicles that must be armed (as the real-time fleet's)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import pytest

from drivers.base import DriverContext, Transport
from drivers.codec import CodecContext
from drivers.loopback import LoopbackMedium, LoopbackTransport
from drivers.sim_mocap import SimMocapSource
from drivers.url import DriverUrl
from ground_station.arming import ARM_TIMEOUT_S, RESEND_S, ArmRefused, request
from ground_station.clock import SimClock
from ground_station.config import load_config
from ground_station.runner import ExperimentRunner
from sim_backends.fleet import world_from_config
from sim_backends.vehicle_links import make_vehicle_port
from sim_backends.world import SimWorld

HIL = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_case1_hil.yaml"
OVERRIDES = [
    "duration_s=3", "realtime.spawn_fleet=false", "realtime.preflight.enabled=false",
    "realtime.operator_channel=false", "vehicles.leader.forward_mocap=false", "outputs.figures=false",
    "outputs.report=false",
]  # fmt: skip
CODECS = {"leader": "mavlink", "f1": "can", "f2": "wire"}
"""The HIL experiment's protocols, carried over the loopback medium instead of sockets."""


class WorldClock:
    """A run clock in simulated time: ``sleep_until`` runs the world's physics up to that time (and
    ``at(t, fn)`` calls ``fn`` once the time has come)."""

    def __init__(self, step_s: float) -> None:
        self.sim = SimClock(step_s)
        self.world: SimWorld | None = None
        self.actions: list[tuple[float, Callable[[], object]]] = []

    def at(self, t_s: float, fn: Callable[[], object]) -> None:
        self.actions.append((t_s, fn))

    def now(self) -> float:
        return self.sim.now()

    def sleep_until(self, t_s: float) -> None:
        n = math.ceil((t_s - self.sim.now()) / self.sim.step_s - 1e-9)
        if n > 0:
            assert self.world is not None
            self.world.advance(n)
        for item in [a for a in self.actions if a[0] <= self.sim.now()]:
            self.actions.remove(item)
            item[1]()


def _runner(tmp_path: Path) -> tuple[ExperimentRunner, SimWorld]:
    """The HIL experiment (real time) with the fleet in this process: loopback links, sim mocap."""
    cfg = load_config(HIL, OVERRIDES)
    clock = WorldClock(1.0 / cfg.simulation.physics_rate_hz)
    medium = LoopbackMedium()
    urls = {v.name: f"loopback://{v.name}?codec={CODECS[v.name]}" for v in cfg.vehicles}
    ports = {
        v.name: make_vehicle_port(urls[v.name], v.name, v.kind, i, clock=clock.sim, medium=medium)
        for i, v in enumerate(cfg.vehicles)
    }
    world = clock.world = world_from_config(cfg, clock.sim, ports, realtime=True)
    mocap = SimMocapSource(DriverUrl.parse("sim://"), DriverContext(clock, world=world))
    transports: dict[str, Transport] = {}
    for i, v in enumerate(cfg.vehicles):
        ctx = DriverContext(clock, tmp_path, medium, None, CodecContext(v.name, v.kind, i))
        transports[v.name] = LoopbackTransport(DriverUrl.parse(urls[v.name]), v.name, ctx)
    return ExperimentRunner(cfg, tmp_path, clock=clock, drivers=(mocap, transports)), world


@pytest.mark.slow
def test_realtime_run_arms_after_preflight_flies_lands_and_disarms(tmp_path: Path) -> None:
    runner, world = _runner(tmp_path)
    assert world.require_arm and not any(ob.armed for ob in world.onboard.values())
    summary = runner.run()
    types = [e["type"] for e in summary["events"]]
    armed = next(e for e in summary["events"] if e["type"] == "armed")
    assert armed["vehicles"] == {"leader": "armed", "f1": "armed", "f2": "armed"}
    assert types.index("armed") < types.index("start")  # armed before anything was commanded
    disarmed = next(e for e in summary["events"] if e["type"] == "disarmed")
    assert disarmed["vehicles"] == {"leader": "disarmed", "f1": "disarmed", "f2": "disarmed"}, disarmed
    assert types.index("landing") < types.index("stop_all") < types.index("disarmed")  # land, stop, disarm
    assert not any(ob.armed for ob in world.onboard.values())
    assert all(ob.ignored_disarmed == 0 for ob in world.onboard.values())  # nothing was sent before arming
    assert max(p[2] for p in runner.series.pos["leader"]) > 0.2  # it flew (armed: the motors obeyed)
    assert runner.series.pos["leader"][-1][2] < 0.05  # and it had landed before the disarm


@pytest.mark.slow
def test_a_vehicle_that_does_not_answer_the_arm_request_stops_the_start(tmp_path: Path) -> None:
    runner, world = _runner(tmp_path)
    world.set_link("f2", False)  # f2's radio is dead: it never hears the request
    with pytest.raises(ArmRefused, match=rf"f2: no answer within {ARM_TIMEOUT_S:g} s") as err:
        runner.run()
    assert "leader" not in str(err.value) and "did not start" in str(err.value)
    types = [e["type"] for e in runner.log.events]
    assert "arm_refused" in types and "start" not in types  # the loop never ran
    assert "stop_all" in types and set(runner.stop_sent) == {"leader", "f1", "f2"}  # everything was stopped
    disarmed = next(e for e in runner.log.events if e["type"] == "disarmed")
    assert disarmed["vehicles"]["leader"] == "disarmed" and disarmed["vehicles"]["f1"] == "disarmed"
    assert not world.onboard["leader"].armed and not world.onboard["f1"].armed
    assert world.true_poses()[0][0][2] == pytest.approx(0.0, abs=1e-6)  # the leader never left the ground


def test_an_arm_request_lost_on_the_way_is_sent_again(tmp_path: Path) -> None:
    runner, world = _runner(tmp_path)
    clock = runner.clock
    assert isinstance(clock, WorldClock)
    world.set_link("f2", False)  # the first request to f2 is lost; the radio comes back at 0.3 s
    clock.at(0.3, lambda: world.set_link("f2", True))
    for tr in runner.transports.values():
        tr.open()
    assert request(runner.transports, True, clock) == {"leader": "armed", "f1": "armed", "f2": "armed"}
    assert RESEND_S < clock.now() < ARM_TIMEOUT_S  # answered after a repeat, well within the timeout
    assert all(ob.armed for ob in world.onboard.values())
    for tr in runner.transports.values():
        tr.close()
    runner.log.close()
