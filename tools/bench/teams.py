"""Experiment configs for benchmarks: one leader quadrotor and ``n`` follower ground robots.

The followers take the library shape for their count (:func:`ground_station.ftcc.shapes.generic_shape`
beyond six: a circle wide enough that neighbouring slots are 0.75 m apart) and start near their slots,
displaced at random; the leader takes off and flies a slow circle. The dict is validated by the
normal config loader (:func:`ground_station.config.load_config_dict`), as in :mod:`tools.campaign`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ground_station.config import ExperimentConfig, load_config_dict


def team_config_dict(
    n_followers: int,
    duration_s: float = 10.0,
    seed: int = 1,
    *,
    mcap: bool = True,
    codec: str = "wire",
) -> dict[str, Any]:
    """A nominal (fault-free) lockstep experiment with ``n_followers`` ground robots, as a raw config dict.

    :param n_followers: number of follower UGVs (≥ 1).
    :param duration_s: simulated duration [s].
    :param seed: random seed (initial displacements and the simulated noise).
    :param mcap: write ``log.mcap`` (the program's default).
    :param codec: loopback wire codec (``wire``, ``mavlink`` or ``can``).
    """
    from ground_station.ftcc.shapes import DEFAULT_SHAPES, generic_shape

    if n_followers < 1:
        raise ValueError("n_followers must be >= 1")
    rng = np.random.default_rng(seed)
    shape = DEFAULT_SHAPES[n_followers] if n_followers in DEFAULT_SHAPES else generic_shape(n_followers)
    vehicles: list[dict[str, Any]] = [
        {
            "name": "leader",
            "kind": "uav",
            "rigid_body_id": 1,
            "transport": f"loopback://leader?codec={codec}",
            "initial_pose": {"x_m": 0.0, "y_m": 0.0},
        }
    ]
    followers: dict[str, dict[str, float]] = {}
    for j, slot in enumerate(shape):
        # displaced by up to ±0.1 m radially and ±0.05 m along the circle (an angle that shrinks with the
        # radius), so that neighbours at least 0.75 m apart start well outside their safety distance
        a = math.radians(slot.angle_deg) + float(rng.uniform(-0.05, 0.05)) / max(1.0, slot.distance_m)
        r = slot.distance_m + float(rng.uniform(-0.1, 0.1))
        name = f"f{j + 1}"
        vehicles.append(
            {
                "name": name,
                "kind": "ugv",
                "rigid_body_id": j + 2,
                "transport": f"loopback://{name}?codec={codec}",
                "initial_pose": {
                    "x_m": r * math.cos(a),
                    "y_m": r * math.sin(a),
                    "heading_deg": float(rng.uniform(-180.0, 180.0)),
                },
            }
        )
        followers[name] = {"distance_m": slot.distance_m, "angle_deg": slot.angle_deg}
    return {
        "version": 1,
        "experiment": f"bench_1p{n_followers}",
        "seed": seed,
        "duration_s": duration_s,
        "vehicles": vehicles,
        "formation": {"leader": "leader", "followers": followers},
        "trajectory": {
            "takeoff_height_m": 1.0,
            "takeoff_start_s": 0.5,
            "takeoff_duration_s": 3.0,
            "path_start_s": 4.0,
            "path": {"type": "circle", "center_m": [0.0, -0.5], "radius_m": 0.5, "speed_mps": 0.06, "laps": 1.0},
        },
        "controller": {"rate_hz": 50, "uav_inner_multiple": 4},
        "simulation": {
            "physics_rate_hz": 1000,
            "mocap": {"rate_hz": 200, "noise_pos_m": 0.0002, "noise_rot_deg": 0.05, "latency_s": 0.004},
        },
        "outputs": {"mcap": mcap, "figures": False},
    }


def team_config(n_followers: int, duration_s: float = 10.0, seed: int = 1, *, mcap: bool = True) -> ExperimentConfig:
    """:func:`team_config_dict`, validated into an :class:`~ground_station.config.ExperimentConfig`."""
    return load_config_dict(team_config_dict(n_followers, duration_s, seed, mcap=mcap), f"bench team 1+{n_followers}")
