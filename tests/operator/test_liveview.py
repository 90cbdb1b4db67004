"""Live view: a Foxglove WebSocket client sees the documented channels and schemas, events are never
lost behind bulk data, publishing is cheap, and the server listens on 127.0.0.1 only."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_client import FoxgloveClient, Pump
from operator_helpers import CASE1, REPO, SHORT_RUN

from ground_station.config import load_config
from ground_station.liveview import (
    EVENT_SCHEMA,
    PLOT_SCHEMA,
    STATUS_SCHEMA,
    LiveView,
    VehicleView,
    event_level,
    event_text,
    foxglove_layout,
)
from ground_station.runner import ExperimentRunner

log = logging.getLogger(__name__)
pytestmark = pytest.mark.network

ALL_TOPICS = ("/scene", "/events", "/status", "/plot/")
REASSIGN = {
    "t_s": 3.845,
    "type": "decision",
    "vehicle": "f2",
    "decision": "reassign",
    "gamma": 0.897,
    "cause": "fault",
    "slot_map": {"f1": {"distance_m": 0.75, "angle_deg": 90.0}},
    "removed": {"f2": "fault"},
}


def team(t: float, f2_status: str = "active", n_followers: int = 2) -> dict[str, VehicleView]:
    """A leader circling at 1 m and followers around it."""
    views = {
        "leader": VehicleView(
            "leader",
            "uav",
            (0.7 * math.cos(t), 0.7 * math.sin(t), 1.0),
            command=(0.03, 0.03, 0.03, 0.03),
            speed_mps=0.08,
        )
    }
    for i in range(n_followers):
        name = f"f{i + 1}"
        a = t + 2.0 * math.pi * (i + 1) / (n_followers + 1)
        views[name] = VehicleView(
            name,
            "ugv",
            (1.4 * math.cos(a), 1.4 * math.sin(a), 0.0),
            (0.0, 0.0, math.sin(a / 2), math.cos(a / 2)),
            status=f2_status if name == "f2" else "active",  # type: ignore[arg-type]
            gamma=(0.0, 0.9 if name == "f2" and f2_status != "active" else 0.0),
            command=(4.0, 4.2),
            speed_mps=0.08,
            formation_distance_m=0.75,
            formation_angle_deg=120.0 * (i + 1),
        )
    return views


@pytest.fixture
def live() -> Iterator[LiveView]:
    with LiveView(port=0) as lv:
        yield lv


def _check_json_against(schema: dict[str, Any], msg: dict[str, Any]) -> None:
    props = schema["properties"]
    assert set(schema.get("required", [])) <= set(msg), (schema["title"], set(schema["required"]) - set(msg))
    assert set(msg) <= set(props) or schema["title"] == "gs.Event", (schema["title"], set(msg) - set(props))
    kinds = {"number": (int, float), "integer": (int,), "string": (str,), "array": (list,), "object": (dict,)}
    for k, v in msg.items():
        if k not in props or "type" not in props[k]:
            continue
        types = props[k]["type"] if isinstance(props[k]["type"], list) else [props[k]["type"]]
        ok = any(v is None if t == "null" else isinstance(v, kinds[t]) for t in types)
        assert ok, (schema["title"], k, v, types)


def test_client_receives_scene_events_plots_and_status_with_documented_schemas(live: LiveView) -> None:
    live.publish_tick(0.0, team(0.0), {"f1": (0.0, 0.75), "f2": (0.0, -0.75)}, (0.7, 0.0, 1.0))
    with FoxgloveClient(live.url) as c:
        assert c.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        assert c.pump(lambda: c.channel("/plot/f2") is not None, 5)
        assert c.server_info["op"] == "serverInfo" and "time" in c.server_info["capabilities"]
        adv = {ch["topic"]: ch for ch in c.channels.values()}
        assert (adv["/scene"]["encoding"], adv["/scene"]["schemaName"]) == ("protobuf", "foxglove.SceneUpdate")
        assert (adv["/events"]["encoding"], adv["/events"]["schemaName"]) == ("protobuf", "foxglove.Log")
        for topic, schema in (
            ("/plot/f1", PLOT_SCHEMA),
            ("/status", STATUS_SCHEMA),
            ("/events/structured", EVENT_SCHEMA),
        ):
            assert adv[topic]["encoding"] == "json" and adv[topic]["schemaEncoding"] == "jsonschema"
            assert json.loads(adv[topic]["schema"]) == schema
        c.subscribe(list(adv))
        time.sleep(0.3)  # the subscriptions reach the server
        for k in range(1, 40):
            t = 0.02 * k
            removed = k > 20
            slots = {"f1": (0.0, 0.75)} if removed else {"f1": (0.0, 0.75), "f2": (0.0, -0.75)}
            live.publish_tick(t, team(t, "removed" if removed else "active"), slots, (0.7, 0.0, 1.0))
            if k == 20:
                live.publish_event(REASSIGN)
            time.sleep(0.025)
        assert c.pump(lambda: len(c.of("/scene")) >= 5 and bool(c.of("/events")) and bool(c.of("/status")), 5)
        c.pump(lambda: False, 0.3)

    # /events: foxglove.Log, warning level, the decision in words
    logs = [c.decode(m) for m in c.of("/events")]
    assert len(logs) == 1
    assert logs[0].level == 3 and logs[0].name == "ground_station"
    assert logs[0].message.startswith("#1 decision reassign f2: γ=0.897 cause=fault; removed f2 (fault)")
    assert logs[0].timestamp.seconds == 3 and abs(logs[0].timestamp.nanos - 845_000_000) < 1000
    structured = c.decode(c.of("/events/structured")[0])
    _check_json_against(EVENT_SCHEMA, structured)
    assert structured["seq"] == 1 and structured["decision"] == "reassign" and structured["removed"] == {"f2": "fault"}
    assert any(s["level"] == 1 and "reassign f2" in s["message"] for s in c.statuses)  # control plane copy

    # /scene: vehicles by status colour, slots, reference, trails
    scenes = [c.decode(m) for m in c.of("/scene")]
    last = next(s for s in reversed(scenes) if any(e.id == "vehicle/f2" for e in s.entities))
    ents = {e.id: e for e in last.entities}
    assert {"vehicle/leader", "vehicle/f1", "vehicle/f2", "slot/f1", "reference"} <= set(ents)
    assert "slot/f2" not in ents
    assert all(e.frame_id == "world" for e in last.entities)
    f2 = ents["vehicle/f2"]
    assert f2.cubes[0].color.r > 0.8 and f2.cubes[0].color.g < 0.2  # removed → red
    assert any(cyl.color.r > 0.9 and cyl.size.x > 0.5 for cyl in f2.cylinders)  # the red ring
    assert "removed" in f2.texts[0].text
    assert ents["vehicle/f1"].cubes[0].color.g > 0.6  # active → green
    assert len(ents["vehicle/leader"].cylinders) == 4  # rotors
    trails = [e for s in scenes for e in s.entities if e.id.startswith("trail/")]
    assert trails and all(len(e.lines[0].points) >= 2 for e in trails)
    assert any(d.id == "slot/f2" for s in scenes for d in s.deletions)  # f2's slot disappears with it

    # /plot/<vehicle> and /status: JSON against their schemas
    plots = [c.decode(m) for m in c.of("/plot/f1")] + [c.decode(m) for m in c.of("/plot/leader")]
    assert plots
    for p in plots:
        _check_json_against(PLOT_SCHEMA, p)
    f1 = [p for p in plots if p["name"] == "f1"][-1]
    assert f1["formation_distance_m"] == 0.75 and f1["wheel_left_radps"] == 4.2 and f1["status_code"] == 0
    lead = [p for p in plots if p["name"] == "leader"][-1]
    assert lead["pwm"] == [0.03] * 4
    status = c.decode(c.of("/status")[-1])
    _check_json_against(STATUS_SCHEMA, status)
    assert status["events_total"] == 1 and status["recent_events"][0]["decision"] == "reassign"
    assert c.times_ns and max(c.times_ns) <= round(0.02 * 39 * 1e9)  # server time = run time
    assert live.stats.events == 1 and live.stats.scenes >= 5


def test_events_are_never_dropped_behind_bulk_data(live: LiveView) -> None:
    n_events = 300
    live.publish_tick(0.0, team(0.0, n_followers=6), {}, (0.0, 0.0, 1.0))
    with FoxgloveClient(live.url, auto_subscribe=ALL_TOPICS) as c:
        assert c.pump(lambda: len(c.subscriptions) >= 10, 5)
        time.sleep(0.3)
        with Pump(c):
            t_end = time.monotonic() + 1.5
            k = 0
            while time.monotonic() < t_end:  # ticks as fast as they come, events interleaved
                t = 0.02 * k
                live.publish_tick(t, team(t, n_followers=6), {}, (0.0, 0.0, 1.0))
                if k % 3 == 0 and live.stats.events < n_events:
                    live.publish_event(
                        {"t_s": t, "type": "warning", "vehicle": "f3", "cause": f"burst {k}", "level": 3}
                    )
                k += 1
            deadline = time.monotonic() + 5
            while len(c.of("/events")) < n_events and time.monotonic() < deadline:
                time.sleep(0.05)
    assert live.stats.events == n_events, "the loop was too slow to publish every event"
    seqs = [int(c.decode(m).message.split()[0][1:]) for m in c.of("/events")]
    assert seqs == list(range(1, n_events + 1))
    assert [c.decode(m)["seq"] for m in c.of("/events/structured")] == list(range(1, n_events + 1))
    # bulk data was throttled on the wall clock, not per call
    scenes = len(c.of("/scene"))
    assert 0 < scenes <= 1.5 * 20 * 2 + 5, (k, scenes)
    assert len(c.statuses) <= 2 * 20  # server status (control plane) is rate-limited too
    log.info("%d ticks, %d events, %d scenes, %d plots delivered", k, n_events, scenes, len(c.of("/plot/f1")))


def _cost_us(lv: LiveView, n: int, sleep_s: float, after: Callable[[], object] | None = None) -> np.ndarray:
    """Thread CPU [µs] of ``n`` publish_tick calls, ``sleep_s`` apart (``after()`` once after each)."""
    frames = [team(0.02 * k, n_followers=6) for k in range(n)]
    slots = {f"f{i}": (0.0, 0.0) for i in range(1, 7)}
    out = np.empty(n)
    for k in range(n):
        c0 = time.thread_time()
        lv.publish_tick(0.02 * k, frames[k], slots, (0.0, 0.0, 1.0))
        out[k] = (time.thread_time() - c0) * 1e6
        if after is not None:
            after()
        if sleep_s:
            time.sleep(sleep_s)
    return out


def test_publish_tick_is_cheap(live: LiveView, record_property: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """What keeps publish_tick cheap, 1 UAV + 6 UGVs at 50 Hz: with no client nothing is built, with a
    client on every channel at most one bulk job (scene, plots, trajectories, status) is published per
    call. The calling thread's CPU per call is recorded, not asserted: a wall-clock bound in ``make
    test`` failed on this machine at 151 µs against its 150 µs (the same code measured 10–35 µs on
    another day; issue 6 keeps timings to the benchmarks)."""
    published: list[str] = []
    for job in ("_publish_scene", "_publish_plots", "_publish_trails", "_publish_status"):
        original = getattr(live, job)

        def counted(*a: Any, _f: Any = original, _job: str = job) -> bool:
            done = bool(_f(*a))
            if done:
                published.append(_job)
            return done

        monkeypatch.setattr(live, job, counted)
    before = dataclasses.replace(live.stats)
    idle = _cost_us(live, 100, 0.02)
    assert published == []  # no client: no scene, plot, trajectory or status built or sent
    assert (live.stats.scenes, live.stats.plots, live.stats.trails) == (before.scenes, before.plots, before.trails)
    assert live.stats.ticks == before.ticks + 100
    with FoxgloveClient(live.url, auto_subscribe=ALL_TOPICS) as c:
        assert c.pump(lambda: len(c.subscriptions) >= 10, 5)
        time.sleep(0.3)
        with Pump(c):
            marks = [len(published)]  # the count of bulk jobs after each call
            busy = _cost_us(live, 100, 0.02, lambda: marks.append(len(published)))
    per_call = np.diff(marks).tolist()
    assert max(per_call) == 1 and sum(per_call) >= 10, per_call  # one bulk job at most, and jobs did run
    assert {"_publish_scene", "_publish_plots", "_publish_trails"} <= set(published)
    for name, a in (("no client", idle), ("client on every channel", busy)):
        p50, p99 = np.percentile(a, [50, 99])
        msg = f"{name}: mean {a.mean():.1f} µs, p50 {p50:.1f}, p99 {p99:.1f}, max {a.max():.1f}"
        log.info("publish_tick %s", msg)
        record_property(f"publish_tick_{name.replace(' ', '_')}", msg)
    assert len(c.of("/scene")) > 0 and len(c.of("/plot/f6")) > 0


def _listening_addresses(port: int) -> list[str]:
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        p = Path(table)
        if not p.exists():
            continue
        for line in p.read_text().splitlines()[1:]:
            fields = line.split()
            local, state = fields[1], fields[3]
            addr, port_hex = local.rsplit(":", 1)
            if state == "0A" and int(port_hex, 16) == port:  # LISTEN
                out.append(addr)
    return out


def test_server_listens_on_loopback_only(live: LiveView) -> None:
    if not Path("/proc/net/tcp").exists():
        pytest.skip("no /proc/net/tcp on this system")
    addrs = _listening_addresses(live.port)
    assert addrs == ["0100007F"], addrs  # 127.0.0.1, nothing on 0.0.0.0 or IPv6
    assert live.url == f"ws://127.0.0.1:{live.port}"


def test_lifecycle_is_idempotent_and_safe(caplog: pytest.LogCaptureFixture) -> None:
    lv = LiveView(port=0)
    with caplog.at_level(logging.WARNING):
        lv.publish_tick(0.0, team(0.0), {}, (0.0, 0.0, 1.0))  # before start: ignored, warned once
        lv.publish_event(REASSIGN)
    assert "before start" in caplog.text and lv.stats.ticks == 0
    with lv as same:
        assert same is lv and lv.running and lv.port > 0
        with pytest.raises(RuntimeError, match="cannot listen"):
            LiveView(port=lv.port).start()
        lv.start()  # idempotent
    assert not lv.running
    lv.stop()
    lv.publish_tick(1.0, team(1.0), {}, (0.0, 0.0, 1.0))  # after stop: no-op
    with pytest.raises(RuntimeError):
        lv.start()


def test_vehicle_view_validates_and_event_wording() -> None:
    assert VehicleView("f1", "ugv", (0.0, 0.0, 0.0), status="nominal").status == "active"  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown status"):
        VehicleView("f1", "ugv", (0.0, 0.0, 0.0), status="broken")  # type: ignore[arg-type]
    assert event_level(REASSIGN) == 3 and event_level({"type": "start"}) == 2 and event_level({"type": "abort"}) == 4
    assert event_level({"type": "start", "level": 5}) == 5
    assert event_text({"type": "stop_all", "vehicle": "", "reason": "exit"}) == "stop_all reason=exit"


def test_shipped_layout_matches_the_channels() -> None:
    shipped = json.loads((REPO / "config" / "foxglove" / "layout.json").read_text())
    assert shipped == foxglove_layout()
    cfg = shipped["configById"]
    assert cfg["3D!scene"]["topics"] == {"/scene": {"visible": True}}
    assert cfg["RosOut!events"]["topicToRender"] == "/events"
    plots = [p for k, p in cfg.items() if k.startswith("Plot!")]
    assert len(plots) >= 5
    for p in plots:
        for series in p["paths"]:
            topic, _, path = series["value"].partition(".")
            assert topic.startswith("/plot/"), topic
            assert path.split("[")[0] in PLOT_SCHEMA["properties"], path

    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(shipped["layout"])) == sorted(cfg)


def test_client_follows_a_lockstep_run(tmp_path: Path) -> None:
    """Issue 7: a WebSocket client connected during a lockstep run receives the scene and the events."""
    with LiveView(port=0) as lv, FoxgloveClient(lv.url, auto_subscribe=ALL_TOPICS) as c:
        assert c.pump(lambda: len(c.subscriptions) >= 3, 5)
        time.sleep(0.3)
        with Pump(c):
            fence = "safety.geofence={x_m: [-2, 2], y_m: [-2, 2], z_max_m: 2.5}"
            summary = ExperimentRunner(load_config(CASE1, [*SHORT_RUN, fence]), tmp_path, liveview=lv).run()
            time.sleep(0.5)
    decisions = [e for e in summary["events"] if e["type"] == "decision"]
    assert decisions and decisions[0]["vehicle"] == "f2"
    texts = [c.decode(m).message for m in c.of("/events")]
    assert any(t.startswith("#1 start") for t in texts), texts
    assert any("decision reassign f2" in t for t in texts), texts
    assert any("stop_all" in t for t in texts), texts
    scenes = [c.decode(m) for m in c.of("/scene")]
    assert len(scenes) >= 3
    last = {e.id: e for s in scenes for e in s.entities}  # latest version of every entity
    assert {"vehicle/leader", "vehicle/f1", "vehicle/f2", "slot/f1", "reference", "trail/leader"} <= set(last)
    (box,) = last["geofence"].lines  # the lab's fence: 12 edges, floor to ceiling
    corners = {(p.x, p.y, p.z) for p in box.points}
    assert len(box.points) == 24 and corners == {(x, y, z) for x in (-2, 2) for y in (-2, 2) for z in (0, 2.5)}
    assert last["vehicle/f2"].cubes[0].color.r > 0.8  # marked red after the fault
    assert "removed" in last["vehicle/f2"].texts[0].text
    plots = [c.decode(m) for m in c.of("/plot/f1")]
    assert plots and abs(plots[-1]["formation_distance_m"] - 0.75) < 0.1
    for p in plots[-3:]:
        _check_json_against(PLOT_SCHEMA, p)
    status = c.decode(c.of("/status")[-1])
    assert status["vehicles"]["f2"]["status"] == "removed" and "f2" not in status["slots"]
