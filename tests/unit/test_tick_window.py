"""When a mocap-synchronised real-time tick runs (ExperimentRunner._wait_for_tick), with a fake clock and source."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import pytest

from ground_station.clock import ManualClock
from ground_station.runner import ExperimentRunner

DT = 0.005  # 200 Hz


class FakeSource:
    """Frames arriving at given times; wait_frame returns the arrival of the oldest one not yet used."""

    def __init__(self, clock: ManualClock, arrivals: list[float]) -> None:
        self.clock, self.pending = clock, sorted(arrivals)

    def wait_frame(self, timeout_s: float, after_s: float = float("-inf")) -> float | None:
        now = self.clock.now()
        while self.pending and self.pending[0] <= after_s:  # superseded: the caller waits for a newer one
            self.pending.pop(0)
        if self.pending and self.pending[0] <= now + timeout_s:
            a = self.pending.pop(0)
            self.clock.t = max(now, a)
            while self.pending and self.pending[0] <= self.clock.t:  # the tick takes the newest frame
                a = self.pending.pop(0)
            return a
        self.clock.t = now + timeout_s
        return None


def _loop(arrivals: list[float], busy_s: list[float], n: int) -> list[tuple[float, float]]:
    """Run n ticks (each busy for busy_s[k]); (due, start) of each."""
    clock = ManualClock()
    fake = SimpleNamespace(
        mocap_sync=True, inner_dt=DT, _last_tick_start=float("-inf"), clock=clock, mocap=FakeSource(clock, arrivals)
    )
    out = []
    for k in range(n):
        due = ExperimentRunner._wait_for_tick(fake, (k + 1) * DT)  # type: ignore[arg-type]
        start = clock.now()
        fake._last_tick_start = start
        out.append((due, start))
        clock.t += busy_s[k % len(busy_s)]
    return out


def test_each_tick_runs_on_its_frame() -> None:
    arrivals = [(k + 1) * DT + 0.00014 for k in range(20)]
    ticks = _loop(arrivals, [0.0003], 20)
    for (due, start), a in zip(ticks, arrivals, strict=True):
        assert start == pytest.approx(a) and due == pytest.approx(a)


def test_a_frame_that_came_before_its_window_is_used_at_once_and_no_cascade_follows() -> None:
    """The first frame before the first tick's window (frames 0.14 ms after the grid points): with the
    window opening ½ period before the deadline, that frame waited 2.36 ms, the next frame arrived after
    the tick that should have used it had run, and every tick after started 2.36 ms after its frame
    (measured in a real-time run: 28 % of the ticks, in cascades that a late frame ended)."""
    arrivals = [k * DT + 0.00014 for k in range(41)]
    ticks = _loop(arrivals, [0.0027, 0.0003, 0.0003, 0.0003], 40)  # every 4th tick 2.7 ms (control ticks)
    waits = [start - max(a for a in arrivals if a <= start) for _, start in ticks]
    assert max(waits) < 0.0006, waits  # at most the long tick's overhang, never half a period
    starts = [s for _, s in ticks]
    assert min(b - a for a, b in itertools.pairwise(starts)) >= 0.5 * DT - 1e-12  # never closer


def test_frames_early_in_the_period_are_used_on_arrival_even_if_one_waits_at_the_start() -> None:
    """Frames 2.1 ms before the grid points, the first one already waiting when the loop starts (a
    spawned fleet streams before t = 0): without the grid-held rule every tick ran at its grid point on
    a frame 2.1 ms old (measured, e2e p50 2.4 ms); now the waiting frame is superseded by the next one
    and every tick starts on its frame's arrival."""
    arrivals = [k * DT - 0.0021 for k in range(41)]
    ticks = _loop(arrivals, [0.0003, 0.0003, 0.0003, 0.0027], 40)
    waits = [start - max(a for a in arrivals if a <= start) for _, start in ticks]
    assert max(waits) < 1e-9, waits
    assert ticks[0][1] == pytest.approx(DT - 0.0021)  # the first tick on the first frame after the start
    starts = [s for _, s in ticks]
    assert min(b - a for a, b in itertools.pairwise(starts)) >= 0.5 * DT - 1e-12


def test_without_frames_the_tick_runs_half_a_period_after_its_deadline() -> None:
    ticks = _loop([], [0.0003], 5)
    for k, (due, start) in enumerate(ticks):
        assert due == pytest.approx((k + 1) * DT + 0.5 * DT) and start == pytest.approx(due)


def test_faster_frames_do_not_make_faster_ticks() -> None:
    arrivals = [k * (1 / 360) for k in range(1, 400)]  # 360 Hz mocap, 200 Hz loop
    ticks = _loop(arrivals, [0.0003], 150)
    starts = [s for _, s in ticks]
    assert min(b - a for a, b in itertools.pairwise(starts)) >= 0.5 * DT - 1e-12
    assert starts[-1] >= 149 * DT  # never ahead of the grid by more than a period
