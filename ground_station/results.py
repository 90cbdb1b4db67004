"""What a run leaves behind: ``summary.json`` and the paper-style figures in ``figures/``."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .runner import ExperimentRunner


def _percentiles(values: Sequence[float]) -> dict[str, float]:
    if not values:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    a = np.asarray(values)
    return {
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


def _r(x: float, nd: int = 4) -> float:
    return round(float(x), nd)


def _strict(o: Any) -> Any:
    """NaN/inf (e.g. a pose never measured) become null: summary.json stays strict JSON."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _strict(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_strict(v) for v in o]
    return o


def build_summary(run: ExperimentRunner) -> dict[str, Any]:
    cfg = run.cfg
    s = run.series
    t = np.asarray(s.t)
    window = t >= (t[-1] - cfg.outputs.metrics_window_s) if len(t) else np.zeros(0, dtype=bool)
    vehicles: dict[str, Any] = {}
    from .coordinator import STATUS_FOR_SUMMARY

    statuses = {v.name: STATUS_FOR_SUMMARY.get(run.coord.status(v.name), "active") for v in cfg.vehicles}
    for v in cfg.vehicles:
        if not v.enabled:
            continue
        p = s.pos.get(v.name, [(math.nan, math.nan, math.nan)])[-1]
        e = run.tracker.estimate(v.rigid_body_id, run.clock.now())
        if v.kind == "uav":
            pose = {"x_m": _r(p[0]), "y_m": _r(p[1]), "z_m": _r(p[2])}
        else:
            pose = {"x_m": _r(p[0]), "y_m": _r(p[1]), "heading_deg": _r(math.degrees(e.euler_rad[2]), 2)}
        vehicles[v.name] = {"kind": v.kind, "status": statuses.get(v.name, "active"), "final_pose": pose}
        if v.kind == "ugv" and v.name in run.limits_seen.wheel_abs_max:
            vehicles[v.name]["max_abs_wheel_radps"] = _r(run.limits_seen.wheel_abs_max[v.name])
    formation: dict[str, Any] = {}
    for name in run.fnames:
        d = np.asarray(s.form_dist[name]) if name in s.form_dist else np.zeros(0)
        a = np.asarray(s.form_angle[name]) if name in s.form_angle else np.zeros(0)
        err = np.asarray(s.slot_err[name]) if name in s.slot_err else np.zeros(0)
        if not len(d):
            continue
        slot = run.coord.slot(name)
        if slot is None or statuses[name] == "removed":
            formation[name] = {"status": "removed", "final_distance_m": _r(d[-1]), "final_angle_deg": _r(a[-1], 2)}
            continue
        ang_err = (a[window] - slot.angle_deg + 180.0) % 360.0 - 180.0
        formation[name] = {
            "slot": {"distance_m": slot.distance_m, "angle_deg": slot.angle_deg},
            "final_distance_m": _r(d[-1]),
            "final_angle_deg": _r(a[-1], 2),
            "rms_error_m": _r(math.sqrt(float(np.mean(err[window] ** 2)))),
            "max_error_m_last_window": _r(float(err[window].max())),
            "max_angle_error_deg_last_window": _r(float(np.abs(ang_err).max()), 2),
        }
    uav_limits = cfg.leader.limits
    summary: dict[str, Any] = {
        "experiment": cfg.experiment,
        "mode": cfg.mode,
        "seed": cfg.seed,
        "duration_s": cfg.duration_s,
        "sim_time_s": _r(run.clock.now()),
        "wall_time_s": _r(run.wall_time_s, 3),
        "realtime_factor": _r(run.clock.now() / run.wall_time_s, 2) if run.wall_time_s > 0 else None,
        "vehicles": vehicles,
        "formation": formation,
        "min_ground_separation_m": _r(min(s.min_sep)) if s.min_sep else None,
        "uav": {
            "max_altitude_error_m_after_takeoff": _r(run.alt_err_after_takeoff),
            "pwm_min_sent": _r(run.limits_seen.pwm_min, 5),
            "pwm_max_sent": _r(run.limits_seen.pwm_max, 5),
            "pwm_limits": [uav_limits.pwm_min, uav_limits.pwm_max],  # type: ignore[union-attr]
        },
        "events": _annotated_events(run),
        "ftcc": run.coord.summary_counters(),
        "loop": {
            "rate_hz": cfg.controller.rate_hz,
            "inner_rate_hz": cfg.inner_rate_hz,
            "ticks": len(run.tick_ms),
            "tick_compute_ms": _percentiles(run.tick_ms),  # tick start → last command out
            "tick_total_ms": _percentiles(run.tick_total_ms),  # … → its log records written too
            "tick_sync": "mocap" if run.mocap_sync else ("clock" if not run.lockstep else "lockstep"),
            "lateness_ms": _percentiles(run.lateness_ms) if run.lateness_ms else None,
            "e2e_latency_ms": _percentiles(run.e2e_ms) if run.e2e_ms else None,
            "overruns": run.overruns,
            "skipped_ticks": run.skipped_ticks,
            "stalls": run.stalls,
            "slowest_ticks": run.slowest_ticks(),
            "scheduling": run.scheduling.as_dict() if run.scheduling is not None else None,
            "gc": run.gc_watch.summary() if run.gc_watch is not None else None,
            # real time: CLOCK_MONOTONIC at the run's t = 0, and the loop thread's kernel id, to place
            # the ticks in a system trace (python -m tools.bench.sched_trace)
            "clock_epoch_ns": getattr(run.clock, "epoch_ns", None),
            "loop_thread_id": run.loop_native_id,
            "threads": {str(tid): name for tid, name in sorted(run.thread_names.items())} or None,
        },
        "links": {name: _link_stats(tr) for name, tr in run.transports.items()},
        # per vehicle: stops sent (first sends, not repeats), confirmed by the vehicle (StopAck), reported
        # unconfirmed when their repeats ended, and the slowest confirmation
        "stops": run.stop_confirmations,
        "mocap": {
            **run.mocap.stats.as_dict(),
            **run.mocap.quality_counters(),  # e.g. NatNet: poses delivered as not tracked, bad latencies
            # per vehicle: measurements refused by the tracker's innovation gate (swapped or ghost markers)
            "outliers": {name: int(run.tracker.rejected[run.tracker.index[b]]) for name, b in run.body_of.items()},
        },
        "write_failures": run.write_failures,  # run files a background writer could not write
        # the box, who left it (when, across which bound), whose reference was held at its margin (how often)
        "geofence": None
        if (g := cfg.safety.geofence) is None
        else {**g.model_dump(), "breaches": run.fence_breaches, "held": run.fence_holds},
        # per watched vehicle: last and lowest reported voltage, when it went low and critical
        "battery": run.battery.summary() if run.battery is not None else None,
    }
    return summary


def _link_stats(tr: Any) -> dict[str, Any]:
    """A link's counters, and for one of several vehicles behind a MAVLink endpoint the endpoint's
    (its key, system ids, and what it could not hand to any of them)."""
    out: dict[str, Any] = dict(tr.stats.as_dict())
    shared_link = getattr(tr, "shared_link", None)
    shared = shared_link() if shared_link is not None else None
    if shared:
        out["shared"] = {**shared, "foreign_packets": {str(k): n for k, n in shared["foreign_packets"].items()}}
    return out


def _mean_between(t: np.ndarray, v: np.ndarray, t0: float, t1: float) -> float | None:
    m = (t >= t0) & (t < t1)
    return _r(float(v[m].mean())) if m.any() else None


def _annotated_events(run: ExperimentRunner) -> list[dict[str, Any]]:
    """Events, with measured consequences added to decisions.

    * every decision: ``since_fault_s`` — time since the latest scheduled fault (simulation only);
    * ``degrade``: ``speeds_mps`` per vehicle, ``before`` = mean ground speed over the 10 s before
      the fault, ``after`` = mean over 5–15 s after it, and their ``ratio``;
    * ``reassign``: ``recovery_s`` — time from the decision until every survivor is within 3 cm of
      its new slot and stays there (``None`` if never).
    """
    s = run.series
    t = np.asarray(s.t)
    faults = sorted(f.t_s for f in run.cfg.simulation.faults)
    out = []
    decision_times = sorted(e["t_s"] for e in run.log.events if e["type"] == "decision")
    for ev in run.log.events:
        ev = dict(ev)
        if ev["type"] == "decision" and len(t):
            prior = [f for f in faults if f <= ev["t_s"] + 1e-9]
            t_fault = prior[-1] if prior else None
            if t_fault is not None:
                ev["since_fault_s"] = _r(ev["t_s"] - t_fault, 3)
            if ev.get("decision") == "degrade":
                t0 = t_fault if t_fault is not None else ev["t_s"]
                speeds = {}
                for name, vals in s.speed.items():
                    v = np.asarray(vals)
                    before = _mean_between(t, v, t0 - 10.0, t0)
                    after = _mean_between(t, v, t0 + 5.0, t0 + 15.0)
                    ratio = _r(after / before, 3) if before and after is not None else None
                    speeds[name] = {"before": before, "after": after, "ratio": ratio}
                ev["speeds_mps"] = speeds
            if ev.get("decision") == "reassign":
                survivors = [n for n in run.fnames if n in ev.get("slot_map", {})]
                later = [x for x in decision_times if x > ev["t_s"] + 1e-9]
                t_end = later[0] if later else math.inf
                ev["recovery_s"] = _recovery_time(t, s.slot_err, survivors, ev["t_s"], t_end)
        out.append(ev)
    return out


def _recovery_time(
    t: np.ndarray, slot_err: Mapping[str, Any], names: list[str], t0: float, t_end: float
) -> float | None:
    """Seconds from ``t0`` until every named follower is within 3 cm of its slot and stays there
    until ``t_end`` (the next decision, or the end of the run); None if that never happens."""
    if not names:
        return None
    ok = np.ones(len(t), dtype=bool)
    for n in names:
        ok &= np.asarray(slot_err[n]) < 0.03
    window = (t >= t0) & (t < t_end)
    idx = np.nonzero(window)[0]
    if not len(idx):
        return None
    bad = idx[~ok[idx]]
    if not len(bad):
        return 0.0
    last_bad = bad[-1]
    if last_bad + 1 > idx[-1]:
        return None
    return _r(float(t[last_bad + 1] - t0), 3)


def write_results(run: ExperimentRunner) -> dict[str, Any]:
    o = run.cfg.outputs
    return write_outputs(run, build_summary(run), run.run_dir, o.figures, o.report, run.tick_ms, run.lateness_ms)


def write_outputs(
    run: ExperimentRunner,
    summary: dict[str, Any],
    out_dir: Path,
    figures: bool,
    report: bool,
    tick_ms: Sequence[float],
    lateness_ms: Sequence[float],
) -> dict[str, Any]:
    """Write ``summary`` (strict JSON: NaN as null) to ``out_dir/summary.json`` and, as asked, the
    figures of ``run``'s series and ``report.html``; returns the summary as written."""
    summary = _strict(summary)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    if figures and run.series.t:
        write_figures(run, out_dir / "figures")
    if report:
        from .report import write_report

        limits = {v.name: v.limits.wheel_speed_radps for v in run.cfg.vehicles if v.kind == "ugv"}
        write_report(out_dir, summary, tick_ms, lateness_ms or None, wheel_limits_radps=limits)
    return summary


def write_figures(run: ExperimentRunner, out: Path) -> list[Path]:
    """Figures in the style of the paper's Figs. 7–10 plus altitude and command plots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    s = run.series
    t = np.asarray(s.t)
    paths: list[Path] = []
    fault_times = [e["t_s"] for e in run.log.events if e["type"] in ("fault", "decision")]

    def mark(ax: Any) -> None:
        for ft in fault_times:
            ax.axvline(ft, color="r", ls=":", lw=1)

    # Fig. 7/9: trajectories in the plane
    fig, ax = plt.subplots(figsize=(6, 6))
    for name, pts in s.pos.items():
        a = np.asarray(pts)
        ax.plot(a[:, 0], a[:, 1], label=name)
        ax.plot(a[0, 0], a[0, 1], "o", color=ax.lines[-1].get_color())
        ax.plot(a[-1, 0], a[-1, 1], "s", color=ax.lines[-1].get_color())
    ref = np.asarray(s.ref[run.leader_name])
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8, label="leader reference")
    if (f := run.fence) is not None:  # the hard box, and the soft one the references are held in
        for inset, style, label in ((0.0, "-", "geofence"), (f.margin_m, ":", None)):
            x0, x1, y0, y1 = f.x_min_m + inset, f.x_max_m - inset, f.y_min_m + inset, f.y_max_m - inset
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], style, color="r", lw=1, label=label)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.grid(True)
    ax.legend()
    ax.set_title("Trajectories (o start, ■ end)")
    paths.append(_save(fig, out / "trajectories.png"))

    # Fig. 8: formation angle and distance per follower
    for key, unit, title in (("form_angle", "deg", "Formation angle"), ("form_dist", "m", "Formation distance")):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for name, vals in getattr(s, key).items():
            ax.plot(t, vals, label=name)
        mark(ax)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{title.split()[1]} ({unit})")
        ax.set_title(title + " relative to the leader")
        ax.grid(True)
        ax.legend()
        paths.append(_save(fig, out / f"formation_{key.split('_')[1]}.png"))

    # Fig. 10: linear velocities
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, vals in s.speed.items():
        ax.plot(t, vals, label=name)
    mark(ax)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_title("Linear velocities")
    ax.grid(True)
    ax.legend()
    paths.append(_save(fig, out / "velocities.png"))

    # altitude and PWM
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    lp = np.asarray(s.pos[run.leader_name])
    ax1.plot(t, lp[:, 2], label="z")
    ax1.plot(t, ref[:, 2], "k--", lw=0.8, label="z reference")
    ax1.set_ylabel("altitude (m)")
    ax1.grid(True)
    ax1.legend()
    pwm = np.asarray(s.pwm)
    for i in range(4):
        ax2.plot(t, pwm[:, i], lw=0.8, label=f"u{i + 1}")
    ax2.set_ylabel("PWM")
    ax2.set_xlabel("time (s)")
    ax2.grid(True)
    ax2.legend(ncol=4)
    paths.append(_save(fig, out / "uav_altitude_pwm.png"))

    if s.wheels:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for name, vals in s.wheels.items():
            w = np.asarray(vals)
            ax.plot(t[: len(w)], w[:, 0], lw=0.8, label=f"{name} right")
            ax.plot(t[: len(w)], w[:, 1], lw=0.8, ls="--", label=f"{name} left")
        mark(ax)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("wheel setpoint (rad/s)")
        ax.grid(True)
        ax.legend(ncol=2, fontsize=7)
        paths.append(_save(fig, out / "wheel_setpoints.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
