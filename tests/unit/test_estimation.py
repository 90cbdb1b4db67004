"""The pose tracker: its compiled update against the numpy one, and what the filter does."""

from __future__ import annotations

import numpy as np
import pytest

from ground_station.estimation import PoseTracker
from ground_station.messages import MocapFrame, RigidBodyPose
from sim_backends.quadrotor import euler_to_quat_xyzw


def _quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    q = euler_to_quat_xyzw(np.array([roll, pitch, yaw])).tolist()
    return (q[0], q[1], q[2], q[3])


def _frame(t: float, bodies: list[tuple[int, tuple[float, float, float], tuple[float, ...], bool]]) -> MocapFrame:
    poses = tuple(RigidBodyPose(b, p, q, ok, 0.0, f"b{b}") for b, p, q, ok in bodies)  # type: ignore[arg-type]
    return MocapFrame(t + 0.004, int(t * 1000), poses, 0.004)


def _tracker(ids: list[int], compiled: bool, monkeypatch: pytest.MonkeyPatch) -> PoseTracker:
    monkeypatch.setattr(PoseTracker, "scalar_max_n", 1000 if compiled else 0)
    return PoseTracker(ids, alpha=0.6, beta=0.2)


def test_compiled_and_numpy_updates_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """Random frames with dropouts, unknown ids, yaw crossing ±π and gaps longer than the reset gap:
    both paths hold the same state (to rounding) after every frame."""
    rng = np.random.default_rng(7)
    ids = [3, 1, 8, 5]
    a, b = _tracker(ids, True, monkeypatch), _tracker(ids, False, monkeypatch)
    t = 0.0
    for step in range(400):
        t += 0.3 if step in (120, 121, 300) else 0.005  # long gaps reset every body
        bodies = []
        for k, body in enumerate([*ids, 42]):  # 42 is not tracked
            yaw = 3.1 + 0.02 * step + k  # wraps past π
            pos = (float(rng.normal()), float(rng.normal()), abs(float(rng.normal())))
            q = _quat(0.1 * float(rng.normal()), 0.1 * float(rng.normal()), yaw)
            bodies.append((body, pos, q, bool(rng.random() > 0.15)))
        frame = _frame(t, bodies)
        a.update(frame)
        b.update(frame)
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.v, b.v, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(a.t_meas, b.t_meas)
        np.testing.assert_array_equal(a.seen, b.seen)
    assert a.all_seen() and b.all_seen()


@pytest.mark.parametrize("compiled", [True, False])
def test_tracker_follows_constant_velocity_and_resets_after_a_gap(
    compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    tr = _tracker([1, 2], compiled, monkeypatch)
    assert not tr.all_seen() and not tr.estimate(1, 0.0).valid
    vel = (0.5, -0.2, 0.1)
    t = 0.0
    for _ in range(400):
        t += 0.005
        pos = (vel[0] * t, vel[1] * t, 1.0 + vel[2] * t)
        tr.update(_frame(t, [(1, pos, _quat(0.0, 0.0, 0.3), True), (2, (0.0, 0.0, 0.0), _quat(0, 0, 0), False)]))
    e = tr.estimate(1, t + 0.004)
    assert e.valid and e.age_s == pytest.approx(0.004)
    assert e.pos_m == pytest.approx((vel[0] * t, vel[1] * t, 1.0 + vel[2] * t), abs=1e-9)
    assert e.vel_mps == pytest.approx(vel, abs=1e-6)
    assert e.euler_rad == pytest.approx((0.0, 0.0, 0.3), abs=1e-12)
    assert not tr.all_seen() and not tr.estimate(2, t).valid  # body 2 never had a valid pose
    # after more than the reset gap the next measurement is taken as it is, velocity zero
    t += 1.0
    after_gap = [(1, (5.0, 5.0, 0.0), _quat(0.0, 0.0, -2.0), True), (2, (1.0, 2.0, 0.0), _quat(0, 0, 0), True)]
    tr.update(_frame(t, after_gap))
    e = tr.estimate(1, t)
    assert e.pos_m == (5.0, 5.0, 0.0) and e.vel_mps == (0.0, 0.0, 0.0)
    assert e.euler_rad[2] == pytest.approx(-2.0, abs=1e-12)
    assert tr.all_seen()
    pos, v, yaw = tr.planar([2, 1])
    np.testing.assert_allclose(pos, [[1.0, 2.0], [5.0, 5.0]])
    np.testing.assert_allclose(v, 0.0)
    np.testing.assert_allclose(yaw, [0.0, -2.0], atol=1e-12)
