"""``ground-station replay RUN --view``: a recorded lockstep run streamed to the Foxglove live view. A WebSocket
client sees the same channels and schemas as during a live run, the whole recorded event log in order
(the run's decisions included), and the scene; the replay itself still checks the commands."""

from __future__ import annotations

import contextlib
import json
import re
import subprocess
import sys

import pytest
from foxglove_client import FoxgloveClient
from operator_helpers import REPO, ShortRun
from websockets.exceptions import ConnectionClosed

from ground_station.liveview import EVENT_SCHEMA, PLOT_SCHEMA, STATUS_SCHEMA

pytestmark = [pytest.mark.network, pytest.mark.slow]


def test_replay_view_streams_the_recorded_run(short_run: ShortRun) -> None:
    cmd = [sys.executable, "-m", "ground_station.cli", "replay", str(short_run.run_dir), "--view", "0", "--rate", "50"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        url = None
        for line in proc.stderr:  # "live view: connect Foxglove to ws://127.0.0.1:PORT (layout: …)"
            m = re.search(r"ws://127\.0\.0\.1:\d+", line)
            if m:
                url = m.group(0)
                break
        assert url, "replay --view did not say where it listens"
        c = FoxgloveClient(url, auto_subscribe=("/scene", "/events", "/status", "/plot/"))
        with c, contextlib.suppress(ConnectionClosed):  # the replay starts on this subscription …
            c.pump(lambda: False, 120)  # … and stops its server when it is done
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err  # the replay of a lockstep run is still exact
    report = json.loads(out)
    assert report["identical"] and report["view"]["rate"] == 50.0

    recorded = short_run.summary["events"]
    assert report["view"]["events_published"] == len(recorded)
    # the documented channels, encodings and schemas, as in a live run
    adv = c.advertised
    seen = {m.topic for m in c.messages}
    assert {"/scene", "/events", "/events/structured", "/status", "/plot/leader", "/plot/f1", "/plot/f2"} <= seen
    assert (adv["/scene"]["encoding"], adv["/scene"]["schemaName"]) == ("protobuf", "foxglove.SceneUpdate")
    assert (adv["/events"]["encoding"], adv["/events"]["schemaName"]) == ("protobuf", "foxglove.Log")
    for topic, schema in (("/events/structured", EVENT_SCHEMA), ("/status", STATUS_SCHEMA), ("/plot/f1", PLOT_SCHEMA)):
        assert adv[topic]["encoding"] == "json" and adv[topic]["schemaEncoding"] == "jsonschema"
        assert json.loads(adv[topic]["schema"]) == schema
    structured = [c.decode(m) for m in c.of("/events/structured")]
    logs = [c.decode(m) for m in c.of("/events")]
    # every event of the run, once, in order, numbered without a gap (none dropped behind the bulk data)
    assert [e["seq"] for e in structured] == list(range(1, len(recorded) + 1))
    assert [(e["type"], e["t_s"]) for e in structured] == [(e["type"], e["t_s"]) for e in recorded]
    decisions = [e for e in recorded if e["type"] == "decision"]
    assert decisions and decisions[0]["vehicle"] == "f2" and decisions[0]["decision"] == "reassign"
    for d in decisions:
        assert any(f"decision {d['decision']} {d['vehicle']}" in lg.message for lg in logs), d
    assert all(lg.name == "ground_station" for lg in logs)
    scenes = [c.decode(m) for m in c.of("/scene")]
    assert len(scenes) >= 3
    last = {e.id: e for s in scenes for e in s.entities}
    assert {"vehicle/leader", "vehicle/f1", "vehicle/f2", "reference"} <= set(last)
    assert "removed" in last["vehicle/f2"].texts[0].text  # the decision shows in the scene too
    status = c.decode(c.of("/status")[-1])
    assert status["vehicles"]["f2"]["status"] == "removed"
    assert c.times_ns and max(c.times_ns) <= round(8.0 * 1e9)  # the clients' clock is the run's time
