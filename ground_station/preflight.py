"""Preflight: the go/no-go checks of a real-time run, before anything moves.

Run with the mocap source and every transport open, over a short window on the run's clock:

* **mocap** — every configured rigid body tracked, at no less than ``min_mocap_rate_hz``, not
  jumping (no step above ``max_jump_m`` between consecutive frames), and not stale (its last frame
  younger than ``max_age_s`` at the end of the window);
* **link** — every vehicle heard from during the window (a report or heartbeat), its transport's own
  liveness (when it has one) alive, and signed where the URL asks for a key;
* **ids** — no two vehicles share a transport endpoint, MAVLink system id, CAN node or Zenoh key, and
  no other ground station on this machine holds the same ones (a lock per id, released at exit);
* **limits** — hover needs at most 80 % of the PWM range; rates in integer ratios (the config already
  enforces them); wheel limits positive.

The result is a list of :class:`Check`; :func:`go` is True when all passed. :func:`table` renders
the go/no-go table the operator confirms.
"""

from __future__ import annotations

import fcntl
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from drivers.url import DriverUrl

from .config import ExperimentConfig, UavVehicleConfig, mavlink_endpoints, serial_line_load
from .linkcheck import LinkWatch, verdict

LOCK_DIR = Path(os.environ.get("FTCC_LOCK_DIR", "/tmp/ftcc-ground-station-locks"))


@dataclass(frozen=True, slots=True)
class Check:
    check: str
    subject: str
    ok: bool
    detail: str


def go(checks: Sequence[Check]) -> bool:
    return all(c.ok for c in checks)


def table(checks: Sequence[Check], title: str = "PREFLIGHT") -> str:
    w1 = max(len("check"), *(len(c.check) for c in checks))
    w2 = max(len("subject"), *(len(c.subject) for c in checks))
    lines = [f"{'check':<{w1}}  {'subject':<{w2}}  go?    detail"]
    for c in checks:
        lines.append(f"{c.check:<{w1}}  {c.subject:<{w2}}  {'GO   ' if c.ok else 'NO-GO'}  {c.detail}")
    lines.append(f"{title}: GO" if go(checks) else f"{title}: NO-GO")
    return "\n".join(lines)


ENDPOINT_IDS = ("serial:", "tcp:", "udp:")
"""Identities of MAVLink endpoints, which several vehicles may share (the config checks how:
``ground_station.config``, ``drivers.mavlink_endpoint``); the other identities are one vehicle's."""


def identities(cfg: ExperimentConfig) -> dict[str, list[str]]:
    """Per vehicle, the identities it occupies on the wire (endpoint, system id, node, key)."""
    out: dict[str, list[str]] = {}
    for i, v in enumerate(cfg.vehicles):
        if not v.enabled:
            continue
        u = DriverUrl.parse(v.transport)
        ids: list[str] = []
        if u.scheme == "mavlink+serial":
            ids.append(f"serial:{u.path}")
        elif u.scheme.startswith("mavlink+tcp"):
            ids.append(f"tcp:{u.host}:{u.port}")
        elif u.scheme.startswith("mavlink+"):
            ids.append(f"udp:{u.host}:{u.port}")
        if u.scheme.startswith("mavlink+"):
            ids.append(f"mavlink-sysid:{u.param('sysid', str(1 + i))}")
        elif u.scheme.startswith("can+"):
            ids.append(f"can-node:{u.host}:{u.port}:{u.param('channel', '')}:{u.param('node', str(i + 1))}")
        elif u.scheme == "zenoh":
            ids.append(f"zenoh-key:{u.param('prefix', 'ftcc')}/{v.name}")
        else:
            ids.append(f"{u.scheme}:{u.host or v.name}")
        ids.append(f"rigid-body:{v.rigid_body_id}")
        out[v.name] = ids
    return out


class IdLocks:
    """Exclusive locks (``flock``) on every identity, so a second ground station on this machine
    driving the same vehicles is refused at preflight."""

    def __init__(self) -> None:
        self.files: list[IO[str]] = []
        self.held: set[str] = set()

    def acquire(self, ident: str) -> str | None:
        """Lock ``ident``; returns None, or the reason it is held. Again for one held already: None."""
        if ident in self.held:
            return None
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        path = LOCK_DIR / (ident.replace("/", "_").replace(":", "_") + ".lock")
        fh = open(path, "a+")  # noqa: SIM115 - held until release()
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "?"
            fh.close()
            return f"held by another ground station (pid {holder})"
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        self.files.append(fh)
        self.held.add(ident)
        return None

    def release(self) -> None:
        for fh in self.files:
            fcntl.flock(fh, fcntl.LOCK_UN)
            fh.close()
        self.files.clear()
        self.held.clear()


def static_checks(cfg: ExperimentConfig, locks: IdLocks | None) -> list[Check]:
    checks: list[Check] = []
    ids = identities(cfg)
    seen: dict[str, str] = {}
    for name, idents in ids.items():
        problems = []
        for ident in idents:
            shared = ident.startswith(ENDPOINT_IDS) and ident in seen  # one MAVLink endpoint, several vehicles
            if ident in seen and not shared:
                problems.append(f"{ident} also used by {seen[ident]}")
            seen.setdefault(ident, name)
            if locks is not None and not shared:
                why = locks.acquire(ident)
                if why is not None:
                    problems.append(f"{ident} {why}")
        checks.append(Check("ids", name, not problems, "; ".join(problems) or ", ".join(idents)))
    for v in cfg.vehicles:
        if isinstance(v, UavVehicleConfig):
            p = v.quadrotor_params()
            share = (p.hover_pwm - p.pwm_min) / (p.pwm_max - p.pwm_min)
            checks.append(
                Check(
                    "limits", v.name, share <= 0.8, f"hover at {share:.0%} of the PWM range [{p.pwm_min}, {p.pwm_max}]"
                )
            )
        else:
            checks.append(
                Check("limits", v.name, v.limits.wheel_speed_radps > 0, f"|wheel| ≤ {v.limits.wheel_speed_radps} rad/s")
            )
    from drivers.mavlink import DEFAULT_BAUD, SERIAL_MAX_LOAD

    for key, line in mavlink_endpoints(cfg).items():
        if not key.startswith("serial:"):
            continue
        load = sum(serial_line_load(cfg, i) for i in line)  # the config was refused before if it cannot be computed
        baud = DriverUrl.parse(cfg.vehicles[line[0]].transport).param_int("baud", DEFAULT_BAUD)
        whose = "" if len(line) == 1 else f" (shared by {', '.join(cfg.vehicles[i].name for i in line)})"
        for i in line:
            detail = f"serial at {baud} baud: {load:.0%} in use{whose}"
            checks.append(Check("line", cfg.vehicles[i].name, load <= SERIAL_MAX_LOAD, detail))
    return checks


def live_checks(
    runner: Any,
    window_s: float,
    min_rate_hz: float,
    max_jump_m: float,
    max_age_s: float,
    vehicles: Sequence[str] | None = None,
) -> list[Check]:
    """Watch the open mocap source (``runner.mocap``; None: no mocap rows) and transports
    (``runner.transports``) for ``window_s`` seconds of ``runner.clock``; ``vehicles``: only these
    vehicles' rigid bodies (default: every enabled vehicle's)."""
    cfg: ExperimentConfig = runner.cfg
    clock = runner.clock
    bodies = {v.name: v.rigid_body_id for v in cfg.vehicles if v.enabled and (vehicles is None or v.name in vehicles)}
    if runner.mocap is None:
        bodies = {}
    count = dict.fromkeys(bodies.values(), 0)
    last_pos: dict[int, tuple[float, float, float]] = {}
    last_t: dict[int, float] = {}
    jump = dict.fromkeys(bodies.values(), 0.0)
    watches = {name: LinkWatch() for name in runner.transports}
    t0 = clock.now()
    while clock.now() - t0 < window_s:
        frame = runner.mocap.latest() if runner.mocap is not None else None
        if frame is not None:
            for b in frame.bodies:
                if b.body_id not in count or not b.tracking_valid:
                    continue
                count[b.body_id] += 1
                if b.body_id in last_pos:
                    jump[b.body_id] = max(jump[b.body_id], math.dist(b.pos_m, last_pos[b.body_id]))
                last_pos[b.body_id] = b.pos_m
                last_t[b.body_id] = clock.now()
        for name, tr in runner.transports.items():
            watches[name].add(tr.poll())
        clock.sleep_until(clock.now() + 0.005)
    now = clock.now()
    elapsed = max(now - t0, 1e-9)
    checks: list[Check] = []
    for name, body in bodies.items():
        rate = count[body] / elapsed
        age = now - last_t[body] if body in last_t else math.inf
        if count[body] == 0:
            checks.append(Check("mocap", name, False, f"rigid body {body} not seen"))
        elif age > max_age_s:
            checks.append(Check("mocap", name, False, f"rigid body {body} stale: last frame {age:.2f} s ago"))
        elif rate < min_rate_hz:
            checks.append(Check("mocap", name, False, f"rigid body {body} at {rate:.0f} Hz (< {min_rate_hz:.0f} Hz)"))
        elif jump[body] > max_jump_m:
            checks.append(Check("mocap", name, False, f"rigid body {body} jumped {jump[body]:.3f} m between frames"))
        else:
            checks.append(
                Check("mocap", name, True, f"rigid body {body} at {rate:.0f} Hz, max step {jump[body] * 1e3:.1f} mm")
            )
    checks += place_checks(cfg, {name: last_pos[b] for name, b in bodies.items() if b in last_pos})
    for name, tr in runner.transports.items():
        ok, detail = verdict(tr, watches[name], window_s, now)
        checks.append(Check("link", name, ok, detail))
    checks += battery_checks(cfg, {name: w.battery_v for name, w in watches.items()}, window_s)
    return checks


def battery_checks(cfg: ExperimentConfig, volts: dict[str, float | None], window_s: float) -> list[Check]:
    """Each vehicle with ``battery`` limits: its last reported voltage at or above ``warn_v`` (a run
    started on a battery already low would be cut short by it)."""
    checks: list[Check] = []
    for v in cfg.vehicles:
        if v.battery is None or v.name not in volts:
            continue
        b, got = v.battery, volts[v.name]
        if got is None:
            checks.append(Check("battery", v.name, False, f"no voltage reported in {window_s:.1f} s"))
        elif got < b.warn_v:
            checks.append(Check("battery", v.name, False, f"{got:.2f} V, below its warning {b.warn_v:g} V: charge it"))
        else:
            limits = f"warning {b.warn_v:g} V, critical {b.critical_v:g} V"
            checks.append(Check("battery", v.name, True, f"{got:.2f} V ({limits})"))
    return checks


def place_checks(cfg: ExperimentConfig, seen_m: dict[str, tuple[float, float, float]]) -> list[Check]:
    """Where the vehicles seen by the mocap stand: each within ``realtime.preflight.max_start_offset_m``
    (on the ground) of its configured ``initial_pose`` — the leader's path and the formation start
    from there, so a robot put down elsewhere would be driven across the lab at the start — and inside
    the geofence (``safety.geofence``), where one is configured."""
    from .geofence import Geofence

    tol = cfg.realtime.preflight.max_start_offset_m
    fence = Geofence.from_config(cfg.safety.geofence) if cfg.safety.geofence is not None else None
    checks: list[Check] = []
    for v in cfg.vehicles:
        if v.name not in seen_m:
            continue
        x, y, z = seen_m[v.name]
        ip = v.initial_pose
        off = math.hypot(x - ip.x_m, y - ip.y_m)
        checks.append(
            Check(
                "start",
                v.name,
                off <= tol,
                f"{off:.2f} m from its initial_pose ({ip.x_m:g}, {ip.y_m:g}) m"
                + ("" if off <= tol else f" (> {tol:g} m): put it there or correct initial_pose"),
            )
        )
        if fence is not None:
            why = fence.breach(x, y, z)
            where = f"at ({x:.2f}, {y:.2f}, {z:.2f}) m"
            checks.append(
                Check("fence", v.name, why is None, f"{where}, inside" if why is None else f"{where}, outside: {why}")
            )
    return checks
