"""Replay: re-run the ground station on a recorded run and report where its commands differ.

``ground-station replay RUN_DIR`` reads the run's ``config.json`` and ``log.mcap`` and drives the
very same :class:`~ground_station.runner.ExperimentRunner` tick by tick with the recorded inputs:
the tick index and time (``/tick``), every mocap frame the loop consumed (``/mocap``) and every
vehicle message it drained (``/reports/<vehicle>``). No world, no sockets: the commands the replay
computes are captured and compared, one by one, with the recorded ``/command/<vehicle>`` and
``/stop/<vehicle>`` messages.
A lockstep run replays exactly (the regression check for controller changes); so does a real-time
run, on the timing it had: its ticks at their recorded times, each control tick advancing the
mission by the period measured then, from the loop's recorded origin (the ``start`` event), with the
landing begun where it began (the ``landing`` event) and the operator's commands (``ctl``, keys:
e-stop, land, pause, resume) applied at the ticks they were.

``replay --view`` also streams the replay to the Foxglove live view
(:class:`~ground_station.liveview.LiveView`, the very publishing code of a live run: same channels,
schemas and drop policy) at a chosen rate (1.0 = the run's own pace, 10 = ten times faster, or as
fast as it computes). The scene, the plots and the status come from the re-run (identical to the
recording for a lockstep run); the event log is the recording's own (``/events/structured``), each
event published when the replay reaches its time, so the view shows what happened in the run
(start, preflight, operator commands, decisions, stops) even where a replay cannot recompute it.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.base import DriverContext, MocapSource, Transport
from drivers.url import DriverUrl

from .clock import ManualClock, MonotonicClock
from .config import ExperimentConfig, load_config_dict
from .control_channel import OperatorCommand
from .logread import LogEnd, LogReadError, LogScan
from .messages import (
    ArmAck,
    ArmCommand,
    Command,
    FaultReport,
    Heartbeat,
    LinkCommand,
    LinkReport,
    MocapFrame,
    MotorPwmCommand,
    RigidBodyPose,
    StopAck,
    StopCommand,
    Telemetry,
    WheelSpeedCommand,
)

if TYPE_CHECKING:
    from .runner import ExperimentRunner


class ReplayError(ValueError):
    """The run directory cannot be replayed (missing or unreadable files); the text says which."""


def _ns(t: float) -> int:
    return round(t * 1e9)


class _RecordedMocap(MocapSource):
    scheme = "recorded"

    def __init__(self, clock: ManualClock, frames: dict[int, MocapFrame]) -> None:
        super().__init__(DriverUrl.parse("recorded://"), DriverContext(clock))
        self.frames = frames
        self.clock = clock

    def _poll(self) -> MocapFrame | None:
        return self.frames.get(_ns(self.clock.now()))


class _RecordedTransport(Transport):
    scheme = "recorded"

    def __init__(self, vehicle: str, clock: ManualClock, reports: dict[int, list[LinkReport]]) -> None:
        super().__init__(DriverUrl.parse("recorded://" + vehicle), vehicle, DriverContext(clock))
        self.reports = reports
        self.clock = clock
        self.sent: list[Command] = []

    def _send(self, command: LinkCommand) -> None:
        if not isinstance(command, ArmCommand):  # a replay never arms; only the loop's commands count
            self.sent.append(command)

    def _poll(self) -> list[LinkReport]:
        return self.reports.pop(_ns(self.clock.now()), [])


@dataclass
class Recording:
    config: dict[str, Any]
    ticks: list[tuple[int, float]] = field(default_factory=list)
    frames: dict[int, MocapFrame] = field(default_factory=dict)
    reports: dict[str, dict[int, list[LinkReport]]] = field(default_factory=lambda: defaultdict(dict))
    commands: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    events: list[dict[str, Any]] = field(default_factory=list)  # /events/structured, as recorded
    log_end: LogEnd | None = None  # how the log ended (complete, or cut off where the run died)


def _messages(path: Path, rec: Recording) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """The log's messages in the order they were written, also from a run that died (:class:`LogScan`)."""
    scan = LogScan(path)
    try:
        for _schema, channel, message in scan:
            yield channel.topic, message.log_time, json.loads(message.data)
    except LogReadError as exc:
        raise ReplayError(str(exc)) from exc
    rec.log_end = scan.end


def _report(vehicle: str, d: dict[str, Any]) -> LinkReport:
    if d["type"] == "fault":
        return FaultReport(vehicle, d["t_s"], tuple(d["gamma"]), d["seq"])
    if d["type"] == "heartbeat":
        return Heartbeat(vehicle, d["t_s"], d["seq"])
    if d["type"] == "stop_ack":
        return StopAck(vehicle, d["t_s"], d["reason"], d["seq"])
    if d["type"] == "arm_ack":
        return ArmAck(vehicle, d["t_s"], d["armed"], d["accepted"], d["seq"])
    return Telemetry(vehicle, d["t_s"], tuple((k, v) for k, v in d["values"]))


def load_recording(run: Path) -> Recording:
    run_dir = run.parent if run.suffix == ".mcap" else run
    mcap_path = run if run.suffix == ".mcap" else run / "log.mcap"
    for p in (run_dir / "config.json", mcap_path):
        if not p.exists():
            raise ReplayError(f"{p}: missing (a run directory holds config.json and log.mcap)")
    try:
        rec = Recording(json.loads((run_dir / "config.json").read_text()))
    except (ValueError, OSError) as exc:  # cut or corrupt JSON (not UTF-8 either), unreadable
        raise ReplayError(f"{run_dir / 'config.json'}: not the run's config ({exc})") from None
    for topic, t_ns, d in _messages(mcap_path, rec):
        if topic == "/tick":
            rec.ticks.append((d["k"], d["t_s"]))
        elif topic == "/mocap":
            bodies = tuple(
                RigidBodyPose(
                    b["id"], tuple(b["pos_m"]), tuple(b["quat_xyzw"]), b["valid"], b.get("mean_error_m", 0.0),
                    b.get("name", ""),
                )
                for b in d["bodies"]
            )  # fmt: skip
            rec.frames[t_ns] = MocapFrame(d["t_s"], d["frame_number"], bodies, d["latency_s"])
        elif topic.startswith("/reports/"):
            v = topic.split("/", 2)[2]
            rec.reports[v].setdefault(t_ns, []).append(_report(v, d))
        elif topic.startswith(("/command/", "/stop/")):  # one list a vehicle, in the order they were sent
            rec.commands[topic.split("/", 2)[2]].append(d)
        elif topic == "/events/structured":
            rec.events.append(d)
    if not rec.ticks:
        raise ReplayError(f"{mcap_path}: no /tick messages (recorded by an older version, or outputs.mcap was off)")
    if rec.log_end is not None and not rec.log_end.complete:
        # A run that died: the last tick's records may be cut (they are written together, after its
        # commands): it is dropped, with whatever it recorded. Every earlier tick is whole.
        _k, t_last = rec.ticks.pop()
        for name, cmds in rec.commands.items():
            rec.commands[name] = [c for c in cmds if c["t_s"] < t_last]
        if not rec.ticks:
            raise ReplayError(f"{mcap_path}: {rec.log_end.describe()}; not one whole tick to replay")
    return rec


def _as_dict(c: Command) -> dict[str, Any]:
    if isinstance(c, MotorPwmCommand):
        return {"t_s": c.t_s, "pwm": list(c.pwm)}
    if isinstance(c, WheelSpeedCommand):
        return {"t_s": c.t_s, "right_radps": c.right_radps, "left_radps": c.left_radps}
    assert isinstance(c, StopCommand)
    return {"t_s": c.t_s, "reason": c.reason, "repeat": c.repeat}


def _differs(a: dict[str, Any], b: dict[str, Any], tol: float) -> bool:
    if a.keys() != b.keys():
        return True
    for k, va in a.items():
        vb = b[k]
        if isinstance(va, list):
            if len(va) != len(vb) or any(abs(x - y) > tol for x, y in zip(va, vb, strict=True)):
                return True
        elif isinstance(va, float) and isinstance(vb, (int, float)):
            if not (abs(va - vb) <= tol or (math.isnan(va) and math.isnan(vb))):
                return True
        elif va != vb:
            return True
    return False


class _Playback:
    """``replay --view``: paces the ticks on the wall clock (``rate`` × the run's pace; None: no
    pacing) and publishes the recorded events to the view as the replay reaches their time."""

    def __init__(self, view: Any, events: list[dict[str, Any]], rate: float | None) -> None:
        if rate is not None and not rate > 0:
            raise ValueError(f"replay rate must be > 0 (or None for as fast as possible), got {rate}")
        self.view = view
        self.events = sorted(events, key=lambda e: float(e.get("t_s", 0.0)))  # stable: journal order kept
        self.rate = rate
        self.published = 0
        self.wall: MonotonicClock | None = None
        self.t0 = 0.0
        self.t_last = 0.0

    def _events_until(self, t: float) -> None:
        while self.published < len(self.events) and float(self.events[self.published].get("t_s", 0.0)) <= t:
            self.view.publish_event(self.events[self.published])
            self.published += 1

    def before_tick(self, t: float) -> None:
        if self.wall is None:
            self.wall, self.t0 = MonotonicClock(spin_s=0.0), t
        elif self.rate is not None:
            self.wall.sleep_until((t - self.t0) / self.rate)
        self.t_last = t
        self._events_until(t)

    def finish(self) -> dict[str, Any]:
        self._events_until(math.inf)  # the exit path's events (stop_all, …) come after the last tick
        self.view.flush()  # the final state, as a live run ends
        wall_s = self.wall.now() if self.wall is not None else 0.0
        run_s = self.t_last - self.t0
        return {
            "url": self.view.url,
            "rate": self.rate if self.rate is not None else "max",
            "events_published": self.published,
            "scenes_published": self.view.stats.scenes,
            "wall_s": round(wall_s, 3),
            "achieved_rate": round(run_s / wall_s, 2) if wall_s > 0 else None,
        }


def replay_config(rec: Recording, overrides: list[str] | None = None) -> ExperimentConfig:
    """The recorded run's configuration as a replay runs it: lockstep, recorded mocap and reports for
    every vehicle, no log of its own, nothing forwarded."""
    raw = dict(rec.config)
    raw["mode"] = "lockstep"
    raw["outputs"] = {**raw.get("outputs", {}), "mcap": False, "figures": False}
    raw["mocap"] = {"source": "sim://"}
    raw["realtime"] = {**raw.get("realtime", {}), "spawn_fleet": False}
    for v in raw["vehicles"]:  # the dump is already layered: the type names have done their work
        v.pop("type", None)
        if str(v.get("transport", "")).split("://")[0] != "loopback":
            v["transport"] = "loopback://" + v["name"]
        v["forward_mocap"] = False  # poses forwarded to an autopilot are not commands: nothing to compare
    return load_config_dict(raw, "config.json", overrides or [])


@dataclass
class Rerun:
    """A replay's runner after its last tick (inside :func:`rerun`: its run directory still exists)."""

    runner: ExperimentRunner
    transports: dict[str, _RecordedTransport]
    playback: _Playback | None


@contextmanager
def rerun(
    rec: Recording, cfg: ExperimentConfig, view: Any = None, rate: float | None = 1.0
) -> Iterator[Rerun]:
    """Drive an :class:`ExperimentRunner` (in a temporary directory) through the recorded ticks with the
    recorded inputs; yields it after the last tick, its series readable (:meth:`Series.finish`)."""
    from .runner import ExperimentRunner

    clock = ManualClock()  # set to each recorded tick's time
    mocap = _RecordedMocap(clock, rec.frames)
    transports = {
        v.name: _RecordedTransport(v.name, clock, dict(rec.reports.get(v.name, {}))) for v in cfg.vehicles if v.enabled
    }
    playback = _Playback(view, rec.events, rate) if view is not None else None
    with tempfile.TemporaryDirectory() as d:
        runner = ExperimentRunner(cfg, Path(d), clock=clock, drivers=(mocap, dict(transports)), liveview=view)
        runner.log.sink = None  # the view gets the recording's events (playback), not the re-run's
        # the loop's origin and its control periods as the run had them (real time: measured ones)
        start = next((e for e in rec.events if e.get("type") == "start"), {})
        t_start = float(start.get("t_start_s", start.get("t_s", 0.0)))
        runner.begin_loop(t_start, measured_dt=rec.config.get("mode") == "realtime")
        # a real-time run's end: the leader's landing began before the first tick past the duration
        landing = next((e for e in rec.events if e.get("type") == "landing"), None)
        n_ticks = round(cfg.duration_s * cfg.inner_rate_hz)
        # the operator's commands (ctl, keys), at the tick they were applied (an event's t_s is that
        # tick's time to 1 µs); a fault injection is refused (no world), as only the fleet acted on it
        operator: dict[float, tuple[float, list[OperatorCommand]]] = {}
        for e in rec.events:
            if e.get("type") == "operator_command":
                at = float(e.get("at_s", e["t_s"]))  # at_s: the tick's time at full precision
                entry = operator.setdefault(round(at, 6), (at, []))
                entry[1].append(OperatorCommand(str(e["cmd"]), tuple(e.get("args", ()))))
        mocap.open()
        for tr in transports.values():
            tr.open()
        for k, t in rec.ticks:
            if playback is not None:
                playback.before_tick(t)
            if landing is not None and k >= n_ticks and runner.landing_since is None:
                runner.begin_landing(float(landing.get("since_s", landing["t_s"])))
            clock.t = t
            due = operator.pop(round(t, 6), None)
            if due is not None:
                runner.operator_queue.extend(due[1])
                runner._operator(t)
                if runner.aborted:
                    break  # an e-stop: the run's loop ended here, before this tick
            runner._tick(k, t)
            if runner.aborted:
                break
        # Commands left are those after the last recorded tick: an e-stop ends the loop before its
        # tick runs. (A cut log's are those of its dropped last tick: not applied.)
        left = sorted(operator.values(), key=lambda e: e[0]) if rec.log_end is None or rec.log_end.complete else []
        for at, cmds in left:
            if runner.aborted:
                break
            clock.t = at
            runner.operator_queue.extend(cmds)
            runner._operator(at)
        runner.series.finish()
        try:
            yield Rerun(runner, transports, playback)
        finally:
            runner.log.close()
            runner.series.store.remove()


def replay(
    run: Path,
    tolerance: float = 0.0,
    max_diffs: int = 20,
    overrides: list[str] | None = None,
    view: Any = None,
    rate: float | None = 1.0,
) -> dict[str, Any]:
    """Replay a recorded run; returns a report (``identical``, per-vehicle counts, first differences).

    ``overrides`` (``dotted.path=value``) change the configuration for the replay, e.g. to see what
    a new controller gain would have commanded on the recorded data.

    ``view``: a started :class:`~ground_station.liveview.LiveView` to stream the replay to, paced at
    ``rate`` × the run's own pace (``None``: as fast as it computes); the report then has a ``view``
    entry (what was published, the achieved rate)."""
    rec = load_recording(run)
    cfg = replay_config(rec, overrides)
    with rerun(rec, cfg, view, rate) as r:
        report = {"run": str(run), **compare(rec, r.transports, tolerance, max_diffs)}
    if r.playback is not None:
        report["view"] = r.playback.finish()
    return report


def compare(
    rec: Recording, transports: dict[str, _RecordedTransport], tolerance: float = 0.0, max_diffs: int = 20
) -> dict[str, Any]:
    """The replay's commands against the recorded ones, vehicle by vehicle."""
    report: dict[str, Any] = {"ticks": len(rec.ticks), "tolerance": tolerance, "vehicles": {}}
    if rec.log_end is not None and not rec.log_end.complete:
        report["log"] = rec.log_end.describe() + f"; its last tick dropped, {len(rec.ticks)} whole ticks replayed"
    diffs: list[dict[str, Any]] = []
    identical = True
    for name, tr in transports.items():
        recorded = rec.commands.get(name, [])
        # the recording ends with the stop commands of the run's exit path, which the replay does not run
        replayed = [_as_dict(c) for c in tr.sent]
        n = min(len(recorded), len(replayed))
        bad = [i for i in range(n) if _differs(replayed[i], recorded[i], tolerance)]
        extra_recorded = [c for c in recorded[n:] if "reason" not in c]
        ok = not bad and len(replayed) <= len(recorded) and not extra_recorded
        identical &= ok
        report["vehicles"][name] = {
            "recorded": len(recorded),
            "replayed": len(replayed),
            "differing": len(bad),
            "identical": ok,
        }
        for i in bad[: max(0, max_diffs - len(diffs))]:
            diffs.append({"vehicle": name, "index": i, "recorded": recorded[i], "replayed": replayed[i]})
    report["identical"] = identical
    report["first_differences"] = diffs
    return report
