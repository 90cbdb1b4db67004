"""The Monte-Carlo campaign tool runs end to end on a tiny campaign (no timing asserted)."""

from __future__ import annotations

from pathlib import Path

from tools.campaign import drawn_scenario, markdown, report, run_one, scenario


def test_scenarios_are_seeded_and_valid() -> None:
    from ground_station.config import load_config_dict

    a, b = scenario(1003), scenario(1003)
    assert a == b
    cfg = load_config_dict(a)
    assert 2 <= len(cfg.followers) <= 6 and cfg.simulation.faults


def test_unsafe_starts_are_drawn_again() -> None:
    # seed 1052's first draw put f2 and f3 0.398 m apart (safety distance 0.4 m): drawn again, once
    raw, redrawn = drawn_scenario(1052)
    assert redrawn == 1 and raw == scenario(1052)
    assert drawn_scenario(1003)[1] == 0


def test_one_run_and_the_report(tmp_path: Path) -> None:
    res = [run_one((1001, "cbf", 26.0))]
    rep = report(res)
    assert rep["cbf"]["scenarios"] == 1
    assert res[0]["min_separation_m"] is not None and isinstance(res[0]["collision"], bool)
    page = markdown(rep, "python -m tools.campaign --scenarios 1", 1.0, 1)
    assert "| cbf | 1 |" in page
    assert rep["cbf"]["starts_redrawn"] == {"scenarios": 0, "draws": 0} and "drawn again" in page
