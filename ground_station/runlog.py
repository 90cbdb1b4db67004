"""The run's record: ``log.mcap`` (JSON messages, Foxglove schemas where they fit) and ``events.jsonl``.

Crash safety: the MCAP writer uses small chunks, so a killed process leaves every completed chunk
readable by a streaming reader; every event is also appended and flushed to ``events.jsonl`` as it
happens.

Topics (schema in brackets):

* ``/mocap`` [gs.MocapFrame] — every mocap frame the loop consumed (all bodies);
* ``/pose/<vehicle>`` [foxglove.PoseInFrame] — estimated pose at the control rate;
* ``/estimate`` [gs.Estimates] — every vehicle's estimate (position, velocity, Euler, age);
* ``/reference/<vehicle>`` [gs.Reference] — reference position/velocity (leader: trajectory; follower: slot);
* ``/command/<vehicle>`` [gs.MotorPwm | gs.WheelSpeed | gs.Stop] — every command sent;
* ``/formation/<follower>`` [gs.Formation] — distance/angle to the leader and slot error;
* ``/events`` [foxglove.Log] and ``/events/structured`` [gs.Event] — decisions, faults, warnings.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
        },
    },
    "foxglove.Log": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
        },
    },
    "gs.MocapFrame": {
        "type": "object",
        "properties": {
            "t_s": {"type": "number"},
            "frame_number": {"type": "integer"},
            "latency_s": {"type": "number"},
            "bodies": {"type": "array", "items": {"type": "object"}},
        },
    },
    "gs.Estimates": {"type": "object", "properties": {"t_s": {"type": "number"}, "vehicles": {"type": "object"}}},
    "gs.Reference": {
        "type": "object",
        "properties": {"t_s": {"type": "number"}, "pos_m": {"type": "array"}, "vel_mps": {"type": "array"}},
    },
    "gs.MotorPwm": {"type": "object", "properties": {"t_s": {"type": "number"}, "pwm": {"type": "array"}}},
    "gs.WheelSpeed": {
        "type": "object",
        "properties": {
            "t_s": {"type": "number"},
            "right_radps": {"type": "number"},
            "left_radps": {"type": "number"},
        },
    },
    "gs.Stop": {"type": "object", "properties": {"t_s": {"type": "number"}, "reason": {"type": "string"}}},
    "gs.Formation": {
        "type": "object",
        "properties": {
            "t_s": {"type": "number"},
            "distance_m": {"type": "number"},
            "angle_deg": {"type": "number"},
            "slot_error_m": {"type": "number"},
        },
    },
    "gs.Event": {"type": "object", "properties": {"t_s": {"type": "number"}, "type": {"type": "string"}}},
}


def _stamp(t_s: float) -> dict[str, int]:
    sec = math.floor(t_s)
    return {"sec": int(sec), "nsec": round((t_s - sec) * 1e9)}


def _ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


class RunLog:
    """Writes the run's MCAP log and event journal. ``enabled=False`` keeps events only in memory."""

    def __init__(self, run_dir: Path, mcap: bool = True, chunk_size: int = 32 * 1024) -> None:
        self.run_dir = run_dir
        self.events: list[dict[str, Any]] = []
        self._events_file: IO[str] = open(run_dir / "events.jsonl", "w", buffering=1)  # noqa: SIM115
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0
        if mcap:
            self._file = open(run_dir / "log.mcap", "wb")  # noqa: SIM115
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.NONE)
            self._writer.start(profile="", library="ftcc-ground-station")

    def _channel(self, topic: str, schema: str) -> int:
        ch = self._channels.get(topic)
        if ch is not None:
            return ch
        assert self._writer is not None
        sid = self._schemas.get(schema)
        if sid is None:
            sid = self._writer.register_schema(
                name=schema, encoding="jsonschema", data=json.dumps(SCHEMAS[schema]).encode()
            )
            self._schemas[schema] = sid
        ch = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._channels[topic] = ch
        return ch

    def log(self, topic: str, schema: str, t_s: float, payload: dict[str, Any]) -> None:
        if self._writer is None:
            return
        ch = self._channel(topic, schema)
        ns = _ns(t_s)
        self._writer.add_message(ch, log_time=ns, data=json.dumps(payload).encode(), publish_time=ns)
        self.messages += 1

    def pose(self, vehicle: str, t_s: float, pos: tuple[float, ...], quat_xyzw: tuple[float, ...]) -> None:
        self.log(
            f"/pose/{vehicle}",
            "foxglove.PoseInFrame",
            t_s,
            {
                "timestamp": _stamp(t_s),
                "frame_id": "world",
                "pose": {
                    "position": dict(zip("xyz", pos, strict=True)),
                    "orientation": dict(zip("xyzw", quat_xyzw, strict=True)),
                },
            },
        )

    def event(self, t_s: float, type_: str, vehicle: str = "", level: int = 2, **fields: Any) -> dict[str, Any]:
        """Record an event (decision, fault, warning): journal, MCAP and the in-memory list."""
        ev: dict[str, Any] = {"t_s": round(t_s, 6), "type": type_, "vehicle": vehicle, **fields}
        self.events.append(ev)
        self._events_file.write(json.dumps(ev) + "\n")
        text = f"{type_} {vehicle} " + " ".join(f"{k}={v}" for k, v in fields.items())
        self.log(
            "/events",
            "foxglove.Log",
            t_s,
            {
                "timestamp": _stamp(t_s),
                "level": level,
                "message": text.strip(),
                "name": "ground_station",
                "file": "",
                "line": 0,
            },
        )
        self.log("/events/structured", "gs.Event", t_s, ev)
        return ev

    def close(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._writer = None
        if self._file is not None:
            self._file.close()
            self._file = None
        if not self._events_file.closed:
            self._events_file.close()
