"""``sim://`` — motion capture from the simulated world (lockstep).

The world samples true poses at the mocap rate with noise, latency and dropouts
(:mod:`sim_backends.world`); this driver hands the ground station the newest frame whose arrival
time has come, latest-only: older frames released in the same tick are counted as dropped.
"""

from __future__ import annotations

from ground_station.messages import MocapFrame

from .base import DriverContext, DriverError, MocapSource
from .url import DriverUrl


class SimMocapSource(MocapSource):
    scheme = "sim"

    def __init__(self, url: DriverUrl, ctx: DriverContext) -> None:
        super().__init__(url, ctx)
        if ctx.world is None:
            raise DriverError("sim:// mocap needs a simulated world (lockstep mode only)")
        self.world = ctx.world

    def _poll(self) -> MocapFrame | None:
        frames = self.world.released_frames(self.ctx.clock.now())
        if not frames:
            return None
        self.stats.received += len(frames)
        self.stats.dropped += len(frames) - 1
        newest: MocapFrame = frames[-1]
        return newest
