"""Battery supervision: thresholds, the confirmation against voltage sag, the config's checks."""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest

from ground_station.battery import BatteryLimits, BatteryWatch
from ground_station.config import ConfigError, load_config
from ground_station.persistence import Persistence

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


def test_persistence_needs_the_condition_without_a_break() -> None:
    p = Persistence(0.5)
    assert not p.update("a", True, 1.0) and not p.update("a", True, 1.4)
    assert p.update("a", True, 1.5) and p.update("a", True, 1.6)
    assert not p.update("a", False, 1.7) and p.pending() == []
    assert not p.update("a", True, 1.8)  # a new stay: timed from 1.8
    assert Persistence(0.0).update("b", True, 3.0)


def test_low_once_then_critical_once_confirmed() -> None:
    w = BatteryWatch({"f1": BatteryLimits(11.1, 10.5, confirm_s=1.0)})
    assert w.observe("f1", 0.0, 12.4) is None
    assert w.observe("f1", 1.0, 11.0) == "low"
    assert w.observe("f1", 1.5, 10.9) is None  # said once
    # a sag under load shorter than confirm_s is not a flat battery
    assert w.observe("f1", 2.0, 10.2) is None and w.observe("f1", 2.5, 10.3) is None
    assert w.observe("f1", 3.0, 10.8) is None
    assert w.observe("f1", 4.0, 10.4) is None and w.observe("f1", 4.5, 10.4) is None
    assert w.observe("f1", 5.0, 10.4) == "critical"
    assert w.observe("f1", 5.5, 10.3) is None  # said once
    assert w.summary() == {"f1": {"last_v": 10.3, "min_v": 10.2, "low_at_s": 1.0, "critical_at_s": 5.0}}


def test_unwatched_vehicles_and_bad_readings_are_ignored() -> None:
    w = BatteryWatch({"f1": BatteryLimits(11.1, 10.5, confirm_s=0.0)})
    assert w.observe("f2", 0.0, 1.0) is None
    assert w.observe("f1", 0.0, math.nan) is None and w.observe("f1", 0.0, -math.inf) is None
    assert w.summary() == {}
    assert w.observe("f1", 1.0, 10.0) == "critical"  # below both at once: the critical one counts


@pytest.mark.parametrize(("warn", "crit", "confirm"), [(10.0, 10.5, 1.0), (10.5, 10.5, 1.0), (11.0, 0.0, 1.0)])
def test_limits_out_of_order_are_refused(warn: float, crit: float, confirm: float) -> None:
    with pytest.raises(ValueError, match="warn_v > critical_v > 0"):
        BatteryLimits(warn, crit, confirm)


def test_the_config_refuses_a_battery_that_cannot_be_watched() -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(EXP / "paper_case1_severe.yaml", ["vehicles.f1.battery={warn_v: 10.0, critical_v: 10.5}"])
    assert "warn_v (10) must be above critical_v (10.5)" in dict(exc.value.issues)["vehicles[1].battery"]
    with pytest.raises(ConfigError) as exc:
        load_config(EXP / "paper_case1_severe.yaml", ["simulation.batteries=[{vehicle: f7}]"])
    assert dict(exc.value.issues) == {"simulation.batteries[0].vehicle": "no vehicle named 'f7'"}
    cfg = load_config(EXP / "paper_case1_severe.yaml", ["vehicles.f1.battery={warn_v: 11.1, critical_v: 10.5}"])
    assert cfg.vehicles[1].battery is not None and cfg.vehicles[1].battery.confirm_s == 1.0


def test_the_operators_table_shows_each_battery(tmp_path: Path) -> None:
    from rich.console import Console

    from ground_station.console import status_table
    from ground_station.runner import ExperimentRunner

    limits = "{warn_v: 11.1, critical_v: 10.5, confirm_s: 0.0}"
    cfg = load_config(
        EXP / "paper_case1_severe.yaml",
        [
            "duration_s=6",
            "outputs.figures=false",
            "outputs.mcap=false",
            "outputs.report=false",
            f"vehicles.leader.battery={limits}",
            f"vehicles.f1.battery={limits}",
            f"vehicles.f2.battery={limits}",
            "simulation.batteries=[{vehicle: leader, start_v: 12.4}, {vehicle: f1, start_v: 11.0}]",
        ],
    )
    runner = ExperimentRunner(cfg, tmp_path)
    runner.run()
    con = Console(record=True, width=200, file=io.StringIO())
    con.print(status_table(runner))
    text = con.export_text()
    rows = {line.split("│")[1].strip(): line for line in text.splitlines() if line.count("│") > 5}
    assert "battery" in text.splitlines()[2]  # a column of its own
    assert "12.40 V" in rows["leader"] and "low" not in rows["leader"]
    assert "11.00 V low" in rows["f1"]
    assert "no reading" in rows["f2"]  # watched, but it never reported a voltage
