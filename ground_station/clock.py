"""The one clock. No module reads the wall clock directly: everything takes a :class:`Clock`.

* :class:`SimClock` — simulated time, advanced only by the simulator (lockstep). ``sleep_until``
  never sleeps; it is an error to wait for a time the simulator has not reached.
* :class:`MonotonicClock` — wall-clock time for real-time and lab runs; ``sleep_until`` sleeps to
  shortly before the deadline and then spins (``time.sleep`` alone overshoots by ~60 µs here).
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds since the run started."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Return at (or just after) ``t_s``; in simulated time, return at once."""
        ...


class SimClock:
    """Simulated time in integer ticks of the physics step, so that no float drift accumulates."""

    def __init__(self, step_s: float, start_s: float = 0.0) -> None:
        if step_s <= 0:
            raise ValueError("SimClock step_s must be > 0")
        self.step_s = step_s
        self._ticks = round(start_s / step_s)  # may be negative: a fleet launched before the run's t = 0

    def now(self) -> float:
        return self._ticks * self.step_s

    @property
    def ticks(self) -> int:
        return self._ticks

    def advance(self, n_steps: int = 1) -> None:
        if n_steps < 0:
            raise ValueError("time does not go backwards")
        self._ticks += n_steps

    def sleep_until(self, t_s: float) -> None:
        if t_s > self.now() + 1e-12:
            raise RuntimeError(
                f"SimClock: sleep_until({t_s:.6f}) at t={self.now():.6f}: in lockstep only the simulator advances time"
            )


class ManualClock:
    """Time set by hand (``t``): the replay sets it to each recorded tick's time; tests drive it.
    ``sleep_until`` moves it forward at once."""

    def __init__(self, t_s: float = 0.0) -> None:
        self.t = t_s

    def now(self) -> float:
        return self.t

    def sleep_until(self, t_s: float) -> None:
        self.t = max(self.t, t_s)


class MonotonicClock:
    """``time.monotonic_ns`` relative to ``epoch_ns`` (default: construction). ``spin_s`` is the busy-wait margin.

    ``CLOCK_MONOTONIC`` is system-wide, so processes given the same ``epoch_ns`` share one time base
    (the real-time loopback fleet runs in its own process on the ground station's epoch).
    """

    def __init__(self, spin_s: float = 200e-6, epoch_ns: int | None = None) -> None:
        self._t0 = time.monotonic_ns() if epoch_ns is None else epoch_ns
        self.spin_s = spin_s

    @property
    def epoch_ns(self) -> int:
        return self._t0

    def now(self) -> float:
        return (time.monotonic_ns() - self._t0) * 1e-9

    def sleep_until(self, t_s: float) -> None:
        remaining = t_s - self.now()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while self.now() < t_s:
            pass
