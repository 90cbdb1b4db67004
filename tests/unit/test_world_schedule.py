"""The simulated vehicles' periodic messages run on the grid of the run's t = 0, whatever the step at
which the world is advanced and whenever its process was launched (real-time fleets start before t = 0)."""

from __future__ import annotations

import pytest

from drivers.base import LinkStats
from ground_station.clock import SimClock
from ground_station.messages import FaultReport, Heartbeat, LinkCommand, LinkReport
from ground_station.params import UnicycleParams
from sim_backends.world import MocapSimSpec, ScheduledFault, SimVehicleSpec, SimWorld, next_on_grid


class _Recorder:
    """A vehicle port that records what the vehicle sends."""

    def __init__(self) -> None:
        self.stats = LinkStats()
        self.sent: list[LinkReport] = []

    def receive(self) -> list[LinkCommand]:
        return []

    def send(self, msg: LinkReport) -> None:
        self.sent.append(msg)

    def close(self) -> None:
        pass


def _run(start_s: float, steps_per_advance: int, until_s: float) -> _Recorder:
    port = _Recorder()
    clock = SimClock(0.001, start_s=start_s)
    spec = SimVehicleSpec("v", "ugv", 1, (0.0, 0.0, 0.0, 0.0), ugv=UnicycleParams())
    world = SimWorld(
        [spec],
        {"v": port},
        clock,
        MocapSimSpec(200.0, 0.0, 0.0, 0.0, 0.0),
        faults=(ScheduledFault(0.5, "v", (0.0, 0.9)),),
    )
    while clock.now() < until_s - 1e-9:
        world.advance(steps_per_advance)
    return port


def _on_grid(t_s: float, period_s: float) -> bool:
    return abs(t_s / period_s - round(t_s / period_s)) < 1e-6


@pytest.mark.parametrize(
    ("start_s", "steps"),
    [(0.0, 5), (-2.3456, 1), (-1.2345, 3)],
    ids=["lockstep-5ms-ticks", "fleet-launched-early-1ms", "fleet-3ms-chunks"],
)
def test_reports_and_heartbeats_are_on_the_grid_of_t0(start_s: float, steps: int) -> None:
    port = _run(start_s, steps, 3.0)
    reports = [m.t_s for m in port.sent if isinstance(m, FaultReport) and m.t_s >= 0.0]
    beats = [m.t_s for m in port.sent if isinstance(m, Heartbeat) and m.t_s >= 0.0]
    if steps in (1, 5):  # 100 ms and 1 s are multiples of the advance step: exactly on the grid
        assert reports == pytest.approx([0.1 * k for k in range(len(reports))], abs=1e-9)
        assert len(reports) == 30
        assert beats == pytest.approx([0.0, 1.0, 2.0], abs=1e-9)
    else:  # otherwise at the first advance after each grid time, never drifting
        grid = [0.1 * k for k in range(len(reports))]
        assert all(-1e-9 <= t - g < 0.003 + 1e-9 for t, g in zip(reports, grid, strict=True)), reports
        assert len(reports) == 30
    # the fault (t = 0.5 s) is reported from the first report after the 0.5 s detection delay: t = 1.0 s
    first = next(m for m in port.sent if isinstance(m, FaultReport) and max(m.gamma) > 0.5)
    assert first.t_s == pytest.approx(1.0, abs=0.003 if steps == 3 else 1e-9)


def test_next_on_grid() -> None:
    assert next_on_grid(0.0, 0.1) == pytest.approx(0.1)
    assert next_on_grid(0.3, 0.1) == pytest.approx(0.4)  # 0.3 / 0.1 = 2.9999999999999996
    assert next_on_grid(0.34, 0.1) == pytest.approx(0.4)
    assert next_on_grid(-0.05, 0.1) == pytest.approx(0.0)
    assert next_on_grid(-2.346, 1.0) == pytest.approx(-2.0)
    assert _on_grid(next_on_grid(24.815, 0.1), 0.1)


def test_a_restored_link_and_an_injected_fault_are_served_at_once() -> None:
    """The on-board schedule is looked at again as soon as a link comes back (what fell due meanwhile
    is sent then) and as soon as a fault is injected (reported after its detection delay)."""
    port = _Recorder()
    clock = SimClock(0.001)
    spec = SimVehicleSpec("v", "ugv", 1, (0.0, 0.0, 0.0, 0.0), ugv=UnicycleParams())
    world = SimWorld(
        [spec], {"v": port}, clock, MocapSimSpec(200.0, 0.0, 0.0, 0.0, 0.0), link_outages=(("v", 1.2, 1.75),)
    )
    while clock.now() < 2.0 - 1e-9:
        world.advance(5)
    world.inject_fault("v", (0.0, 0.5))
    while clock.now() < 3.0 - 1e-9:
        world.advance(5)
    reports = [m for m in port.sent if isinstance(m, FaultReport)]
    times = [m.t_s for m in reports]
    assert not [t for t in times if 1.2 - 1e-9 <= t < 1.75 - 1e-9]  # nothing while the radio is cut
    assert min(t for t in times if t > 1.2) == pytest.approx(1.75, abs=1e-9)  # the overdue report, at once
    assert [m.t_s for m in port.sent if isinstance(m, Heartbeat)] == pytest.approx([0.0, 1.0, 2.0], abs=1e-9)
    first = next(m for m in reports if max(m.gamma) > 0.25)
    assert first.t_s == pytest.approx(2.5, abs=1e-9)  # injected at t = 2.0, the detection delay is 0.5 s
