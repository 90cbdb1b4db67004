"""Replay reproduces a recorded lockstep run's commands exactly, and notices a controller change."""

from __future__ import annotations

from pathlib import Path

import pytest

from ground_station.cli import main
from ground_station.replay import ReplayError, replay

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


@pytest.mark.slow
def test_replay_reproduces_commands_exactly_and_detects_changes(tmp_path: Path) -> None:
    run = tmp_path / "run"
    # a fault at 8 s so that the replay also re-takes the supervisor's decision and the stop command
    rc = main(["run", str(EXP / "paper_case1_severe.yaml"), "--out", str(run), "-q",
               "--set", "duration_s=14", "--set", "outputs.figures=false",
               "--set", "simulation.faults=[{t_s: 8.0, vehicle: f2, gamma: [0.0, 0.9]}]"])  # fmt: skip
    assert rc == 0
    rep = replay(run)
    assert rep["identical"], rep["first_differences"]
    assert rep["ticks"] == 14 * 200
    for v in ("leader", "f1", "f2"):
        assert rep["vehicles"][v]["differing"] == 0 and rep["vehicles"][v]["replayed"] > 100
    # f2 was removed: its stop(fault) command was recomputed, then nothing more was sent to it
    assert rep["vehicles"]["f2"]["replayed"] < rep["vehicles"]["f1"]["replayed"]
    changed = replay(run, overrides=["controller.mpc.q_pos=20"])
    assert not changed["identical"] and changed["vehicles"]["f1"]["differing"] > 0
    assert changed["vehicles"]["leader"]["differing"] == 0  # the UAV controller did not change
    assert main(["replay", str(run)]) == 0
    assert main(["replay", str(run), "--set", "controller.mpc.q_pos=20"]) == 1


def test_replay_refuses_a_directory_without_a_recording(tmp_path: Path) -> None:
    with pytest.raises(ReplayError, match=r"config\.json"):
        replay(tmp_path)


def test_replay_refuses_a_corrupt_config_with_a_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "config.json").write_text("{not json")
    (tmp_path / "log.mcap").write_bytes(b"")
    with pytest.raises(ReplayError, match=r"config\.json: not the run's config"):
        replay(tmp_path)
    assert main(["replay", str(tmp_path)]) == 2
    assert "not the run's config" in capsys.readouterr().err


def test_out_of_range_ports_and_tolerances_are_usage_errors(tmp_path: Path) -> None:
    for argv in (["--view", "70000"], ["--view", "-5"], ["--tolerance", "-1"], ["--tolerance", "nan"]):
        with pytest.raises(SystemExit) as exc:
            main(["replay", str(tmp_path), *argv])
        assert exc.value.code == 2, argv


def test_replay_view_options_are_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path), "--rate", "5"]) == 2
    assert "--rate and --no-wait go with --view" in capsys.readouterr().err
    assert main(["replay", str(tmp_path), "--view", "0", "--rate", "max"]) == 2  # refused before serving
    err = capsys.readouterr().err
    assert "config.json: missing" in err and "ws://" not in err
    for bad in ("0", "-2", "fast", "inf"):
        with pytest.raises(SystemExit):
            main(["replay", str(tmp_path), "--view", "0", "--rate", bad])
        assert "expected a speed factor > 0" in capsys.readouterr().err


def test_operator_commands_are_replayed_at_their_ticks(tmp_path: Path) -> None:
    """pause, resume and land (from ``ctl`` or the keys) change the commands: the replay applies them
    where the run did, and stays exact."""
    from ground_station.config import load_config
    from ground_station.control_channel import OperatorCommand
    from ground_station.replay import replay
    from ground_station.runner import ExperimentRunner

    cfg = load_config(EXP / "paper_nominal.yaml", ["duration_s=30", "outputs.figures=false", "outputs.report=false"])
    runner = ExperimentRunner(cfg, tmp_path / "run")
    assert runner.world is not None
    world, advance = runner.world, runner.world.advance
    plan = {1600: "pause", 2400: "resume", 3200: "land"}  # ticks (200 Hz): 8 s, 12 s, 16 s
    ticks = {"k": 0}

    def advance_and_command(n: int) -> None:
        advance(n)
        ticks["k"] += 1
        if ticks["k"] in plan:
            runner.operator_queue.append(OperatorCommand(plan[ticks["k"]]))

    world.advance = advance_and_command  # type: ignore[method-assign]
    summary = runner.run()
    assert [e["cmd"] for e in summary["events"] if e["type"] == "operator_command"] == ["pause", "resume", "land"]
    landed = next(e for e in summary["events"] if e["type"] == "landed")
    assert landed["message"] == "landed on operator request" and landed["t_s"] < 30.0
    rep = replay(tmp_path / "run", rate=None)
    assert rep["identical"] and rep["first_differences"] == [], rep
    assert rep["vehicles"]["leader"]["replayed"] > 3000
