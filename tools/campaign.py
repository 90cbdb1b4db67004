"""Monte-Carlo fault campaign: many random fault scenarios in lockstep, in parallel on all cores.

Each scenario draws a team size (1 leader + 2..6 followers, in the library shape for that count),
a start near the slots (drawn again while two robots start inside their safety distance: the config
check refuses such a start), one or two faulty robots, fault times and severities (γ ≥ γ̂ severe, or
degraded), and runs the experiment. The report gives, per avoidance option, the fraction of runs
with a collision (two ground robots closer than the sum of their safety radii at a control tick),
the fraction whose survivors reached the new formation (every survivor within 3 cm of its slot over
the last 5 s), and the distribution of recovery times (decision → all survivors within 3 cm and
staying there).

    python -m tools.campaign --scenarios 200 --options impedance,cbf,both --workers 2 --duration 45 \
        --out docs/campaign-results.json --markdown docs/campaign.md
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

# avoidance option -> ftcc.collision (the run sets both keys, so the config defaults do not matter)
OPTIONS = {
    "none": {"impedance": False, "cbf": False},
    "impedance": {"impedance": True, "cbf": False},
    "cbf": {"impedance": False, "cbf": True},
    "both": {"impedance": True, "cbf": True},
}


def scenario(seed: int, duration_s: float = 45.0) -> dict[str, Any]:
    """A random fault scenario as a raw experiment dict (validated by the normal config loader)."""
    return drawn_scenario(seed, duration_s)[0]


def drawn_scenario(seed: int, duration_s: float = 45.0) -> tuple[dict[str, Any], int]:
    """:func:`scenario` and how many times its start was redrawn because two ground robots started
    closer than their safety distance (the config loader refuses such a start)."""
    from ground_station.config import ConfigError, load_config_dict
    from ground_station.ftcc.shapes import DEFAULT_SHAPES

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    shape = DEFAULT_SHAPES[n]
    redrawn = 0
    while True:
        vehicles: list[dict[str, Any]] = [
            {
                "name": "leader",
                "kind": "uav",
                "rigid_body_id": 1,
                "transport": "loopback://leader",
                "initial_pose": {"x_m": -0.6, "y_m": 0.0},
            }
        ]
        followers = {}
        for j, slot in enumerate(shape):
            # start near the slot, displaced at random
            a = math.radians(slot.angle_deg) + rng.uniform(-0.3, 0.3)
            r = slot.distance_m + rng.uniform(-0.2, 0.3)
            name = f"f{j + 1}"
            vehicles.append(
                {
                    "name": name,
                    "kind": "ugv",
                    "rigid_body_id": j + 2,
                    "transport": "loopback://" + name,
                    "initial_pose": {
                        "x_m": -0.6 + r * math.cos(a),
                        "y_m": r * math.sin(a),
                        "heading_deg": float(rng.uniform(-180, 180)),
                    },
                }
            )
            followers[name] = {"distance_m": slot.distance_m, "angle_deg": slot.angle_deg}
        raw: dict[str, Any] = {
            "version": 1,
            "experiment": f"campaign_{seed}",
            "seed": seed,
            "duration_s": duration_s,
            "vehicles": vehicles,
            "formation": {"leader": "leader", "followers": followers},
            "trajectory": {
                "takeoff_start_s": 0.5,
                "takeoff_duration_s": 3.0,
                "path_start_s": 6.0,
                "path": {"type": "line", "end_m": [0.6, 0.0], "speed_mps": 0.04},
            },
            "controller": {"rate_hz": 50, "uav_inner_multiple": 2},
            "simulation": {"physics_rate_hz": 500, "mocap": {"rate_hz": 100}, "faults": []},
            "outputs": {"mcap": False, "figures": False, "metrics_window_s": 5.0},
        }
        try:
            load_config_dict(raw, f"scenario {seed}")
        except ConfigError as exc:
            if not any(path.endswith(".initial_pose") for path, _ in exc.issues):
                raise
            redrawn += 1  # two robots start inside their safety distance: draw the start again
            continue
        break
    n_faults = 1 if n == 2 else int(rng.integers(1, 3))
    faulty = rng.choice(n, size=n_faults, replace=False)
    faults = []
    for k, j in enumerate(faulty):
        severe = k == 0 or rng.random() < 0.5
        g = float(rng.uniform(0.75, 1.0)) if severe else float(rng.uniform(0.15, 0.5))
        wheel = [g, 0.0] if rng.random() < 0.5 else [0.0, g]
        faults.append({"t_s": round(float(rng.uniform(12.0, 22.0)), 2), "vehicle": f"f{j + 1}", "gamma": wheel})
    raw["simulation"]["faults"] = faults
    return raw, redrawn


def run_one(args: tuple[int, str, float]) -> dict[str, Any]:
    seed, option, duration_s = args
    from ground_station.config import load_config_dict
    from ground_station.runner import ExperimentRunner

    raw, redrawn = drawn_scenario(seed, duration_s)
    raw["ftcc"] = {"assignment_cost": "squared_distance", "collision": OPTIONS[option]}
    cfg = load_config_dict(raw, f"scenario {seed}")
    with tempfile.TemporaryDirectory() as d:
        summary = ExperimentRunner(cfg, Path(d)).run()
    safety = 2 * max(v.limits.safety_radius_m for v in cfg.vehicles if v.kind == "ugv")
    survivors = {k: f for k, f in summary["formation"].items() if f.get("status") != "removed"}
    reached = all(f["max_error_m_last_window"] < 0.03 for f in survivors.values())
    recov = [e.get("recovery_s") for e in summary["events"] if e.get("decision") == "reassign"]
    return {
        "seed": seed,
        "option": option,
        "followers": len(summary["formation"]),
        "faults": raw["simulation"]["faults"],
        "start_redrawn": redrawn,
        "min_separation_m": summary["min_ground_separation_m"],
        "collision": summary["min_ground_separation_m"] is not None and summary["min_ground_separation_m"] < safety,
        "reached_formation": reached,
        "recovery_s": recov,
        "wall_time_s": summary["wall_time_s"],
    }


def report(results: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for opt in sorted({r["option"] for r in results}):
        rs = [r for r in results if r["option"] == opt]
        rec = [x for r in rs for x in r["recovery_s"] if x is not None]
        never = sum(1 for r in rs for x in r["recovery_s"] if x is None)
        out[opt] = {
            "scenarios": len(rs),
            "collision_fraction": round(sum(r["collision"] for r in rs) / len(rs), 4),
            "reached_formation_fraction": round(sum(r["reached_formation"] for r in rs) / len(rs), 4),
            "min_separation_m": round(min(r["min_separation_m"] for r in rs), 4),
            "recovery_s": {
                "n": len(rec),
                "never": never,
                "p50": round(float(np.percentile(rec, 50)), 2) if rec else None,
                "p90": round(float(np.percentile(rec, 90)), 2) if rec else None,
                "max": round(max(rec), 2) if rec else None,
            },
            "collided_seeds": [r["seed"] for r in rs if r["collision"]],
            "not_reached_seeds": [r["seed"] for r in rs if not r["reached_formation"]],
            "starts_redrawn": {
                "scenarios": sum(1 for r in rs if r.get("start_redrawn")),
                "draws": sum(r.get("start_redrawn", 0) for r in rs),
            },
        }
    return out


def markdown(rep: dict[str, Any], command: str, elapsed_s: float, n_runs: int, duration_s: float = 45.0) -> str:
    """The campaign's result as the ``docs/campaign.md`` page."""
    lines = [
        "# Monte-Carlo fault campaign",
        "",
        f"Command: `{command}` ({n_runs} lockstep runs in {elapsed_s:.0f} s on this 2-core machine).",
        "",
        "Each scenario (seeded, the same scenarios for every option): 1 leader + 2..6 followers in the library",
        "shape for their count, started near their slots with random offsets and headings (a start with two",
        "robots closer than their safety distance is refused by the config check and drawn again); one or two faulty",
        "robots (the first severe, γ ∈ [0.75, 1]; a second one severe or degraded, γ ∈ [0.15, 0.5]) at random",
        f"times in 12–22 s; the leader flies a 1.2 m straight leg at 0.04 m/s; {duration_s:.0f} s; assignment cost",
        "`squared_distance`; physics 500 Hz, control 50 Hz. *Collision*: two ground robots closer than the",
        "sum of their safety radii (0.4 m) at any control tick. *Reached*: every survivor within 3 cm of its",
        "slot over the last 5 s. *Recovery*: decision → every survivor within 3 cm and staying there.",
        "",
        "| avoidance | scenarios | collisions | reached the new formation | min separation [m] "
        "| recovery p50 / p90 / max [s] | recoveries not reached |",
        "|---|---:|---:|---:|---:|---|---:|",
    ]
    for opt, r in rep.items():
        rc = r["recovery_s"]
        lines.append(
            f"| {opt} | {r['scenarios']} | {r['collision_fraction']:.1%} | {r['reached_formation_fraction']:.1%} "
            f"| {r['min_separation_m']:.3f} | {rc['p50']} / {rc['p90']} / {rc['max']} | {rc['never']} |"
        )
    lines += [
        "",
        "Seeds with a collision, per option (re-run one with `python -m tools.campaign --first-seed S "
        "--scenarios 1 --options O`):",
        "",
    ]
    for opt, r in rep.items():
        lines.append(f"- {opt}: {r['collided_seeds'] or 'none'}")
    lines += ["", "Seeds that did not reach the new formation, per option:", ""]
    for opt, r in rep.items():
        lines.append(f"- {opt}: {r['not_reached_seeds'] or 'none'}")
    redrawn = next(iter(rep.values()))["starts_redrawn"] if rep else {"scenarios": 0, "draws": 0}
    lines += [
        "",
        f"Starts drawn again (two robots inside their safety distance): {redrawn['scenarios']} scenario(s), "
        f"{redrawn['draws']} draw(s).",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.campaign", description=__doc__)
    p.add_argument("--scenarios", type=int, default=200)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument(
        "--options",
        default="impedance,cbf,both",
        help="comma list of "
        + ",".join(OPTIONS)
        + " (ftcc.collision: impedance = the paper's scheme alone, as the paper configs set it; cbf = the CBF"
        " safety filter alone, the ground station's default; both; none)",
    )
    p.add_argument("--workers", type=int, default=mp.cpu_count())
    p.add_argument("--duration", type=float, default=45.0, help="seconds per run (faults at 12–22 s)")
    p.add_argument("--out", type=Path, help="write the full results and the report as JSON")
    p.add_argument("--markdown", type=Path, help="write the report as a markdown page (docs/campaign.md)")
    a = p.parse_args(argv)
    opts = [o for o in a.options.split(",") if o]
    for o in opts:
        if o not in OPTIONS:
            p.error(f"unknown option {o!r} (choose from {', '.join(OPTIONS)})")
    jobs = [(a.first_seed + i, o, a.duration) for i in range(a.scenarios) for o in opts]
    t0 = time.monotonic()
    with mp.get_context("spawn").Pool(a.workers) as pool:
        results = []
        for i, r in enumerate(pool.imap_unordered(run_one, jobs), 1):
            results.append(r)
            if i % 10 == 0 or i == len(jobs):
                print(f"{i}/{len(jobs)} runs, {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    rep = report(results)
    elapsed = time.monotonic() - t0
    print(json.dumps(rep, indent=2))
    print(f"{len(jobs)} runs in {elapsed:.0f} s on {a.workers} workers")
    command = "python -m tools.campaign " + " ".join(argv if argv is not None else sys.argv[1:])
    if a.markdown:
        a.markdown.write_text(markdown(rep, command, elapsed, len(jobs), a.duration))
    if a.out:
        a.out.write_text(
            json.dumps(
                {
                    "command": command,
                    "report": rep,
                    "elapsed_s": round(elapsed, 1),
                    "results": sorted(results, key=lambda r: (r["option"], r["seed"])),
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
