"""The results of a run that died (a crash, ``kill -9``, a power cut): rebuilt from what it recorded.

A run writes ``summary.json``, its figures and ``report.html`` after its loop; a run that died never
got there. What it leaves is enough to rebuild them: ``config.json``, ``log.mcap`` (every tick's inputs
and commands, read up to its last whole record by :class:`~ground_station.logread.LogScan`),
``events.jsonl`` (the journal, flushed every 50 ms) and ``timing.f64`` (the loop's per-tick timing, its
spilled blocks). :func:`recover_results` replays the recorded ticks through the very controllers
(:func:`ground_station.replay.rerun`: exact, the last possibly cut tick dropped), which rebuilds the
series, the supervisor's state and the estimates the summary is made of; the events are the run's
own journal, not the replay's.

The summary says what it is (``recovered``): how the log ended, how many ticks were replayed and
whether the replay recomputed every recorded command (``replay_identical``). What only lived in the
dead process is ``null``: the link and mocap counters, the wall time; the loop timing covers the
blocks that had been spilled (``timing_rows``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .replay import ReplayError, compare, load_recording, replay_config, rerun
from .results import _percentiles, build_summary, write_outputs
from .series import read_spill

RECOVERED = "recovered"


class RecoveryError(ValueError):
    """The run's results cannot (or need not) be rebuilt; the text says why."""


def read_journal(path: Path) -> list[dict[str, Any]]:
    """The events of ``events.jsonl``; a last line cut by the run's death is left out."""
    if not path.exists():
        return []
    out: list[dict[str, Any]] = []
    lines = path.read_text(errors="replace").splitlines()
    for i, line in enumerate(lines):
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if i < len(lines) - 1:
                raise RecoveryError(f"{path}: line {i + 1} is not JSON (only the last one can be cut)") from None
    return out


def _finished(run_dir: Path) -> bool:
    """True if the run wrote its own summary (a rebuilt one may be rebuilt again)."""
    path = run_dir / "summary.json"
    if not path.exists():
        return False
    try:
        return RECOVERED not in json.loads(path.read_text())
    except json.JSONDecodeError:
        return False  # cut while it was written


def recover_results(run_dir: Path) -> dict[str, Any]:
    """Rebuild ``summary.json`` (and, as the run's config asks, ``figures/`` and ``report.html``) of a
    run that died; returns the summary. Refused (:class:`RecoveryError`) for a run that finished."""
    if _finished(run_dir):
        raise RecoveryError(f"{run_dir}: the run finished (its summary.json is its own): nothing to rebuild")
    try:
        rec = load_recording(run_dir)
    except ReplayError as exc:
        raise RecoveryError(str(exc)) from exc
    cfg = replay_config(rec)
    outputs = rec.config.get("outputs", {})
    journal = read_journal(run_dir / "events.jsonl")
    events_from = "events.jsonl" if journal else "log.mcap"
    journal = journal or rec.events
    with rerun(rec, cfg) as r:
        runner = r.runner
        runner.log.events[:] = journal  # the run's own events (its link losses, preflight, operator, ...)
        runner.wall_time_s = 0.0  # set by run(), which a replay does not call (reported as null below)
        summary = build_summary(runner)
        check = compare(rec, r.transports)
        spilled = read_spill(run_dir / "timing.f64")

        def timing(col: Any) -> np.ndarray:
            parts = spilled.get(col.cid, [])
            return np.concatenate(parts)[:, 0] if parts else np.zeros(0)

        tick_ms, total_ms = timing(runner.tick_ms), timing(runner.tick_total_ms)
        lateness_ms, e2e_ms = timing(runner.lateness_ms), timing(runner.e2e_ms)
        summary["mode"] = rec.config.get("mode", summary["mode"])
        summary["sim_time_s"] = round(rec.ticks[-1][1], 4)  # the last tick replayed
        summary["wall_time_s"] = summary["realtime_factor"] = None
        summary["links"] = summary["mocap"] = None
        # summary["stops"]: the loop's stops and their confirmations, as replayed (the recorded StopAcks
        # at their ticks); those of the exit path — a run that died after its loop — are not replayed
        summary["loop"] = {
            "rate_hz": cfg.controller.rate_hz,
            "inner_rate_hz": cfg.inner_rate_hz,
            "ticks": len(rec.ticks),
            "tick_compute_ms": _percentiles(tick_ms.tolist()) if len(tick_ms) else None,
            "tick_total_ms": _percentiles(total_ms.tolist()) if len(total_ms) else None,
            "lateness_ms": _percentiles(lateness_ms.tolist()) if len(lateness_ms) else None,
            "e2e_latency_ms": _percentiles(e2e_ms.tolist()) if len(e2e_ms) else None,
        }
        end = rec.log_end
        summary[RECOVERED] = {
            "log": end.describe() if end is not None else "complete",
            "log_complete": end is None or end.complete,
            "ticks_replayed": len(rec.ticks),
            "last_tick_t_s": rec.ticks[-1][1],
            "replay_identical": check["identical"],
            "commands_differing": {v: c["differing"] for v, c in check["vehicles"].items() if c["differing"]},
            "timing_rows": len(tick_ms),
            "events_from": events_from,
            "lost": "link and mocap counters, the exit path's stops (the events keep their confirmations), "
            "wall time, loop timing after the last spilled block",
        }
        tick_list, late_list = tick_ms.tolist(), lateness_ms.tolist()
        summary = write_outputs(
            runner, summary, run_dir, outputs.get("figures", True), outputs.get("report", True), tick_list, late_list
        )
    return summary
