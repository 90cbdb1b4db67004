"""Stops are confirmed end to end: a vehicle answers each stop with a StopAck; a stop still unconfirmed
when its repeats end is reported to the operator (``stop_unconfirmed``, level 4)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from test_stop_repeats import EXP, SEVERE, _removal_time, _spy_stops

from ground_station.config import load_config
from ground_station.messages import StopAck
from ground_station.runner import ExperimentRunner


def _mute_stop_acks(runner: ExperimentRunner, vehicle: str) -> list[StopAck]:
    """``vehicle``'s simulated end obeys its stops but never confirms them (returns what it withheld)."""
    world = runner.world
    assert world is not None
    withheld: list[StopAck] = []
    for s, port, _ob in world._vehicle_ends:
        if s.name == vehicle:
            orig = port.send

            def send(msg: Any, orig: Any = orig) -> None:
                if isinstance(msg, StopAck):
                    withheld.append(msg)
                    return
                orig(msg)

            port.send = send
    return withheld


def _events(summary: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [e for e in summary["events"] if e["type"] == kind]


def test_every_stop_is_confirmed_by_its_vehicle(tmp_path: Path) -> None:
    summary = ExperimentRunner(load_config(EXP / "paper_case1_severe.yaml", SEVERE), tmp_path).run()
    t0 = _removal_time(summary, "f2")
    confirmed = _events(summary, "stop_confirmed")
    # f2's removal (reason fault): confirmed at the next tick (5 ms); then every vehicle's exit stop
    first = confirmed[0]
    assert (first["vehicle"], first["reason"], first["after_s"]) == ("f2", "fault", 0.005)
    assert first["t_s"] == round(t0 + 0.005, 6)
    assert sorted(e["vehicle"] for e in confirmed[1:]) == ["f1", "f2", "leader"]
    assert all(e["reason"] == "exit" for e in confirmed[1:])
    assert not _events(summary, "stop_unconfirmed")
    assert summary["stops"]["f2"] == {"stops": 2, "confirmed": 2, "unconfirmed": 0, "max_after_s": 0.005}
    assert summary["stops"]["leader"]["confirmed"] == summary["stops"]["leader"]["stops"] == 1


def test_a_lost_first_stop_is_confirmed_by_its_repeat(tmp_path: Path) -> None:
    runner = ExperimentRunner(load_config(EXP / "paper_case1_severe.yaml", SEVERE), tmp_path)
    _spy_stops(runner, drop_first_to="f2")
    summary = runner.run()
    first = _events(summary, "stop_confirmed")[0]
    assert (first["vehicle"], first["reason"]) == ("f2", "fault")
    assert first["after_s"] == 0.025  # the first repeat, one control period later, read at the next tick


def test_a_stop_the_vehicle_never_confirms_is_reported_when_its_repeats_end(tmp_path: Path) -> None:
    runner = ExperimentRunner(load_config(EXP / "paper_case1_severe.yaml", SEVERE), tmp_path)
    withheld = _mute_stop_acks(runner, "f2")
    summary = runner.run()
    t0 = _removal_time(summary, "f2")
    (fault, exit_) = _events(summary, "stop_unconfirmed")
    assert (fault["vehicle"], fault["reason"], fault["level"]) == ("f2", "fault", 4)
    # reported with the last repeat, 13 control periods after the decision
    assert fault["t_s"] == round(t0 + 0.26, 6) and fault["since_s"] == 0.26
    assert (exit_["vehicle"], exit_["reason"]) == ("f2", "exit")  # the end's stop: reported at the exit
    assert summary["stops"]["f2"] == {"stops": 2, "confirmed": 0, "unconfirmed": 2}
    assert {e["vehicle"] for e in _events(summary, "stop_confirmed")} == {"leader", "f1"}
    assert len(withheld) == 1 + 13 + 1  # it did receive them all: the stop, its repeats, the end's


def test_without_repeats_a_stop_is_awaited_one_control_period(tmp_path: Path) -> None:
    cfg = load_config(EXP / "paper_case1_severe.yaml", [*SEVERE, "safety.stop_repeat_s=0"])
    summary = ExperimentRunner(cfg, tmp_path / "a").run()
    assert not _events(summary, "stop_unconfirmed")
    assert summary["stops"]["f2"]["confirmed"] == 2
    muted = ExperimentRunner(cfg, tmp_path / "b")
    _mute_stop_acks(muted, "f2")
    summary = muted.run()
    t0 = _removal_time(summary, "f2")
    fault = _events(summary, "stop_unconfirmed")[0]
    assert fault["reason"] == "fault" and fault["t_s"] == round(t0 + 0.02, 6)  # at the next control tick
