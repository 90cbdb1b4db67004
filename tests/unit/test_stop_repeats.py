"""A stop is repeated (``safety.stop_repeat_s``): a lost stop datagram or frame cannot leave a robot moving."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from ground_station.clock import ManualClock
from ground_station.config import ConfigError, load_config
from ground_station.messages import StopCommand
from ground_station.runner import ExperimentRunner

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"
# paper Case 1: f2's left wheel loses 90 % at 25 s, the supervisor removes it (stop, reason fault) at 25.82 s
SEVERE = ["duration_s=27", "outputs.figures=false", "outputs.report=false", "outputs.mcap=false"]


def _spy_stops(runner: ExperimentRunner, drop_first_to: str | None = None) -> list[StopCommand]:
    """Record every stop the transports are given; optionally lose the first one to ``drop_first_to``."""
    sent: list[StopCommand] = []
    for name, tr in runner.transports.items():
        orig = tr._send

        def spy(c: Any, orig: Any = orig, name: str = name) -> None:
            if isinstance(c, StopCommand):
                sent.append(c)
                if name == drop_first_to and sum(s.vehicle == name for s in sent) == 1:
                    return  # lost on the way
            orig(c)

        tr._send = spy  # type: ignore[method-assign]
    return sent


def _speed_after_removal(runner: ExperimentRunner, vehicle: str) -> list[tuple[float, float]]:
    """(t, |v|) of ``vehicle``'s simulated robot at every tick (filled while the run goes)."""
    world = runner.world
    assert world is not None and world.ground is not None
    ground, j = world.ground, world.ugv_index[vehicle]
    trace: list[tuple[float, float]] = []
    orig = world.advance

    def advance(n: int) -> None:
        orig(n)
        trace.append((runner.clock.now(), abs(float(ground.v_mps[j]))))

    world.advance = advance  # type: ignore[method-assign]
    return trace


def _removal_time(summary: dict[str, Any], vehicle: str) -> float:
    (d,) = [e for e in summary["events"] if e["type"] == "decision" and vehicle in e.get("removed", {})]
    return float(d["t_s"])


def test_a_removed_robot_is_sent_its_stop_again_every_control_tick_for_stop_repeat_s(tmp_path: Path) -> None:
    runner = ExperimentRunner(load_config(EXP / "paper_case1_severe.yaml", SEVERE), tmp_path)
    sent = _spy_stops(runner)
    summary = runner.run()
    t0 = _removal_time(summary, "f2")
    f2 = [c for c in sent if c.vehicle == "f2" and c.t_s < 27.0 - 1e-9]  # before the end-of-run stops
    assert runner.stop_repeat_ticks == 13  # ⌈0.25 s × 50 Hz⌉
    assert len(f2) == 1 + 13
    assert all(c.reason == "fault" for c in f2)
    # the first at the decision, then one a control period (20 ms) apart
    assert [round(c.t_s - t0, 6) for c in f2] == [round(0.02 * i, 6) for i in range(14)]
    assert len({c.seq for c in f2}) == 14  # each its own sequence number
    assert [c.repeat for c in f2] == list(range(14))  # the first, then its repeats counted (MAVLink confirmation)
    # the others were not stopped before the end
    assert {c.vehicle for c in sent if c.t_s < 27.0 - 1e-9} == {"f2"}


def test_stop_repeat_zero_sends_each_stop_once(tmp_path: Path) -> None:
    cfg = load_config(EXP / "paper_case1_severe.yaml", [*SEVERE, "safety.stop_repeat_s=0"])
    runner = ExperimentRunner(cfg, tmp_path)
    sent = _spy_stops(runner)
    runner.run()
    assert runner.stop_repeat_ticks == 0
    assert len([c for c in sent if c.vehicle == "f2" and c.t_s < 27.0 - 1e-9]) == 1


@pytest.mark.parametrize(("repeat_s", "stopped_within_s"), [(0.25, 0.026), (0.0, None)])
def test_a_lost_stop_is_made_good_by_its_repeat(
    tmp_path: Path, repeat_s: float, stopped_within_s: float | None
) -> None:
    cfg = load_config(EXP / "paper_case1_severe.yaml", [*SEVERE, f"safety.stop_repeat_s={repeat_s}"])
    runner = ExperimentRunner(cfg, tmp_path)
    _spy_stops(runner, drop_first_to="f2")
    trace = _speed_after_removal(runner, "f2")
    summary = runner.run()
    t0 = _removal_time(summary, "f2")
    after = [(t - t0, v) for t, v in trace if t0 <= t < 27.0 - 1e-9]
    moving_at_t0 = after[0][1]
    assert moving_at_t0 > 0.01  # it was driving when it was removed
    first_still = next(dt for dt, v in after if v == 0.0)
    if stopped_within_s is not None:
        # the repeat of the next control tick (20 ms) arrived: the robot reads it at its next step (5 ms)
        assert first_still <= stopped_within_s
    else:
        # no repeat: the robot drove on until its own watchdog stopped it, 0.5 s after its last wheel
        # command (the control tick before the decision, 20 ms earlier)
        assert 0.5 - 0.02 <= first_still <= 0.5 + 0.01, first_still


def test_real_time_exit_repeats_every_stop_once_a_control_period(tmp_path: Path) -> None:
    """The exit path of a real-time run (here a lockstep runner put on a hand-driven clock, no world)."""
    runner = ExperimentRunner(load_config(EXP / "paper_case1_severe.yaml", SEVERE), tmp_path)
    for tr in runner.transports.values():
        tr.open()
    sent = _spy_stops(runner)
    clock = ManualClock(30.0)
    runner.clock, runner.lockstep = clock, False
    runner.stop_all("exit")
    runner._repeat_stops_at_exit()
    for name in ("leader", "f1", "f2"):
        times = [round(c.t_s - 30.0, 6) for c in sent if c.vehicle == name]
        assert times == [round(0.02 * i, 6) for i in range(14)], name
        assert [c.repeat for c in sent if c.vehicle == name] == list(range(14)), name
    assert {c.reason for c in sent} == {"exit"}
    assert clock.now() == pytest.approx(30.26)
    assert not runner._stop_repeats


def test_a_second_interrupt_ends_the_exit_repeats_not_the_shutdown(tmp_path: Path) -> None:
    runner = ExperimentRunner(load_config(EXP / "paper_case1_severe.yaml", SEVERE), tmp_path)
    for tr in runner.transports.values():
        tr.open()
    sent = _spy_stops(runner)

    class InterruptedClock(ManualClock):
        def sleep_until(self, t_s: float) -> None:
            if t_s > 30.05:
                raise KeyboardInterrupt
            super().sleep_until(t_s)

    runner.clock, runner.lockstep = InterruptedClock(30.0), False
    runner.stop_all("operator")
    runner._repeat_stops_at_exit()  # returns: the rest of the shutdown goes on
    assert len([c for c in sent if c.vehicle == "f1"]) == 1 + 2  # the stop, then the repeats at 30.02, 30.04
    assert not runner._stop_repeats


def test_stop_repeat_s_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"safety\.stop_repeat_s"):
        load_config(EXP / "paper_case1_severe.yaml", ["safety.stop_repeat_s=-1"])
    with pytest.raises(ConfigError, match=r"safety\.stop_repeat_s"):
        load_config(EXP / "paper_case1_severe.yaml", ["safety.stop_repeat_s=9"])
