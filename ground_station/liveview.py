"""Live view: a Foxglove WebSocket server (foxglove-sdk) on 127.0.0.1 for watching a run as it happens.

:class:`LiveView` publishes, from the loop's thread, with no thread of its own:

* ``/scene`` (``foxglove.SceneUpdate``, protobuf): the vehicles (UGVs as boxes with a heading
  arrow, the UAV as a flat box with four rotors), coloured by status (active green, hold amber,
  degraded orange, removed red; degraded and removed ones also get a red ring on the floor), the
  formation slots, the leader reference and the trajectories so far (bounded line strips);
* ``/plot/<vehicle>`` (JSON, schema ``gs.LiveVehicle``): per-vehicle numbers for plot panels;
* ``/events`` (``foxglove.Log``, protobuf) and ``/events/structured`` (JSON, ``gs.Event``): every
  event, published the moment :meth:`LiveView.publish_event` is called;
* ``/status`` (JSON, ``gs.LiveStatus``): a self-contained snapshot of the small state (every
  vehicle's status and γ, the slot map, the last events), after every event (≤ 20/s) and at
  ``status_hz``.

Drop policy (see ``docs/live-view.md``): events are never throttled or coalesced, and warnings and
errors are also sent as server status messages, which travel on the WebSocket control plane and
are never dropped behind data. Bulk data is rate-limited on the wall clock (scene ≤ ``scene_hz``,
trajectories ≤ ``trail_hz``, plots ≤ ``plot_hz``), latest-only: a tick that falls between two
publications only updates the state that the next one sends; at most one bulk job runs per call.
With the defaults a client subscribed to everything receives ≈ 24 + 10 per vehicle messages per
second, so the server's per-client queue (1024 messages, oldest data dropped first) holds ≈ 10 s
of a stalled client (1 UAV + 6 UGVs) before anything is dropped. Nothing bulky is built while no
client subscribes to it, so :meth:`LiveView.publish_tick` costs ≈ 10–60 µs with nobody watching.

The server binds 127.0.0.1 only: there is deliberately no way to choose another interface.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import foxglove
from foxglove.channels import LogChannel, SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from foxglove.websocket import Capability, WebSocketServer

from .report import event_category

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
"""The only interface the live view ever binds."""
DEFAULT_PORT = 8765
WORLD_FRAME = "world"
STATUS_MIN_INTERVAL_S = 0.05
"""Status snapshots triggered by events are at least this far apart (s, wall clock)."""
SERVER_STATUS_PER_S = 20
"""At most this many warning/error events per second also go out as server status messages."""

Status = Literal["active", "degraded", "removed", "hold"]
_LOG_LEVELS = {
    1: LogLevel.Debug,
    2: LogLevel.Info,
    3: LogLevel.Warning,
    4: LogLevel.Error,
    5: LogLevel.Fatal,
}
STATUS_CODES: dict[str, int] = {"active": 0, "hold": 1, "degraded": 2, "removed": 3}
_STATUS_ALIASES = {"nominal": "active"}

# RGBA 0..1
_STATUS_RGBA: dict[str, tuple[float, float, float, float]] = {
    "active": (0.18, 0.70, 0.32, 1.0),
    "hold": (1.00, 0.75, 0.10, 1.0),
    "degraded": (1.00, 0.45, 0.00, 1.0),
    "removed": (0.86, 0.08, 0.08, 1.0),
}
_FAULT_RING_RGBA = (0.95, 0.05, 0.05, 0.45)
_REFERENCE_RGBA = (0.85, 0.10, 0.85, 1.0)
_TRAIL_PALETTE: tuple[tuple[float, float, float], ...] = (  # matplotlib tab10
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.50, 0.50, 0.50),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
)

# JSON schemas of the JSON channels (jsonschema encoding, as advertised to clients).
_NUM = {"type": ["number", "null"]}
PLOT_SCHEMA: dict[str, Any] = {
    "title": "gs.LiveVehicle",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "run time (s)"},
        "name": {"type": "string"},
        "kind": {"type": "string", "enum": ["uav", "ugv"]},
        "status": {"type": "string", "enum": list(STATUS_CODES)},
        "status_code": {"type": "integer", "description": "0 active, 1 hold, 2 degraded, 3 removed"},
        "x_m": _NUM,
        "y_m": _NUM,
        "z_m": _NUM,
        "speed_mps": {**_NUM, "description": "ground speed (m/s)"},
        "gamma": {"type": "array", "items": _NUM, "description": "per-actuator loss of effectiveness (0 healthy)"},
        "gamma_max": {**_NUM, "description": "worst γ of the vehicle"},
        "command": {"type": "array", "items": _NUM, "description": "last command: 4 PWM (uav) or right/left rad/s"},
        "formation_distance_m": {**_NUM, "description": "distance to the leader (m), followers"},
        "formation_angle_deg": {**_NUM, "description": "angle from the leader's heading (deg, CCW), followers"},
        "slot_error_m": {**_NUM, "description": "distance to the assigned slot (m), followers"},
        "wheel_right_radps": {**_NUM, "description": "right wheel setpoint (rad/s), UGVs"},
        "wheel_left_radps": {**_NUM, "description": "left wheel setpoint (rad/s), UGVs"},
        "pwm": {"type": "array", "items": _NUM, "description": "motor PWM u1..u4 (duty), UAV"},
        "ref_z_m": {**_NUM, "description": "reference altitude (m), UAV"},
    },
    "required": ["t_s", "name", "kind", "status", "status_code"],
}
EVENT_SCHEMA: dict[str, Any] = {
    "title": "gs.Event",
    "type": "object",
    "properties": {
        "seq": {"type": "integer", "description": "1, 2, … in publication order (a gap means a lost message)"},
        "t_s": {"type": "number", "description": "run time (s)"},
        "type": {"type": "string"},
        "vehicle": {"type": "string"},
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
    },
    "required": ["seq", "t_s", "type", "level", "message"],
}
STATUS_SCHEMA: dict[str, Any] = {
    "title": "gs.LiveStatus",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "run time of the last tick (s)"},
        "events_total": {"type": "integer", "description": "events published so far (last seq)"},
        "vehicles": {
            "type": "object",
            "additionalProperties": {
                "type": "object",
                "properties": {
                    "kind": {"type": "string"},
                    "status": {"type": "string"},
                    "gamma": {"type": "array", "items": _NUM},
                    "pos_m": {"type": "array", "items": _NUM},
                },
            },
        },
        "slots": {
            "type": "object",
            "description": "follower → slot world [x, y] (m)",
            "additionalProperties": {"type": "array", "items": {"type": "number"}},
        },
        "leader_reference_m": {"type": "array", "items": _NUM},
        "recent_events": {"type": "array", "items": EVENT_SCHEMA},
    },
    "required": ["t_s", "events_total", "vehicles", "slots", "recent_events"],
}


@dataclass(frozen=True, slots=True)
class VehicleView:
    """What the live view shows of one vehicle at one tick.

    ``pos_m`` world position (m); ``quat_xyzw`` world orientation; ``status`` one of ``active``,
    ``degraded``, ``removed``, ``hold`` (``nominal`` is accepted for ``active``); ``gamma``
    per-actuator loss of effectiveness (0 = healthy, 1 = lost; UGV: right, left); ``command``
    the last command sent: four PWM duties (UAV) or right/left wheel setpoints in rad/s (UGV);
    ``speed_mps`` ground speed (m/s); ``formation_distance_m``/``formation_angle_deg`` the
    follower's distance (m) and angle (deg, CCW from the leader's heading) to the leader;
    ``ref_z_m`` the UAV's reference altitude (m).
    """

    name: str
    kind: Literal["uav", "ugv"]
    pos_m: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    status: Status = "active"
    gamma: tuple[float, ...] = ()
    command: tuple[float, ...] = ()
    speed_mps: float | None = None
    formation_distance_m: float | None = None
    formation_angle_deg: float | None = None
    ref_z_m: float | None = None

    def __post_init__(self) -> None:
        status = _STATUS_ALIASES.get(self.status, self.status)
        if status not in STATUS_CODES:
            raise ValueError(f"VehicleView {self.name}: unknown status {self.status!r}")
        if self.kind not in ("uav", "ugv"):
            raise ValueError(f"VehicleView {self.name}: unknown kind {self.kind!r}")
        object.__setattr__(self, "status", status)


@dataclass
class PublishStats:
    """Counters of what the live view published (messages, not bytes)."""

    ticks: int = 0
    scenes: int = 0
    trails: int = 0
    plots: int = 0
    statuses: int = 0
    events: int = 0
    server_status: int = 0


@dataclass
class _Trail:
    """A vehicle's bounded trajectory; the Point3 objects are built once, when a point is kept."""

    last: tuple[float, float, float]
    points: deque[Point3]
    colour_index: int = 0


def _finite(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _ts(t_s: float) -> Timestamp:
    t = max(0.0, t_s)
    sec = math.floor(t)
    return Timestamp(sec=int(sec), nsec=min(999_999_999, round((t - sec) * 1e9)))


def _ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


def _rgba(c: tuple[float, float, float, float]) -> Color:
    return Color(r=c[0], g=c[1], b=c[2], a=c[3])


# Immutable message parts, built once (building them is most of a scene's cost).
_C_STATUS = {k: _rgba(v) for k, v in _STATUS_RGBA.items()}
_C_LABEL = {k: _rgba(v if k != "active" else (1.0, 1.0, 1.0, 1.0)) for k, v in _STATUS_RGBA.items()}
_C_ARROW = _rgba((1.0, 1.0, 1.0, 0.9))
_C_ROTOR = _rgba((0.15, 0.15, 0.15, 0.8))
_C_PLUMB = _rgba((0.6, 0.6, 0.6, 0.6))
_C_SLOT_LINE = _rgba((0.7, 0.7, 0.7, 0.8))
_C_RING = _rgba(_FAULT_RING_RGBA)
_C_REF = _rgba(_REFERENCE_RGBA)
_C_SLOT = [_rgba((c[0], c[1], c[2], 0.55)) for c in _TRAIL_PALETTE]
_C_TRAIL = [_rgba((c[0], c[1], c[2], 0.9)) for c in _TRAIL_PALETTE]
_C_FENCE = _rgba((0.9, 0.2, 0.2, 0.7))
_S_UGV = Vector3(x=0.26, y=0.22, z=0.10)
_S_UAV = Vector3(x=0.30, y=0.30, z=0.04)
_S_ROTOR = Vector3(x=0.14, y=0.14, z=0.01)
_S_RING = Vector3(x=0.55, y=0.55, z=0.01)
_S_SLOT = Vector3(x=0.07, y=0.07, z=0.07)
_S_REF = Vector3(x=0.06, y=0.06, z=0.06)
_ROTOR_OFFSETS = ((0.17, 0.0, 0.03), (0.0, 0.17, 0.03), (-0.17, 0.0, 0.03), (0.0, -0.17, 0.03))
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def _pose(xyz: Sequence[float], q: Sequence[float] | None = None) -> Pose:
    return Pose(
        position=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=_IDENTITY if q is None else Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def _qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _rotate(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    x, y, z, _ = _qmul(_qmul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    return str(v)


def event_level(event: Mapping[str, Any]) -> int:
    """foxglove.Log level of an event: its ``level`` if given, else from its category
    (:func:`ground_station.report.event_category`: error 4; fault, warning, operator 3; the
    decisions ``reassign``/``degrade``/``hold``/``abort`` 3; anything else 2)."""
    lvl = event.get("level")
    if isinstance(lvl, int) and not isinstance(lvl, bool) and 1 <= lvl <= 5:
        return lvl
    cat = event_category(event)
    if cat == "error":
        return 4
    if cat in ("fault", "warning", "operator"):
        return 3
    if cat == "decision" and event.get("decision") in ("reassign", "degrade", "hold", "abort"):
        return 3
    return 2


def event_text(event: Mapping[str, Any]) -> str:
    """One human line for an event, e.g. ``decision reassign f2: γ=0.897 cause=fault; removed f2 (fault);
    slots f1 0.75 m @ 90°``."""
    typ = str(event.get("type", "event"))
    veh = str(event.get("vehicle", "") or "")
    if typ == "decision":
        head = f"decision {event.get('decision', '?')} {veh}".strip()
        parts: list[str] = []
        g = event.get("gamma")
        if isinstance(g, int | float):
            parts.append(f"γ={g:.3f}")
        if event.get("cause"):
            parts.append(f"cause={event['cause']}")
        text = head + (": " + " ".join(parts) if parts else "")
        removed = event.get("removed") or {}
        if removed:
            text += "; removed " + ", ".join(f"{k} ({v})" for k, v in removed.items())
        slot_map = event.get("slot_map") or {}
        if slot_map:
            text += "; slots " + ", ".join(
                f"{k} {s.get('distance_m', float('nan')):.2f} m @ {s.get('angle_deg', float('nan')):.0f}°"
                for k, s in slot_map.items()
            )
        return text
    skip = {"t_s", "type", "vehicle", "level", "seq"}
    rest = " ".join(f"{k}={_fmt(v)}" for k, v in event.items() if k not in skip)
    return " ".join(x for x in (typ, veh, rest) if x)


class LiveView:
    """Foxglove WebSocket live view of a run, bound to 127.0.0.1.

    ``port``: TCP port (0 picks a free one; see :attr:`port` after :meth:`start`).
    ``scene_hz``/``plot_hz``/``trail_hz``/``status_hz``: maximum publication rates (Hz, wall
    clock) of the scene, the per-vehicle plots, the trajectories and the status snapshot.
    ``trail_points``: points kept per trajectory; ``trail_step_m``: a new trajectory point is
    kept when the vehicle moved at least this far (m). ``recent_events``: events repeated in each
    status snapshot. ``message_backlog_size``: per-client queue of the server (messages).
    ``clock``: wall clock for the rate limits (s), injectable for tests.

    Use as ``with LiveView(port) as lv: ...`` or ``start()``/``stop()``. All ``publish_*``
    methods must be called from one thread (the loop's); they do nothing before :meth:`start`
    (with a warning once) and after :meth:`stop`.
    """

    def __init__(
        self,
        port: int = DEFAULT_PORT,
        *,
        scene_hz: float = 20.0,
        plot_hz: float = 10.0,
        trail_hz: float = 2.0,
        status_hz: float = 2.0,
        trail_points: int = 600,
        trail_step_m: float = 0.01,
        recent_events: int = 20,
        message_backlog_size: int = 1024,
        server_name: str = "ftcc-ground-station",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        for name, hz in (
            ("scene_hz", scene_hz),
            ("plot_hz", plot_hz),
            ("trail_hz", trail_hz),
            ("status_hz", status_hz),
        ):
            if not hz > 0:
                raise ValueError(f"{name} must be > 0, got {hz}")
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        self._requested_port = port
        self._periods = {"scene": 1.0 / scene_hz, "plot": 1.0 / plot_hz, "trail": 1.0 / trail_hz}
        self._status_period = 1.0 / status_hz
        self._trail_points = max(2, trail_points)
        self._trail_step2 = trail_step_m * trail_step_m
        self._backlog = message_backlog_size
        self._server_name = server_name
        self._clock = clock
        self._server: WebSocketServer | None = None
        self._ctx: foxglove.Context | None = None
        self._scene: SceneUpdateChannel | None = None
        self._events: LogChannel | None = None
        self._events_json: foxglove.Channel | None = None
        self._status: foxglove.Channel | None = None
        self._plots: dict[str, foxglove.Channel] = {}
        self._next: dict[str, float] = {"scene": 0.0, "plot": 0.0, "trail": 0.0, "status": 0.0}
        self._trails: dict[str, _Trail] = {}
        self._shown: set[str] = set()
        self._last_t = 0.0
        self._last_vehicles: Mapping[str, VehicleView] = {}
        self._last_slots: Mapping[str, tuple[float, float]] = {}
        self._last_ref: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self._recent: deque[dict[str, Any]] = deque(maxlen=max(1, recent_events))
        self._seq = 0
        self._status_ids: deque[str] = deque()
        self._last_status_wall = -math.inf
        self._scene_first = False
        self._server_status_window = -math.inf
        self._server_status_count = 0
        self._stopped = False
        self._warned_not_started = False
        self._fence: list[Point3] | None = None  # the geofence's 12 edges, as point pairs
        self.stats = PublishStats()

    def set_geofence(self, x_m: tuple[float, float], y_m: tuple[float, float], z_max_m: float) -> None:
        """Draw the run's geofence (``safety.geofence``) in the scene: its box, floor to ceiling."""
        (x0, x1), (y0, y1) = x_m, y_m
        floor = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        pts: list[Point3] = []
        for z in (0.0, z_max_m):  # the floor's and the ceiling's four edges
            for (ax, ay), (bx, by) in zip(floor, floor[1:] + floor[:1], strict=True):
                pts += [Point3(x=ax, y=ay, z=z), Point3(x=bx, y=by, z=z)]
        for ax, ay in floor:  # the four upright edges
            pts += [Point3(x=ax, y=ay, z=0.0), Point3(x=ax, y=ay, z=z_max_m)]
        self._fence = pts

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The TCP port the server listens on (the requested one before :meth:`start`)."""
        return self._server.port if self._server is not None else self._requested_port

    @property
    def url(self) -> str:
        """``ws://127.0.0.1:<port>``, the address to open in Foxglove."""
        return f"ws://{HOST}:{self.port}"

    @property
    def running(self) -> bool:
        return self._server is not None

    def start(self) -> LiveView:
        """Start the server on 127.0.0.1 (idempotent). Raises RuntimeError if the port is taken."""
        if self._server is not None:
            return self
        if self._stopped:
            raise RuntimeError("LiveView was stopped; make a new one")
        ctx = foxglove.Context()
        self._scene = SceneUpdateChannel("/scene", context=ctx)
        self._events = LogChannel("/events", context=ctx)
        self._events_json = foxglove.Channel("/events/structured", schema=EVENT_SCHEMA, context=ctx)
        self._status = foxglove.Channel("/status", schema=STATUS_SCHEMA, context=ctx)
        try:
            self._server = foxglove.start_server(
                name=self._server_name,
                host=HOST,
                port=self._requested_port,
                capabilities=[Capability.Time],
                context=ctx,
                message_backlog_size=self._backlog,
            )
        except Exception as exc:
            raise RuntimeError(f"live view: cannot listen on {HOST}:{self._requested_port}: {exc}") from exc
        self._ctx = ctx
        log.info("live view on %s (open it in Foxglove: Open connection → Foxglove WebSocket)", self.url)
        return self

    def stop(self) -> None:
        """Stop the server and close the channels. Idempotent; later ``publish_*`` calls do nothing."""
        self._stopped = True
        server, self._server = self._server, None
        if server is None:
            return
        try:
            server.stop()
        except Exception as exc:  # never let the view break the run's shutdown
            log.warning("live view: stopping the server failed: %s", exc)
        for ch in (self._scene, self._events, self._events_json, self._status, *self._plots.values()):
            if ch is not None:
                try:
                    ch.close()
                except Exception as exc:
                    log.debug("live view: closing a channel failed: %s", exc)
        self._plots.clear()
        log.info("live view stopped (%s)", self.stats)

    def wait_for_subscriber(self, timeout_s: float | None = None, poll_s: float = 0.05) -> bool:
        """Block until a client subscribes to one of the view's channels (True), or ``timeout_s``
        passes (False; ``None`` waits for ever). Used by ``replay --view`` to start on the first viewer."""
        if not self.running:
            raise RuntimeError("live view: wait_for_subscriber() before start()")
        chans = [c for c in (self._scene, self._events, self._events_json, self._status) if c is not None]
        deadline = None if timeout_s is None else self._clock() + timeout_s
        while not any(c.has_sinks() for c in chans):
            if deadline is not None and self._clock() >= deadline:
                return False
            time.sleep(poll_s)
        return True

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _ready(self) -> bool:
        if self._server is not None:
            return True
        if not self._stopped and not self._warned_not_started:
            self._warned_not_started = True
            log.warning("live view: publish before start(); ignored")
        return False

    # ------------------------------------------------------------------ events (never throttled)
    def publish_event(self, event: Mapping[str, Any]) -> None:
        """Publish one event (a ``RunLog.event`` dict: ``t_s``, ``type``, ``vehicle``, fields; an
        optional ``level`` 1–5) at once on ``/events`` and ``/events/structured``, numbered ``#seq``;
        then a fresh ``/status`` snapshot (at most one per 50 ms: a burst coalesces into the next
        tick's). Warnings and errors also go out as a server status message (control plane, at most
        20 per second). The next scene that is due goes out before any other bulk job, so a
        status change shows within one scene period."""
        if not self._ready():
            return
        assert self._events is not None and self._events_json is not None and self._server is not None
        self._seq += 1
        t_s = float(event.get("t_s", self._last_t))
        level = event_level(event)
        text = event_text(event)
        self._events.log(
            Log(timestamp=_ts(t_s), level=_LOG_LEVELS[level], message=f"#{self._seq} {text}", name="ground_station"),
            log_time=_ns(t_s),
        )
        record = {**_jsonable(dict(event)), "seq": self._seq, "t_s": t_s, "level": level, "message": text}
        record.setdefault("type", "event")
        record.setdefault("vehicle", "")
        self._events_json.log(record, log_time=_ns(t_s))
        self._recent.append(record)
        self.stats.events += 1
        now = self._clock()
        if level >= 3:
            if now - self._server_status_window >= 1.0:
                self._server_status_window, self._server_status_count = now, 0
            if self._server_status_count < SERVER_STATUS_PER_S:  # bounded: a flood must not fill the control plane
                self._server_status_count += 1
                sid = f"event-{self._seq}"
                slevel = foxglove.StatusLevel.Error if level >= 4 else foxglove.StatusLevel.Warning
                self._server.publish_status(f"t={t_s:.2f} s {text}", slevel, id=sid)
                self.stats.server_status += 1
                self._status_ids.append(sid)
                if len(self._status_ids) > 10:
                    self._server.remove_status([self._status_ids.popleft()])
        # a fresh snapshot now, or at the next tick when one went out less than 50 ms ago
        if now - self._last_status_wall >= STATUS_MIN_INTERVAL_S:
            self._publish_status(now)
        else:
            self._next["status"] = min(self._next["status"], self._last_status_wall + STATUS_MIN_INTERVAL_S)
        self._scene_first = True  # the status change shows in the next scene that is due (≤ 1/scene_hz)

    # ------------------------------------------------------------------ ticks (rate-limited)
    def publish_tick(
        self,
        t_s: float,
        vehicles: Mapping[str, VehicleView],
        slots: Mapping[str, tuple[float, float]],
        leader_ref_xyz: tuple[float, float, float],
    ) -> None:
        """Offer one tick's state: ``t_s`` run time (s); ``vehicles`` name → view; ``slots``
        follower → its slot's world (x, y) in m (active followers only); ``leader_ref_xyz`` the
        leader's reference position (m). Cheap: keeps the state and publishes only what is due."""
        if not self._ready():
            return
        assert self._server is not None
        self.stats.ticks += 1
        self._last_t = t_s
        self._last_vehicles = vehicles
        self._last_slots = slots
        self._last_ref = leader_ref_xyz
        for name, v in vehicles.items():
            p = v.pos_m
            tr = self._trails.get(name)
            if tr is None:  # a vehicle seen for the first time: its trail, and its plot channel advertised now
                tr = self._trails[name] = _Trail(
                    p, deque(maxlen=self._trail_points), len(self._trails) % len(_TRAIL_PALETTE)
                )
                tr.points.append(Point3(x=p[0], y=p[1], z=p[2]))
                self._plot_channel(name)
                continue
            q = tr.last
            dx, dy, dz = p[0] - q[0], p[1] - q[1], p[2] - q[2]
            if dx * dx + dy * dy + dz * dz >= self._trail_step2:
                tr.last = p
                tr.points.append(Point3(x=p[0], y=p[1], z=p[2]))
        # At most one bulk publication per call (the most overdue job that has a subscriber), so
        # that no single call pays for the scene, the plots and the trajectories at once.
        now = self._clock()
        nxt = self._next
        due = sorted((j for j in ("scene", "plot", "trail", "status") if now >= nxt[j]), key=nxt.__getitem__)
        if self._scene_first and "scene" in due:
            self._scene_first = False
            due.remove("scene")
            due.insert(0, "scene")
        for job in due:
            if job == "status":
                published = self._publish_status(now)
            else:
                nxt[job] = now + self._periods[job]
                if job == "scene":
                    published = self._publish_scene(t_s, vehicles, slots, leader_ref_xyz)
                    if published:  # the clients' clock: run time, so plots and logs line up
                        self._server.broadcast_time(_ns(t_s))
                elif job == "plot":
                    published = self._publish_plots(t_s, vehicles, slots)
                else:
                    published = self._publish_trails(t_s)
            if published:
                break

    def flush(self) -> None:
        """Publish the latest state now, every bulk job (scene, plots, trajectories, status) regardless
        of the rate limits: the run's end, so that a client shows its final state (a short or fast run
        can end before a rate-limited job came due: a lockstep run of 8 s takes ≈ 0.4 s)."""
        if not self._ready() or not self._last_vehicles:
            return  # not started, or no tick yet
        now = self._clock()
        t = self._last_t
        self._publish_scene(t, self._last_vehicles, self._last_slots, self._last_ref)
        self._publish_plots(t, self._last_vehicles, self._last_slots)
        self._publish_trails(t)
        self._publish_status(now)
        for job, period in self._periods.items():
            self._next[job] = now + period

    # ------------------------------------------------------------------ builders
    def _publish_status(self, now: float) -> bool:
        assert self._status is not None
        self._next["status"] = now + self._status_period
        self._last_status_wall = now
        if not self._status.has_sinks():
            return False
        msg = {
            "t_s": self._last_t,
            "events_total": self._seq,
            "vehicles": {
                n: {
                    "kind": v.kind,
                    "status": v.status,
                    "gamma": [_finite(g) for g in v.gamma],
                    "pos_m": [_finite(x) for x in v.pos_m],
                }
                for n, v in self._last_vehicles.items()
            },
            "slots": {n: [float(s[0]), float(s[1])] for n, s in self._last_slots.items()},
            "leader_reference_m": [_finite(x) for x in self._last_ref],
            "recent_events": list(self._recent),
        }
        self._status.log(msg, log_time=_ns(self._last_t))
        self.stats.statuses += 1
        return True

    def _publish_scene(
        self,
        t_s: float,
        vehicles: Mapping[str, VehicleView],
        slots: Mapping[str, tuple[float, float]],
        ref: tuple[float, float, float],
    ) -> bool:
        assert self._scene is not None
        if not self._scene.has_sinks():
            return False
        ts = _ts(t_s)
        entities: list[SceneEntity] = []
        ids: set[str] = set()
        leader_xyz: tuple[float, float, float] | None = None
        for name, v in vehicles.items():
            entities.append(self._vehicle_entity(ts, v))
            ids.add(f"vehicle/{name}")
            if v.kind == "uav":
                leader_xyz = v.pos_m
        for name, (sx, sy) in slots.items():
            eid = f"slot/{name}"
            ids.add(eid)
            tr = self._trails.get(name)
            lines = []
            fv = vehicles.get(name)
            if fv is not None:  # the follower's error to its slot
                lines.append(
                    LinePrimitive(
                        thickness=0.006,
                        points=[Point3(x=fv.pos_m[0], y=fv.pos_m[1], z=0.02), Point3(x=sx, y=sy, z=0.02)],
                        color=_C_SLOT_LINE,
                    )
                )
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id=WORLD_FRAME,
                    id=eid,
                    spheres=[
                        SpherePrimitive(
                            pose=_pose((sx, sy, 0.02)),
                            size=_S_SLOT,
                            color=_C_SLOT[tr.colour_index] if tr is not None else _C_SLOT_LINE,
                        )
                    ],
                    lines=lines,
                )
            )
        if all(math.isfinite(x) for x in ref):
            ids.add("reference")
            lines = []
            if leader_xyz is not None:
                lines.append(
                    LinePrimitive(
                        thickness=0.006,
                        points=[
                            Point3(x=leader_xyz[0], y=leader_xyz[1], z=leader_xyz[2]),
                            Point3(x=ref[0], y=ref[1], z=ref[2]),
                        ],
                        color=_C_REF,
                    )
                )
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id=WORLD_FRAME,
                    id="reference",
                    spheres=[SpherePrimitive(pose=_pose(ref), size=_S_REF, color=_C_REF)],
                    lines=lines,
                )
            )
        if self._fence is not None:
            ids.add("geofence")
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id=WORLD_FRAME,
                    id="geofence",
                    lines=[
                        LinePrimitive(
                            type=LinePrimitiveLineType.LineList, thickness=0.01, points=self._fence, color=_C_FENCE
                        )
                    ],
                )
            )
        deletions = [SceneEntityDeletion(timestamp=ts, id=i) for i in sorted(self._shown - ids)]
        self._shown = ids  # entities of this update; a vehicle or slot that disappears is deleted
        self._scene.log(SceneUpdate(deletions=deletions, entities=entities), log_time=_ns(t_s))
        self.stats.scenes += 1
        return True

    def _vehicle_entity(self, ts: Timestamp, v: VehicleView) -> SceneEntity:
        col = _C_STATUS[v.status]
        x, y, z = v.pos_m
        q = v.quat_xyzw
        cylinders: list[CylinderPrimitive] = []
        lines: list[LinePrimitive] = []
        gmax = max((g for g in v.gamma if math.isfinite(g)), default=0.0)
        label = f"{v.name} · {v.status}" + (f" · γ={gmax:.2f}" if gmax > 0 else "")
        if v.kind == "ugv":
            body = _pose((x, y, 0.05), q)
            cubes = [CubePrimitive(pose=body, size=_S_UGV, color=col)]
            arrow_pose = _pose((x, y, 0.11), q)
            label_z = 0.3
        else:
            body = _pose((x, y, z), q)
            cubes = [CubePrimitive(pose=body, size=_S_UAV, color=col)]
            for off in _ROTOR_OFFSETS:
                ox, oy, oz = _rotate(q, off)
                cylinders.append(
                    CylinderPrimitive(
                        pose=_pose((x + ox, y + oy, z + oz), q),
                        size=_S_ROTOR,
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_C_ROTOR,
                    )
                )
            arrow_pose = _pose((x, y, z + 0.04), q)
            label_z = z + 0.3
            if z > 0.05:  # plumb line: the ground point the formation is anchored to
                lines.append(
                    LinePrimitive(
                        thickness=0.004, points=[Point3(x=x, y=y, z=z), Point3(x=x, y=y, z=0.0)], color=_C_PLUMB
                    )
                )
        arrows = [
            ArrowPrimitive(
                pose=arrow_pose,
                shaft_length=0.16,
                shaft_diameter=0.02,
                head_length=0.06,
                head_diameter=0.05,
                color=_C_ARROW,
            )
        ]
        if v.status in ("degraded", "removed"):  # the faulty ones: a red ring on the floor
            cylinders.append(
                CylinderPrimitive(
                    pose=_pose((x, y, 0.005)), size=_S_RING, bottom_scale=1.0, top_scale=1.0, color=_C_RING
                )
            )
        texts = [
            TextPrimitive(
                pose=_pose((x, y, label_z)),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_C_LABEL[v.status],
                text=label,
            )
        ]
        return SceneEntity(
            timestamp=ts,
            frame_id=WORLD_FRAME,
            id=f"vehicle/{v.name}",
            cubes=cubes,
            cylinders=cylinders,
            arrows=arrows,
            lines=lines,
            texts=texts,
        )

    def _publish_trails(self, t_s: float) -> bool:
        assert self._scene is not None
        if not self._scene.has_sinks():
            return False
        ts = _ts(t_s)
        entities = []
        for name, tr in self._trails.items():
            if len(tr.points) < 2:
                continue
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id=WORLD_FRAME,
                    id=f"trail/{name}",
                    lines=[
                        LinePrimitive(
                            type=LinePrimitiveLineType.LineStrip,
                            thickness=0.01,
                            points=list(tr.points),
                            color=_C_TRAIL[tr.colour_index],
                        )
                    ],
                )
            )
        if not entities:
            return False
        self._scene.log(SceneUpdate(entities=entities), log_time=_ns(t_s))
        self.stats.trails += 1
        return True

    def _plot_channel(self, name: str) -> foxglove.Channel:
        ch = self._plots.get(name)
        if ch is None:
            ch = self._plots[name] = foxglove.Channel(f"/plot/{name}", schema=PLOT_SCHEMA, context=self._ctx)
        return ch

    def _publish_plots(
        self, t_s: float, vehicles: Mapping[str, VehicleView], slots: Mapping[str, tuple[float, float]]
    ) -> bool:
        assert self._ctx is not None
        ns = _ns(t_s)
        published = False
        for name, v in vehicles.items():
            ch = self._plots.get(name) or self._plot_channel(name)
            if not ch.has_sinks():
                continue
            gam = [_finite(g) for g in v.gamma]
            msg: dict[str, Any] = {
                "t_s": t_s,
                "name": name,
                "kind": v.kind,
                "status": v.status,
                "status_code": STATUS_CODES[v.status],
                "x_m": _finite(v.pos_m[0]),
                "y_m": _finite(v.pos_m[1]),
                "z_m": _finite(v.pos_m[2]),
                "speed_mps": _finite(v.speed_mps),
                "gamma": gam,
                "gamma_max": max((g for g in gam if g is not None), default=0.0),
                "command": [_finite(c) for c in v.command],
            }
            if v.kind == "ugv":
                msg["formation_distance_m"] = _finite(v.formation_distance_m)
                msg["formation_angle_deg"] = _finite(v.formation_angle_deg)
                s = slots.get(name)
                msg["slot_error_m"] = _finite(math.hypot(v.pos_m[0] - s[0], v.pos_m[1] - s[1])) if s else None
                if len(v.command) >= 2:
                    msg["wheel_right_radps"] = _finite(v.command[0])
                    msg["wheel_left_radps"] = _finite(v.command[1])
            else:
                msg["pwm"] = [_finite(c) for c in v.command]
                msg["ref_z_m"] = _finite(v.ref_z_m)
            ch.log(msg, log_time=ns)
            self.stats.plots += 1
            published = True
        return published


def _jsonable(obj: Any) -> Any:
    """A JSON-safe copy: non-finite floats → None, tuples → lists, unknown objects → str."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, bool | int | str) or obj is None:
        return obj
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return str(obj)


# ---------------------------------------------------------------------- the shipped layout
def foxglove_layout(
    followers: Sequence[str] = ("f1", "f2", "f3", "f4", "f5", "f6"), leader: str = "leader"
) -> dict[str, Any]:
    """A Foxglove layout (the app's *Import from file…* JSON format) for the live view: a 3D panel on
    ``/scene``, a log panel on ``/events``, plots of formation distance/angle, speeds, γ, the
    leader's PWM and the wheel setpoints. ``config/foxglove/layout.json`` is this with the defaults."""

    def series(topic_field: str, label: str) -> dict[str, Any]:
        return {"value": topic_field, "enabled": True, "timestampMethod": "receiveTime", "label": label}

    def plot(title: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "foxglovePanelTitle": title,
            "paths": paths,
            "showXAxisLabels": True,
            "showYAxisLabels": True,
            "showLegend": True,
            "legendDisplay": "floating",
            "isSynced": True,
            "xAxisVal": "timestamp",
            "followingViewWidth": 30,
        }

    fs = list(followers)
    config: dict[str, Any] = {
        "3D!scene": {
            "foxglovePanelTitle": "Team (/scene)",
            "followMode": "follow-none",
            "followTf": WORLD_FRAME,
            "cameraState": {
                "distance": 6.5,
                "perspective": True,
                "phi": 45,
                "thetaOffset": 45,
                "target": [0, 0, 0],
                "targetOffset": [0, 0, 0],
                "targetOrientation": [0, 0, 0, 1],
                "fovy": 45,
                "near": 0.05,
                "far": 200,
            },
            "scene": {"enableStats": False, "backgroundColor": "#15171c"},
            "transforms": {},
            "topics": {"/scene": {"visible": True}},
            "layers": {
                "lab-grid": {
                    "visible": True,
                    "frameLocked": True,
                    "label": "Lab floor 4 m × 4 m (0.5 m)",
                    "instanceId": "lab-grid",
                    "layerId": "foxglove.Grid",
                    "frameId": WORLD_FRAME,
                    "size": 4,
                    "divisions": 8,
                    "lineWidth": 1,
                    "color": "#3a4a5a",
                    "position": [0, 0, 0],
                    "rotation": [0, 0, 0],
                }
            },
        },
        "RosOut!events": {
            "foxglovePanelTitle": "Events (/events)",
            "topicToRender": "/events",
            "searchTerms": [],
            "minLogLevel": 1,
        },
        "Plot!distance": plot("Formation distance (m)", [series(f"/plot/{f}.formation_distance_m", f) for f in fs]),
        "Plot!angle": plot("Formation angle (deg)", [series(f"/plot/{f}.formation_angle_deg", f) for f in fs]),
        "Plot!speed": plot("Speed (m/s)", [series(f"/plot/{n}.speed_mps", n) for n in [leader, *fs]]),
        "Plot!gamma": plot("γ, worst actuator", [series(f"/plot/{f}.gamma_max", f) for f in fs]),
        "Plot!pwm": plot(f"{leader} PWM", [series(f"/plot/{leader}.pwm[{i}]", f"u{i + 1}") for i in range(4)]),
        "Plot!wheels": plot(
            "Wheel setpoints (rad/s)",
            [
                s
                for f in fs
                for s in (
                    series(f"/plot/{f}.wheel_right_radps", f"{f} R"),
                    series(f"/plot/{f}.wheel_left_radps", f"{f} L"),
                )
            ],
        ),
    }

    def column(ids: list[str]) -> Any:
        if len(ids) == 1:
            return ids[0]
        return {"direction": "column", "first": ids[0], "second": column(ids[1:]), "splitPercentage": 100.0 / len(ids)}

    layout = {
        "direction": "row",
        "splitPercentage": 55,
        "first": {"direction": "column", "first": "3D!scene", "second": "RosOut!events", "splitPercentage": 70},
        "second": column(["Plot!distance", "Plot!angle", "Plot!speed", "Plot!gamma", "Plot!pwm", "Plot!wheels"]),
    }
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": layout,
    }


def write_layout(path: str, **kwargs: Any) -> None:
    """Write :func:`foxglove_layout` as indented JSON to ``path``."""
    with open(path, "w", encoding="utf-8") as f:
        json.dump(foxglove_layout(**kwargs), f, indent=2, ensure_ascii=False)
        f.write("\n")
