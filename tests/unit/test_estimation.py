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


def test_compiled_and_numpy_gates_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stream of small steps with outliers (position jumps, a turned orientation) and long gaps: both
    paths refuse the same measurements and hold the same state."""
    rng = np.random.default_rng(11)
    ids = [3, 1, 8]
    trackers = []
    for compiled in (True, False):
        monkeypatch.setattr(PoseTracker, "scalar_max_n", 1000 if compiled else 0)
        trackers.append(PoseTracker(ids, alpha=0.6, beta=0.2, gate_m=0.3, gate_rad=np.radians(30)))
    a, b = trackers
    t = 0.0
    for step in range(600):
        t += 0.3 if step in (200, 450) else 0.005
        bodies = []
        for k, body in enumerate(ids):
            pos = [0.001 * step + 0.0005 * float(rng.normal()), 0.2 * k, 1.0]
            yaw = 0.3 + 0.001 * step
            if rng.random() < 0.05:
                pos[k % 3] += 1.0  # a swapped marker: 1 m off for a frame
            if rng.random() < 0.03:
                yaw += np.pi  # the body solved turned around
            bodies.append((body, (pos[0], pos[1], pos[2]), _quat(0.0, 0.0, yaw), True))
        frame = _frame(t, bodies)
        a.update(frame)
        b.update(frame)
        assert a.last_rejected == b.last_rejected
        np.testing.assert_array_equal(a.rejected, b.rejected)
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.v, b.v, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(a.t_meas, b.t_meas)
    assert a.rejected.sum() > 40  # ≈ 8 % of 1800 measurements


@pytest.mark.parametrize("compiled", [True, False])
def test_an_outlier_is_refused_and_a_real_move_taken_after_the_reset_gap(
    compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(PoseTracker, "scalar_max_n", 1000 if compiled else 0)
    tr = PoseTracker([1], alpha=0.6, beta=0.2, gate_m=0.3, gate_rad=np.radians(30))
    q0 = _quat(0.0, 0.0, 0.5)
    t = 0.0
    for _ in range(100):
        t += 0.005
        tr.update(_frame(t, [(1, (0.1, 0.2, 1.0), q0, True)]))
    before = (tr.x.copy(), tr.v.copy(), tr.t_meas.copy())
    # one frame 1 m off, one turned by 40°: refused, nothing changes, counted
    tr.update(_frame(t + 0.005, [(1, (1.1, 0.2, 1.0), q0, True)]))
    assert tr.last_rejected == 1 and tr.rejected.tolist() == [1]
    tr.update(_frame(t + 0.010, [(1, (0.1, 0.2, 1.0), _quat(0.0, 0.0, 0.5 + np.radians(40)), True)]))
    assert tr.rejected.tolist() == [2]
    np.testing.assert_array_equal(tr.x, before[0])
    np.testing.assert_array_equal(tr.v, before[1])
    np.testing.assert_array_equal(tr.t_meas, before[2])  # it ages as if unseen
    # within the gate again: taken
    tr.update(_frame(t + 0.015, [(1, (0.12, 0.2, 1.0), q0, True)]))
    assert tr.last_rejected == 0 and tr.t_meas[0] == pytest.approx(t + 0.015)
    t += 0.015
    # the body really moved (re-solved 0.8 m away): refused for 0.25 s, then taken as it is
    moved = (0.9, 0.2, 1.0)
    k = 0
    while True:
        k += 1
        tr.update(_frame(t + 0.005 * k, [(1, moved, q0, True)]))
        if tr.last_rejected == 0:
            break
    assert 0.25 < 0.005 * k <= 0.255
    assert tr.estimate(1, t + 0.005 * k).pos_m == moved and tr.v[0].tolist() == [0.0] * 6
    # no gate: the same jump is filtered in
    monkeypatch.setattr(PoseTracker, "scalar_max_n", 1000 if compiled else 0)
    open_tr = PoseTracker([1], alpha=0.6, beta=0.2)
    for j in range(3):
        open_tr.update(_frame(0.005 * j, [(1, (0.1, 0.2, 1.0), q0, True)]))
    open_tr.update(_frame(0.015, [(1, (1.1, 0.2, 1.0), q0, True)]))
    assert open_tr.rejected.tolist() == [0] and open_tr.x[0, 0] == pytest.approx(0.1 + 0.6 * 1.0)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_measurement_that_is_not_finite_is_refused_even_at_a_first_sighting(
    compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A NaN or infinity (a broken stream or log) never enters the state, not even the reset of a first
    sighting or of a long gap (no gate applies there); it counts as a refused measurement."""
    nan, inf = float("nan"), float("inf")
    monkeypatch.setattr(PoseTracker, "scalar_max_n", 1000 if compiled else 0)
    tr = PoseTracker([1, 2], alpha=0.6, beta=0.2)  # no gate at all: only the finiteness check refuses
    q0 = _quat(0.0, 0.0, 0.5)
    tr.update(_frame(0.0, [(1, (nan, 0.2, 1.0), q0, True), (2, (0.5, 0.5, 0.0), (0.0, 0.0, inf, 1.0), True)]))
    assert tr.last_rejected == 2 and tr.rejected.tolist() == [1, 1]
    assert not tr.seen.any() and not tr.all_seen()  # nothing may move on it
    t = 0.0
    for _ in range(10):
        t += 0.005
        tr.update(_frame(t, [(1, (0.1, 0.2, 1.0), q0, True), (2, (0.5, 0.5, 0.0), q0, True)]))
    before = tr.x.copy()
    tr.update(_frame(t + 0.005, [(1, (0.1, nan, 1.0), q0, True), (2, (0.5, 0.5, 0.0), q0, True)]))
    assert tr.last_rejected == 1 and tr.rejected.tolist() == [2, 1]
    np.testing.assert_array_equal(tr.x[0], before[0])  # body 1 unchanged, body 2 corrected
    # after the reset gap, with no accepted measurement since: still refused, never reset to NaN
    tr.update(_frame(t + 1.0, [(1, (nan, nan, nan), q0, True)]))
    assert np.isfinite(tr.x).all() and np.isfinite(tr.v).all()
    assert tr.rejected.tolist() == [3, 1]
