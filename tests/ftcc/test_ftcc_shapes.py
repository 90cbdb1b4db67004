"""Formation shape library and slot geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground_station.ftcc.shapes import (
    DEFAULT_SHAPES,
    ShapeLibrary,
    Slot,
    generic_shape,
    min_slot_spacing_m,
    path_clearances_m,
    rotated,
    slot_accelerations,
    slot_positions,
    slot_velocities,
)


def test_paper_shapes_exact() -> None:
    lib = ShapeLibrary()
    assert lib.shape(2) == (Slot(0.75, 120.0), Slot(0.75, 240.0))
    assert lib.shape(1) == (Slot(0.75, 90.0),)


@pytest.mark.parametrize("n", range(1, 13))
def test_every_count_has_a_valid_shape(n: int) -> None:
    shape = ShapeLibrary().shape(n)
    assert len(shape) == n
    assert all(s.distance_m > 0 for s in shape)
    assert min_slot_spacing_m(shape) >= 0.4
    if n > 6:
        assert n not in DEFAULT_SHAPES
        assert min_slot_spacing_m(shape) >= 0.75 - 1e-9


def test_hexagon_for_six() -> None:
    shape = ShapeLibrary().shape(6)
    angles = sorted(s.angle_deg for s in shape)
    assert np.allclose(np.diff(angles), 60.0)
    assert all(0.75 <= s.distance_m <= 1.0 for s in shape)


def test_generic_rule_matches_paper_for_two() -> None:
    g = generic_shape(2, base_distance_m=0.75, min_spacing_m=0.0)
    assert g == (Slot(0.75, 120.0), Slot(0.75, 240.0))


def test_slot_angle_normalised() -> None:
    assert Slot(1.0, -90.0) == Slot(1.0, 270.0)
    assert Slot(1.0, 450.0).angle_deg == pytest.approx(90.0)


@pytest.mark.parametrize("bad", [0.0, -0.1, math.nan, math.inf])
def test_slot_rejects_bad_distance(bad: float) -> None:
    with pytest.raises(ValueError):
        Slot(bad, 0.0)


def test_slot_positions_ccw_from_heading() -> None:
    # Leader heading +y (90°): a slot at 90° CCW from the heading lies along −x.
    pos = slot_positions((Slot(0.75, 90.0), Slot(0.5, 0.0)), (1.0, 2.0), math.pi / 2)
    assert pos.shape == (2, 2)
    assert np.allclose(pos[0], [1.0 - 0.75, 2.0])
    assert np.allclose(pos[1], [1.0, 2.5])


def test_slot_velocity_and_acceleration_match_finite_differences() -> None:
    shape = ShapeLibrary().shape(4)
    omega, alpha = 0.4, 0.1
    vel_l, acc_l = np.array([0.2, -0.1]), np.array([0.05, 0.02])

    def leader(t: float) -> tuple[np.ndarray, float]:
        return np.array([0.3, 0.1]) + vel_l * t + 0.5 * acc_l * t * t, 0.2 + omega * t + 0.5 * alpha * t * t

    t, h = 1.3, 1e-4
    p = [slot_positions(shape, *leader(t + k * h)) for k in (-1, 0, 1)]
    fd_vel = (p[2] - p[0]) / (2 * h)
    fd_acc = (p[2] - 2 * p[1] + p[0]) / (h * h)
    psi = leader(t)[1]
    v = slot_velocities(shape, vel_l + acc_l * t, psi, omega + alpha * t)
    a = slot_accelerations(shape, acc_l, psi, omega + alpha * t, alpha)
    assert np.allclose(v, fd_vel, atol=1e-6)
    assert np.allclose(a, fd_acc, atol=1e-4)


def test_library_from_config_overrides_and_falls_back() -> None:
    lib = ShapeLibrary.from_config({"2": [[1.0, 100.0], [1.0, 260.0]], 3: [[1, 90], [1, 180], [1, 270]]})
    assert lib.shape(2) == (Slot(1.0, 100.0), Slot(1.0, 260.0))
    assert lib.shape(3)[1] == Slot(1.0, 180.0)
    assert lib.shape(1) == DEFAULT_SHAPES[1]
    assert len(lib(9)) == 9


@pytest.mark.parametrize(
    "config",
    [
        {2: [[0.75, 120.0]]},  # count does not match n
        {1: [[0.0, 90.0]]},  # distance not > 0
        {1: [[-1.0, 90.0]]},
        {"two": [[1.0, 90.0]]},  # not a count
        {0: []},
        {1: [[1.0, 90.0, 3.0]]},  # not a pair
        {2: [[0.75, 120.0], [0.75, 125.0]]},  # slots closer than min_slot_spacing_m
        {1: [[math.nan, 90.0]]},
    ],
)
def test_library_rejects_bad_config(config: dict) -> None:
    with pytest.raises(ValueError):
        ShapeLibrary.from_config(config)


def test_rotated_and_path_clearances() -> None:
    shape = DEFAULT_SHAPES[2]  # (0.75, 120°), (0.75, 240°)
    assert rotated(shape, 30.0) == (Slot(0.75, 150.0), Slot(0.75, 270.0))
    stopped = np.array([[0.0, -0.75]])  # at the 270° slot, leader at the origin heading +x
    here = np.zeros((1, 2))
    assert path_clearances_m(shape, here, 0.0, stopped) == pytest.approx([2 * 0.75 * math.sin(math.radians(15))])
    assert path_clearances_m(rotated(shape, 30.0), here, 0.0, stopped) == pytest.approx([0.0], abs=1e-12)
    # a robot stopped 0.2 m ahead of the 240° slot: clear now, but the leader flying 0.4 m along +x
    # sweeps that slot past it, 0.10 m away
    ahead = np.array([[-0.375 + 0.2, -0.75]])
    path = np.stack([np.linspace(0.0, 0.4, 41), np.zeros(41)], axis=1)
    c = path_clearances_m(shape, path, 0.0, ahead)
    assert c.shape == (41,) and c[0] > 0.2
    assert c.min() == pytest.approx(0.75 - 0.75 * math.sin(math.radians(60)))
    assert np.all(path_clearances_m(shape, path, 0.0, np.zeros((0, 2))) == math.inf)
