"""The simulated mocap: the compiled sampler against the numpy one (same random draws, same frames)."""

from __future__ import annotations

import numpy as np
import pytest

import sim_backends.world as world_mod
from ground_station.clock import SimClock
from ground_station.messages import MocapFrame, RigidBodyPose
from sim_backends.fleet import world_from_config
from tools.bench.teams import team_config


def _frames(compiled: bool, monkeypatch: pytest.MonkeyPatch, n_followers: int) -> list[np.ndarray]:
    monkeypatch.setattr(world_mod, "_MOCAP_SCALAR_MAX_N", 1_000_000 if compiled else 0)
    cfg = team_config(n_followers, mcap=False)
    w = world_from_config(cfg, SimClock(1.0 / cfg.simulation.physics_rate_hz), {})
    assert w.quad is not None and w.ground is not None
    assert w.mocap.noise_pos_m > 0 and w.mocap.noise_rot_rad > 0  # both perturbations are drawn
    w.quad.set_pwm(0, [w.quad.params.hover_pwm * 1.05] * 4)  # the leader climbs and tilts a little
    w.ground.set_all_wheels(np.linspace(-8.0, 8.0, 2 * n_followers).reshape(n_followers, 2))
    out = []
    for _ in range(60):
        w.advance(5)
        for f in w.released_frames(w.clock.now()):
            out.append(np.array([(b.body_id, *b.pos_m, *b.quat_xyzw, b.tracking_valid) for b in f.bodies]))
    return out


@pytest.mark.parametrize("n_followers", [2, 6])
def test_compiled_and_numpy_samplers_give_the_same_frames(n_followers: int, monkeypatch: pytest.MonkeyPatch) -> None:
    a = _frames(True, monkeypatch, n_followers)
    b = _frames(False, monkeypatch, n_followers)
    assert len(a) == len(b) >= 50
    for fa, fb in zip(a, b, strict=True):
        assert fa.shape == (n_followers + 1, 9)
        np.testing.assert_array_equal(fa[:, 0], fb[:, 0])  # body ids in the same order
        np.testing.assert_allclose(fa[:, 1:], fb[:, 1:], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(fa[:, 4:8], axis=1), 1.0, atol=1e-12)  # unit quaternions
    # the frames move: the robots drive, the leader climbs (not one frame repeated)
    assert np.abs(a[-1][:, 1:4] - a[0][:, 1:4]).max() > 0.05


def test_frames_built_by_slots_equal_the_classes_own() -> None:
    poses = [[0.5, -1.0, 2.0, 0.0, 0.0, 0.6, 0.8], [0.0, 0.25, 0.0, 1.0, 0.0, 0.0, 0.0]]
    frame = world_mod._make_frame(1.25, 7, 0.004, [3, 9], poses, [True, False], ["a", "b"])
    expected = MocapFrame(
        1.25,
        7,
        (
            RigidBodyPose(3, (0.5, -1.0, 2.0), (0.0, 0.0, 0.6, 0.8), True, 0.0, "a"),
            RigidBodyPose(9, (0.0, 0.25, 0.0), (1.0, 0.0, 0.0, 0.0), False, 0.0, "b"),
        ),
        0.004,
    )
    assert frame == expected and repr(frame) == repr(expected) and hash(frame) == hash(expected)
    assert type(frame) is MocapFrame and all(type(b) is RigidBodyPose for b in frame.bodies)
