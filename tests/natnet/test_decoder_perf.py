"""Decode speed (timeit, printed with -s) and the fast record constructor's equivalence."""

from __future__ import annotations

import dataclasses
import time
import timeit
from collections.abc import Callable

import pytest
from natnet_helpers import data, needs_data

from drivers.natnet.decoder import _fast_ctor, decode_frame
from drivers.natnet.messages import FrameOfData, NatNetVersion, RigidBody
from sim_backends.natnet_server import EncRigidBody, NatNetEncoder, SceneFrame


def per_call_us(fn: Callable[[], object], number: int = 2000, repeat: int = 5) -> float:
    """Best-of-``repeat`` CPU time per call (thread CPU time: other processes on the box do not count)."""
    timer = timeit.Timer(fn, timer=time.thread_time)
    return min(timer.repeat(number=number, repeat=repeat)) / number * 1e6


def test_fast_ctor_builds_equal_immutable_records() -> None:
    mk = _fast_ctor(RigidBody)
    args = (3, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 0.001, 1, ())
    a, b = mk(*args), RigidBody(*args)
    assert a == b and type(a) is RigidBody and hash(a) == hash(b)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.id = 4  # type: ignore[misc]
    fields = [f.name for f in dataclasses.fields(FrameOfData)]
    frame = _fast_ctor(FrameOfData)(*range(len(fields)))
    assert [getattr(frame, n) for n in fields] == list(range(len(fields)))


@needs_data
def test_decode_time_of_the_real_one_body_frame() -> None:
    blob = data("python_natnet/mocapframe_packet_v3.bin")  # 1 body, 5 legacy + 6 labelled markers
    v = NatNetVersion(3, 0)
    us = per_call_us(lambda: decode_frame(blob, v, 3312787.0))
    print(f"\nreal 3.0 one-body frame (336 B): {us:.1f} µs per decode")
    assert us < 100  # generous: shared CI machines; the measured value is in the report


@pytest.mark.parametrize("n_bodies", [1, 10, 50])
def test_decode_time_synthetic_frames(n_bodies: int) -> None:
    bodies = tuple(EncRigidBody(i, (0.1 * i, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0), 0.0001) for i in range(n_bodies))
    for version in ("3.1", "4.1"):
        blob = NatNetEncoder(version).frame(SceneFrame(frame_number=1, rigid_bodies=bodies))
        v = NatNetVersion.parse(version)
        us = per_call_us(lambda blob=blob, v=v: decode_frame(blob, v, 1e7))  # type: ignore[misc]
        print(f"\nsynthetic {version} frame, {n_bodies} bodies ({len(blob)} B): {us:.1f} µs per decode")
        assert us < 20 * n_bodies + 100
