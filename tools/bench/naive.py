"""The obvious alternatives that the optimised code is measured against, in the same run.

Each is what the program did before issue 6 (or what one would write first): step-by-step physics
with numpy on tiny arrays, a mocap sampler that builds every frame through numpy and ``float()``,
``json.dumps`` plus the ``mcap`` package's :class:`mcap.writer.Writer` for the log. :func:`naive_mode`
swaps them all in for the length of a ``with`` block, so a whole experiment can be timed both ways.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

import ground_station.runlog as runlog
import ground_station.runner as runner_mod
from ground_station.estimation import PoseTracker
from ground_station.messages import MocapFrame, RigidBodyPose
from sim_backends import world as world_mod
from sim_backends.quadrotor import QuadrotorBackend
from sim_backends.unicycle import UnicycleBackend
from sim_backends.world import SimWorld


def legacy_advance(self: SimWorld, n_steps: int) -> None:
    """:meth:`SimWorld.advance` as it was: every physics step separately, the failsafe checked at each."""
    now = self.clock.now()
    for name, t0, t1 in self.link_outages:
        up = not (t0 <= now < t1)
        if up != self.onboard[name].link_up:
            self.set_link(name, up)
    self._receive(now)
    self._fdd_and_heartbeats(now)
    dt = self.clock.step_s
    for _ in range(n_steps):
        self._failsafe_land()
        if self.quad is not None:
            self.quad.step(dt)
        if self.ground is not None:
            self.ground.step(dt)
        self.clock.advance(1)
        if self.clock.ticks % self._mocap_div == 0:
            legacy_sample_mocap(self)


def legacy_true_poses(self: SimWorld) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`SimWorld.true_poses` as it was (a linear search per vehicle: O(n²))."""
    pos = np.zeros((len(self.specs), 3))
    quat = np.zeros((len(self.specs), 4))
    if self.quad is not None:
        p, q = self.quad.poses()
        for s, i in self.uav_index.items():
            k = self._spec_pos(s)
            pos[k], quat[k] = p[i], q[i]
    if self.ground is not None:
        p, q = self.ground.poses()
        for s, i in self.ugv_index.items():
            k = self._spec_pos(s)
            pos[k], quat[k] = p[i], q[i]
    return pos, quat


def legacy_sample_mocap(self: SimWorld) -> None:
    """:meth:`SimWorld._sample_mocap` as it was: numpy noise and perturbation, ``float()`` per element."""
    t = self.clock.now()
    pos, quat = legacy_true_poses(self)
    n = len(self.specs)
    m = self.mocap
    if m.noise_pos_m > 0:
        pos = pos + self.rng.normal(0.0, m.noise_pos_m, size=(n, 3))
    if m.noise_rot_rad > 0:
        quat = world_mod._perturb(quat, self.rng.normal(0.0, m.noise_rot_rad, size=(n, 3)))
    valid = np.ones(n, dtype=bool)
    if m.dropout_prob > 0:
        valid &= self.rng.random(n) >= m.dropout_prob
    for body, t0, t1 in m.outages:
        valid &= ~((self._body_ids == body) & (t0 <= t) & (t < t1))
    bodies = tuple(
        RigidBodyPose(
            int(self._body_ids[k]),
            (float(pos[k, 0]), float(pos[k, 1]), float(pos[k, 2])),
            (float(quat[k, 0]), float(quat[k, 1]), float(quat[k, 2]), float(quat[k, 3])),
            bool(valid[k]),
            0.0,
            self.specs[k].name,
        )
        for k in range(n)
    )
    self._frame_no += 1
    self.frames_sampled += 1
    self._pending.append(MocapFrame(t + m.latency_s, self._frame_no, bodies, m.latency_s))


class LibraryMcapWriter:
    """:class:`ground_station.runlog.McapWriter`'s interface on the ``mcap`` package's own ``Writer``."""

    def __init__(self, stream: IO[bytes], chunk_size: int = runlog.DEFAULT_CHUNK_SIZE) -> None:
        self._writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.NONE)

    def start(self, profile: str = "", library: str = runlog.LIBRARY) -> None:
        """Write the magic and the header."""
        self._writer.start(profile=profile, library=library)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema; returns its id."""
        sid: int = self._writer.register_schema(name=name, encoding=encoding, data=data)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        """Add a channel; returns its id."""
        cid: int = self._writer.register_channel(topic=topic, message_encoding=message_encoding, schema_id=schema_id)
        return cid

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes, publish_time_ns: int) -> None:
        """Add one message (times in ns)."""
        self._writer.add_message(channel_id, log_time=log_time_ns, data=data, publish_time=publish_time_ns)

    def finish(self) -> None:
        """Write the summary and the footer."""
        self._writer.finish()


class LegacyRunLog(runlog.RunLog):
    """:class:`ground_station.runlog.RunLog` as it was: ``json.dumps`` per message, ``mcap.writer.Writer``."""

    def __init__(
        self, run_dir: Path, mcap: bool = True, chunk_size: int = runlog.DEFAULT_CHUNK_SIZE, **kwargs: Any
    ) -> None:
        super().__init__(run_dir, mcap=False, chunk_size=chunk_size, **kwargs)
        self._legacy_file: IO[bytes] | None = None
        if mcap:
            f = open(run_dir / "log.mcap", "wb")  # noqa: SIM115 - closed in close()
            writer = LibraryMcapWriter(f, chunk_size=chunk_size)
            writer.start(profile="", library=runlog.LIBRARY)
            self._legacy_file = f
            self._writer = writer  # type: ignore[assignment]

    def close(self) -> None:
        """Finish the MCAP file and close it (and the event journal)."""
        super().close()
        if self._legacy_file is not None:
            self._legacy_file.close()
            self._legacy_file = None

    def log(self, topic: str, schema: str, t_s: float, payload: dict[str, Any]) -> None:
        """Log ``payload`` encoded by ``json.dumps``."""
        self.log_bytes(topic, schema, t_s, json.dumps(payload).encode())

    def pose(self, vehicle: str, t_s: float, pos: tuple[float, ...], quat_xyzw: tuple[float, ...]) -> None:
        """Log a pose as a nested dict through ``json.dumps``."""
        self.log(
            f"/pose/{vehicle}",
            "foxglove.PoseInFrame",
            t_s,
            {
                "timestamp": runlog._stamp(t_s),
                "frame_id": "world",
                "pose": {
                    "position": dict(zip("xyz", pos, strict=True)),
                    "orientation": dict(zip("xyzw", quat_xyzw, strict=True)),
                },
            },
        )


@contextmanager
def scalar_paths(enabled: bool) -> Iterator[None]:
    """Within the block, allow (``True``: the defaults) or forbid (``False``) the plain-float code paths.

    The backends and the tracker choose their path at construction: build them inside the block.
    """
    classes: tuple[type[Any], ...] = (QuadrotorBackend, UnicycleBackend, PoseTracker)
    saved = [c.scalar_max_n for c in classes]
    try:
        if not enabled:
            for c in classes:
                c.scalar_max_n = 0
        yield
    finally:
        for c, v in zip(classes, saved, strict=True):
            c.scalar_max_n = v


@contextmanager
def naive_mode() -> Iterator[None]:
    """Within the block, every optimisation of issue 6 in the simulator, the estimator and the log is undone.

    Physics, estimator: numpy paths only, one physics step at a time; mocap: :func:`legacy_sample_mocap`;
    log: :class:`LegacyRunLog`. Runners built inside the block use them throughout.
    """
    saved: list[tuple[Any, str, Any]] = [
        (SimWorld, "advance", SimWorld.advance),
        (runner_mod, "RunLog", runner_mod.RunLog),
    ]
    try:
        SimWorld.advance = legacy_advance  # type: ignore[method-assign]
        runner_mod.RunLog = LegacyRunLog  # type: ignore[misc,assignment]
        with scalar_paths(False):
            yield
    finally:
        for obj, name, value in saved:
            setattr(obj, name, value)
