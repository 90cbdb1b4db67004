"""The shipped Foxglove layout cannot rot silently (no Foxglove app here to open it in): every panel config is
well formed, and every topic and message path it references exists — in the channels the live view
advertises for a recorded 1 + 6 run (the layout's default team) streamed by ``replay --view``, with the
schema its panel needs and the field its path names, or in the run's ``log.mcap``."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest
from foxglove_client import FoxgloveClient, Pump
from mcap.reader import make_reader
from operator_helpers import REPO

from ground_station.config import load_config
from ground_station.liveview import WORLD_FRAME, LiveView
from ground_station.replay import replay
from ground_station.runner import ExperimentRunner

pytestmark = [pytest.mark.network, pytest.mark.slow]

LAYOUT = REPO / "config" / "foxglove" / "layout.json"
HEXAGON = REPO / "config" / "experiments" / "hexagon_nominal.yaml"
PATH_RE = re.compile(r"^(?P<topic>/[A-Za-z0-9_/]+)\.(?P<field>[A-Za-z_][A-Za-z0-9_]*)(?:\[(?P<index>\d+)\])?$")
PANEL_SCHEMAS = {"3D": "foxglove.SceneUpdate", "RosOut": "foxglove.Log"}  # what each panel type renders


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"direction", "first", "second"}, node
    assert node["direction"] in ("row", "column"), node["direction"]
    assert 0 < node.get("splitPercentage", 50) <= 100, node
    return _leaves(node["first"]) + _leaves(node["second"])


def _topics(config: dict[str, Any]) -> dict[str, set[str]]:
    """Panel id → the topics it references."""
    out: dict[str, set[str]] = {}
    for pid, panel in config.items():
        kind = pid.split("!", 1)[0]
        if kind == "3D":
            out[pid] = set(panel["topics"])
        elif kind == "RosOut":
            out[pid] = {panel["topicToRender"]}
        else:
            out[pid] = {PATH_RE.match(s["value"]).group("topic") for s in panel["paths"]}  # type: ignore[union-attr]
    return out


@pytest.fixture(scope="module")
def hexagon_view(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FoxgloveClient]:
    """A 2 s lockstep run of the 1 + 6 hexagon, recorded, then streamed by replay to a client on every channel."""
    run_dir = tmp_path_factory.mktemp("hexagon")
    ExperimentRunner(load_config(HEXAGON, ["duration_s=2", "outputs.figures=false"]), run_dir).run()
    with LiveView(port=0) as lv, FoxgloveClient(lv.url, auto_subscribe=("/",)) as c:
        assert c.pump(lambda: len(c.subscriptions) >= 4, 5)
        time.sleep(0.3)  # the subscriptions reach the server
        with Pump(c):
            rep = replay(run_dir, view=lv, rate=2.0)  # 1 s of wall time, ≈ 10 plot publications
            deadline = time.monotonic() + 5
            while len({m.topic for m in c.messages if m.topic.startswith("/plot/")}) < 7:
                assert time.monotonic() < deadline, "not every vehicle's plot channel delivered"
                time.sleep(0.05)
    assert rep["identical"]
    return run_dir, c


def test_every_panel_config_is_well_formed() -> None:
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    assert isinstance(layout["globalVariables"], dict) and isinstance(layout["userNodes"], dict)
    assert layout["playbackConfig"]["speed"] > 0
    config: dict[str, Any] = layout["configById"]
    leaves = _leaves(layout["layout"])
    assert sorted(leaves) == sorted(config) and len(set(leaves)) == len(leaves)  # each panel shown once
    for pid, panel in config.items():
        kind, _, name = pid.partition("!")
        assert kind in ("3D", "RosOut", "Plot") and name, pid
        assert isinstance(panel.get("foxglovePanelTitle"), str) and panel["foxglovePanelTitle"], pid
        if kind == "3D":
            assert panel["followTf"] == WORLD_FRAME and panel["followMode"] in ("follow-none", "follow-pose")
            assert panel["topics"]
            assert all(t.startswith("/") and v["visible"] is True for t, v in panel["topics"].items())
            cam = panel["cameraState"]
            numbers = ("distance", "phi", "thetaOffset", "fovy", "near", "far")
            assert all(isinstance(cam[k], int | float) for k in numbers)
            assert 0 < cam["near"] < cam["far"] and len(cam["target"]) == 3 and len(cam["targetOrientation"]) == 4
            for layer in panel["layers"].values():
                assert layer["layerId"] == "foxglove.Grid" and layer["frameId"] == WORLD_FRAME
                assert layer["size"] > 0 and layer["divisions"] > 0 and re.fullmatch(r"#[0-9a-fA-F]{6}", layer["color"])
        elif kind == "RosOut":
            assert panel["topicToRender"].startswith("/") and panel["minLogLevel"] in (1, 2, 3, 4, 5)
            assert isinstance(panel["searchTerms"], list)
        else:
            assert panel["paths"] and panel["xAxisVal"] == "timestamp" and panel["followingViewWidth"] > 0
            labels = [s["label"] for s in panel["paths"]]
            assert len(set(labels)) == len(labels), (pid, labels)  # a legend that tells the series apart
            for s in panel["paths"]:
                assert PATH_RE.match(s["value"]), (pid, s["value"])
                assert s["enabled"] is True and s["timestampMethod"] in ("receiveTime", "headerStamp"), s


def test_every_topic_and_path_exists_in_the_live_view_or_the_log(hexagon_view: tuple[Path, FoxgloveClient]) -> None:
    run_dir, c = hexagon_view
    config: dict[str, Any] = json.loads(LAYOUT.read_text())["configById"]
    with open(run_dir / "log.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    schemas = {s.id: s.name for s in summary.schemas.values()}
    in_log = {ch.topic: schemas[ch.schema_id] for ch in summary.channels.values()}
    live = {t: ch["schemaName"] for t, ch in c.advertised.items()}
    for pid, topics in _topics(config).items():
        kind = pid.split("!", 1)[0]
        for topic in topics:
            assert topic in live or topic in in_log, f"{pid}: {topic} is neither a live-view channel nor in log.mcap"
            if kind in PANEL_SCHEMAS:  # the panel renders one message type
                assert live.get(topic) == PANEL_SCHEMAS[kind], (pid, topic, live.get(topic))
    # the events panel works on the recorded file too; the scene and the plots are the live view's
    assert in_log["/events"] == "foxglove.Log"

    # every plot path names a field of its channel's advertised JSON schema, present in the messages
    last: dict[str, dict[str, Any]] = {}
    for m in c.messages:
        if m.topic.startswith("/plot/"):
            last[m.topic] = c.decode(m)
    for pid, panel in config.items():
        if not pid.startswith("Plot!"):
            continue
        for s in panel["paths"]:
            path = PATH_RE.match(s["value"])
            assert path is not None
            topic, fld, index = path.group("topic"), path.group("field"), path.group("index")
            schema = json.loads(c.advertised[topic]["schema"])
            assert fld in schema["properties"], (pid, s["value"])
            msg = last[topic]
            assert fld in msg, f"{pid}: {s['value']}: no {fld!r} in {topic}'s messages"
            if index is None:
                assert not isinstance(msg[fld], list), (pid, s["value"], "a list needs an index")
            else:
                assert schema["properties"][fld]["type"] == "array" and int(index) < len(msg[fld]), (pid, s["value"])
    scenes = [c.decode(m) for m in c.of("/scene")]
    assert scenes and all(e.frame_id == config["3D!scene"]["followTf"] for s in scenes for e in s.entities)
