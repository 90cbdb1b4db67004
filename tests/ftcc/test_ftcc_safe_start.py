"""Unsafe starts are refused: ground robots closer than their safety distance before anything moves."""

from __future__ import annotations

from pathlib import Path

import pytest

from ground_station.cli import main
from ground_station.config import ConfigError, load_config

PAPER = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_nominal.yaml"


def issues_of(overrides: list[str]) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as ei:
        load_config(PAPER, overrides)
    return ei.value.issues


def test_start_inside_the_safety_distance_is_refused_naming_both_robots() -> None:
    # f1 starts at (-1.1, 0.98); f2 moved to (-1.1, 0.70): 0.28 m apart, safety distance 0.2 + 0.2 m
    ((path, msg),) = issues_of(["vehicles.f2.initial_pose.y_m=0.70"])
    assert path == "vehicles[2].initial_pose"
    assert "'f2' starts 0.280 m from 'f1' (vehicles[1])" in msg and "0.400 m" in msg


def test_robots_on_top_of_each_other_and_larger_radii() -> None:
    ((path, msg),) = issues_of(["vehicles.f2.initial_pose.x_m=-1.1", "vehicles.f2.initial_pose.y_m=0.98"])
    assert path == "vehicles[2].initial_pose" and "starts 0.000 m from 'f1'" in msg
    # 0.98 m apart is fine with 0.2 m radii, not with 0.5 m ones (1.0 m)
    load_config(PAPER)
    ((_, msg),) = issues_of(["vehicles.f1.limits.safety_radius_m=0.5", "vehicles.f2.limits.safety_radius_m=0.5"])
    assert "0.980 m" in msg and "1.000 m" in msg


def test_a_disabled_robot_is_not_checked() -> None:
    load_config(PAPER, ["vehicles.f2.initial_pose.y_m=0.70", "vehicles.f2.enabled=false"])


def test_validate_and_run_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = ["--set", "vehicles.f2.initial_pose.y_m=0.70"]
    assert main(["validate", str(PAPER), *bad]) == 2
    assert "'f2' starts 0.280 m from 'f1'" in capsys.readouterr().err
    assert main(["run", str(PAPER), "--out", str(tmp_path / "run"), *bad]) == 2
    assert not (tmp_path / "run").exists()  # refused before anything started
