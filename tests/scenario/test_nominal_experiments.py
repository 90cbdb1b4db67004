"""Scenario tests: whole lockstep experiments, asserting on their results."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from ground_station.config import load_config
from ground_station.runner import ExperimentRunner

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


def run(name: str, out: Path, overrides: list[str] | None = None) -> tuple[dict[str, Any], ExperimentRunner]:
    cfg = load_config(EXP / name, overrides or [])
    runner = ExperimentRunner(cfg, out)
    return runner.run(), runner


def assert_converged(summary: dict[str, Any], pos_tol_m: float = 0.03, ang_tol_deg: float = 3.0) -> None:
    for name, f in summary["formation"].items():
        assert f["max_error_m_last_window"] < pos_tol_m, (name, f)
        assert f["max_angle_error_deg_last_window"] < ang_tol_deg, (name, f)


def assert_within_limits(summary: dict[str, Any], runner: ExperimentRunner) -> None:
    lo, hi = summary["uav"]["pwm_limits"]
    assert lo <= summary["uav"]["pwm_min_sent"] and summary["uav"]["pwm_max_sent"] <= hi
    for v in runner.cfg.vehicles:
        if v.kind == "ugv":
            assert summary["vehicles"][v.name]["max_abs_wheel_radps"] <= v.limits.wheel_speed_radps + 1e-9


@pytest.mark.slow
def test_paper_nominal_converges(tmp_path: Path) -> None:
    summary, runner = run("paper_nominal.yaml", tmp_path)
    assert_converged(summary)
    assert_within_limits(summary, runner)
    assert summary["uav"]["max_altitude_error_m_after_takeoff"] < 0.05
    safety = min(v.limits.safety_radius_m for v in runner.cfg.vehicles if v.kind == "ugv")
    assert summary["min_ground_separation_m"] > 2 * safety
    # every vehicle was told to stop at the end, and the simulated robots did stop
    assert set(runner.stop_sent) == {"leader", "f1", "f2"}
    assert runner.world is not None and runner.world.ground is not None
    assert abs(runner.world.ground.v_mps).max() == 0.0
    # outputs
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["formation"] == summary["formation"]
    for fig in ("trajectories", "formation_angle", "formation_dist", "velocities", "uav_altitude_pwm"):
        assert (tmp_path / "figures" / f"{fig}.png").stat().st_size > 10_000
    with open(tmp_path / "log.mcap", "rb") as fh:
        reader = make_reader(fh)
        topics = {ch.topic for ch in reader.get_summary().channels.values()}  # type: ignore[union-attr]
        schemas = {s.name for s in reader.get_summary().schemas.values()}  # type: ignore[union-attr]
        stats = reader.get_summary().statistics  # type: ignore[union-attr]
        # the summary's chunk indexes (packed while recording) locate every message of the file
        indexed = sum(1 for _ in reader.iter_messages(log_time_order=True))
    assert stats is not None and indexed == stats.message_count > 10_000
    assert {"/mocap", "/estimate", "/command/leader", "/command/f1", "/reference/f2", "/events"} <= topics
    assert {"foxglove.PoseInFrame", "foxglove.Log"} <= schemas
    # the formation angle of follower 1 starts near the paper's 140° (135° from the initial poses)
    first_angle = runner.series.form_angle["f1"][0]
    assert 130 < first_angle < 145


@pytest.mark.slow
def test_hexagon_team_converges(tmp_path: Path) -> None:
    summary, runner = run("hexagon_nominal.yaml", tmp_path)
    assert len(summary["formation"]) == 6
    assert_converged(summary)
    assert_within_limits(summary, runner)
    assert summary["uav"]["max_altitude_error_m_after_takeoff"] < 0.05
    assert summary["min_ground_separation_m"] > 0.4


def test_same_seed_same_numbers(tmp_path: Path) -> None:
    ov = ["duration_s=12", "outputs.figures=false", "outputs.mcap=false"]
    a, _ = run("paper_nominal.yaml", tmp_path / "a", ov)
    b, _ = run("paper_nominal.yaml", tmp_path / "b", ov)
    for key in ("vehicles", "formation", "min_ground_separation_m", "uav"):
        assert a[key] == b[key]
    c, _ = run("paper_nominal.yaml", tmp_path / "c", [*ov, "seed=99"])
    assert c["formation"] != a["formation"]  # the noise really comes from the seed
