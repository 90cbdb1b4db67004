"""Every message of a run's log carries the fields its channel's schema declares, and only those (a
channel has one schema: stops once shared the setpoints' channel)."""

from __future__ import annotations

import json
from pathlib import Path

from ground_station.config import load_config
from ground_station.logread import LogScan
from ground_station.runner import ExperimentRunner

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


def test_every_message_matches_its_channel_schema(tmp_path: Path) -> None:
    # paper Case 1 to just after f2's removal: setpoints, stops, fault reports, heartbeats, decisions
    overrides = ["duration_s=27", "outputs.figures=false", "outputs.report=false"]
    cfg = load_config(EXP / "paper_case1_severe.yaml", overrides)
    ExperimentRunner(cfg, tmp_path).run()
    seen: dict[str, int] = {}
    for schema, channel, message in LogScan(tmp_path / "log.mcap"):
        assert schema is not None, channel.topic
        seen[schema.name] = seen.get(schema.name, 0) + 1
        declared = json.loads(schema.data)
        keys = set(json.loads(message.data))
        props = set(declared["properties"])
        if not declared.get("additionalProperties", False):
            assert keys <= props, (channel.topic, schema.name, keys - props)
        else:
            assert {"t_s", "type"} <= keys, (channel.topic, keys)
    for name in ("gs.Tick", "gs.MocapFrame", "gs.MotorPwm", "gs.WheelSpeed", "gs.Stop", "gs.Report", "gs.Event",
                 "gs.Reference", "gs.Formation", "gs.Estimates", "foxglove.PoseInFrame", "foxglove.Log"):  # fmt: skip
        assert seen.get(name, 0) > 0, name
