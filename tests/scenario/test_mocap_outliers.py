"""A swapped or ghost marker for one mocap frame: the tracker's innovation gate refuses it, so the
leader does not lurch and the robots do not chase it; without the gate both do."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from test_geofence_runs import EXP, FAST, _events, _glitch

from ground_station.config import load_config
from ground_station.runner import ExperimentRunner


def _run(tmp_path: Path, overrides: list[str]) -> tuple[dict[str, Any], ExperimentRunner]:
    cfg = load_config(EXP / "paper_case1_severe.yaml", [*FAST, "duration_s=24", *overrides])
    runner = ExperimentRunner(cfg, tmp_path)
    # at 20 s, in the frame a control tick reads: the leader "seen" 1.2 m off, f1 1 m off
    glitched = _glitch(runner, 1, 20.005, (0.5, 0.5))
    _glitch(runner, 2, 20.005, (0.0, 2.0))
    summary = runner.run()
    assert glitched
    return summary, runner


def _leader_error_after(runner: ExperimentRunner, t0: float) -> float:
    t = np.asarray(runner.series.t)
    p, ref = np.asarray(runner.series.pos["leader"]), np.asarray(runner.series.ref["leader"])
    return float(np.linalg.norm(p[t > t0] - ref[t > t0][:, :3], axis=1).max())


def _path_after(runner: ExperimentRunner, name: str, t0: float) -> float:
    t = np.asarray(runner.series.t)
    p = np.asarray(runner.series.pos[name])[t > t0, :2]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def test_a_one_frame_outlier_is_refused(tmp_path: Path) -> None:
    summary, runner = _run(tmp_path / "gate", [])
    assert summary["mocap"]["outliers"] == {"leader": 1, "f1": 1, "f2": 0}
    ev = {e["vehicle"]: e for e in _events(summary, "mocap_outlier")}
    assert set(ev) == {"leader", "f1"} and ev["leader"]["outliers"] == 1 and ev["leader"]["level"] == 3
    assert _leader_error_after(runner, 19.9) < 0.005  # the UAV's true position stays on its reference
    assert _path_after(runner, "f1", 19.9) < 0.5  # f1 drives on as before (≈ 0.33 m in these 4 s)
    assert not _events(summary, "hold")


def test_without_the_gate_the_same_outlier_throws_the_team(tmp_path: Path) -> None:
    no_gate = ["controller.estimator.gate_m=null", "controller.estimator.gate_deg=null"]
    summary, runner = _run(tmp_path / "open", no_gate)
    assert summary["mocap"]["outliers"] == {"leader": 0, "f1": 0, "f2": 0}
    assert _leader_error_after(runner, 19.9) > 0.3  # the leader lurches towards the ghost
    assert _path_after(runner, "f1", 19.9) > 1.5  # and f1 chases its own
