"""The benchmarks: components side by side with their naive alternatives, tick compute, lockstep speed.

Every figure is a wall-clock time on this machine (``time.perf_counter_ns``), given as the median and
the 99th percentile of many samples. Side-by-side pairs run in the same process, one after the other,
and also report how far their results differ (they compute the same thing).

* :func:`bench_components` — per-call cost of each hot part of a lockstep tick against the obvious
  alternative (:mod:`tools.bench.naive`): quadrotor and unicycle physics over one mocap period,
  mocap frame construction, the pose tracker, one control tick's log messages.
* :func:`bench_ticks` — the ground station's own tick (mocap frame in → every command encoded and
  logged: ``ExperimentRunner.tick_ms``) over team sizes, beside the same run with the MPC rebuilt at
  every tick (``FormationMpc(..., rebuild_each_tick=True)``).
* :func:`bench_lockstep` — real-time factor of whole experiments (simulation included), with and
  without the optimisations (:func:`tools.bench.naive.naive_mode`).
"""

from __future__ import annotations

import gc
import itertools
import json
import math
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.clock import SimClock
from ground_station.config import ExperimentConfig, load_config, mpc_settings
from ground_station.control import ugv as ugvc
from ground_station.estimation import PoseTracker
from ground_station.messages import MocapFrame
from ground_station.params import QuadrotorParams, UnicycleParams
from ground_station.runlog import RunLog
from ground_station.runner import ExperimentRunner
from sim_backends.quadrotor import QuadrotorBackend
from sim_backends.unicycle import UnicycleBackend
from sim_backends.world import SimWorld

from . import naive
from .teams import team_config

REPO = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------- statistics


@dataclass(frozen=True, slots=True)
class Stats:
    """Summary of timing samples (the unit is the caller's: µs or ms)."""

    n: int
    median: float
    p99: float
    max: float

    @classmethod
    def of(cls, samples: Sequence[float]) -> Stats:
        """Median, 99th percentile (linear interpolation) and maximum of ``samples``."""
        if not samples:
            return cls(0, math.nan, math.nan, math.nan)
        a = np.asarray(samples, dtype=float)
        return cls(len(a), float(np.median(a)), float(np.percentile(a, 99)), float(a.max()))


def time_calls(fn: Callable[[], object], n: int, warmup: int = 20) -> list[float]:
    """Call ``fn`` ``warmup`` times, then ``n`` times timing each call; returns the times [µs]."""
    for _ in range(warmup):
        fn()
    clock = time.perf_counter_ns
    out = []
    for _ in range(n):
        t0 = clock()
        fn()
        out.append((clock() - t0) * 1e-3)
    return out


# --------------------------------------------------------------------------- component benchmarks


@dataclass
class Pair:
    """One hot part timed two ways in the same run [µs per call]: the program's code and the naive one."""

    part: str
    size: str
    fast: Stats
    naive: Stats
    agree: float
    """Largest absolute difference between the two results (same inputs)."""
    note: str = ""

    @property
    def ratio(self) -> float:
        """Naive median / fast median (> 1: the program's code is faster)."""
        return self.naive.median / self.fast.median


def _pair(
    part: str,
    size: str,
    fast: Callable[[], object],
    slow: Callable[[], object],
    n: int,
    agree: Callable[[], float],
    note: str = "",
) -> Pair:
    """Time ``fast`` and ``slow`` ``n`` times each, interleaved in blocks so that machine noise hits both."""
    f: list[float] = []
    s: list[float] = []
    block = max(1, n // 5)
    for _ in range(5):
        f += time_calls(fast, block, warmup=5)
        s += time_calls(slow, block, warmup=5)
    return Pair(part, size, Stats.of(f), Stats.of(s), agree(), note)


def _team_world(n_followers: int) -> SimWorld:
    """The simulated world of a 1 + ``n_followers`` team (no transports: nothing is received)."""
    from sim_backends.fleet import world_from_config

    cfg = team_config(n_followers, mcap=False)
    return world_from_config(cfg, SimClock(1.0 / cfg.simulation.physics_rate_hz), {})


def bench_components(sizes: Sequence[int], n: int) -> list[Pair]:
    """Per-call cost of the hot parts of a lockstep tick, each beside its naive alternative.

    :param sizes: follower counts for the size-dependent parts.
    :param n: timed calls per variant.
    """
    pairs: list[Pair] = []
    steps = 5  # one mocap period at 1000 Hz physics / 200 Hz mocap
    dt = 1e-3

    # quadrotor: one vehicle, PWM held over a mocap period
    p = QuadrotorParams()
    u = [p.hover_pwm * 1.001] * 4  # climbs slowly, level
    qa = QuadrotorBackend(p, [[0.0, 0.0, 50.0]], [0.3], motor_level0=p.hover_pwm)
    with naive.scalar_paths(False):
        qb = QuadrotorBackend(p, [[0.0, 0.0, 50.0]], [0.3], motor_level0=p.hover_pwm)
    qa.set_pwm(0, u)
    qb.set_pwm(0, u)

    def quad_naive() -> None:
        for _ in range(steps):
            qb.step(dt)

    pairs.append(
        _pair(
            "quadrotor physics, 5 steps",
            "1 UAV",
            lambda: qa.step_n(dt, steps),
            quad_naive,
            n,
            lambda: float(np.abs(qa.state - qb.state).max()) if qa.t_s == qb.t_s else math.nan,
            "compiled per vehicle, step_n vs numpy per step",
        )
    )

    # unicycles
    rng = np.random.default_rng(3)
    for m in sizes:
        pose0 = rng.uniform(-2.0, 2.0, (m, 3))
        wheels = rng.uniform(-10.0, 10.0, (m, 2))
        ua = UnicycleBackend(UnicycleParams(), pose0)
        with naive.scalar_paths(False):
            ub = UnicycleBackend(UnicycleParams(), pose0)
        ua.set_all_wheels(wheels)
        ub.set_all_wheels(wheels)

        def ugv_naive(ub: UnicycleBackend = ub) -> None:
            for _ in range(steps):
                ub.step(dt)

        def ugv_agree(ua: UnicycleBackend = ua, ub: UnicycleBackend = ub) -> float:
            d = ua.pose - ub.pose
            d[:, 2] = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
            return float(np.abs(d).max())

        path = "compiled per robot" if m <= UnicycleBackend.scalar_max_n else "numpy"
        pairs.append(
            _pair(
                "unicycle physics, 5 steps",
                f"{m} UGV",
                lambda ua=ua: ua.step_n(dt, steps),  # type: ignore[misc]
                ugv_naive,
                n,
                ugv_agree,
                f"{path}, one exact arc vs numpy per step",
            )
        )

    # mocap sampling and the pose tracker, on the frames of a real world
    for m in sizes:
        wa = _team_world(m)
        wb = _team_world(m)
        wa.advance(5)
        wb.advance(5)

        def sample_fast(w: SimWorld = wa) -> None:
            w._sample_mocap()
            w._pending.clear()

        def sample_naive(w: SimWorld = wb) -> None:
            naive.legacy_sample_mocap(w)
            w._pending.clear()

        def mocap_agree(wa: SimWorld = wa, wb: SimWorld = wb) -> float:
            wa._sample_mocap()
            naive.legacy_sample_mocap(wb)
            fa, fb = wa._pending.pop(), wb._pending.pop()
            a = np.array([b.pos_m + b.quat_xyzw for b in fa.bodies])
            b = np.array([b.pos_m + b.quat_xyzw for b in fb.bodies])
            return float(np.abs(a - b).max())

        pairs.append(
            _pair("mocap frame", f"{m + 1} bodies", sample_fast, sample_naive, n, mocap_agree, "noise, perturb, build")
        )

        frames: list[MocapFrame] = []
        for _ in range(200):
            wa.advance(5)
            frames.extend(wa.released_frames(wa.clock.now()))
        ids = [s.body_id for s in wa.specs]
        ta = PoseTracker(ids, 0.6, 0.2)
        with naive.scalar_paths(False):
            tb = PoseTracker(ids, 0.6, 0.2)
        it_a, it_b = iter(range(10**9)), iter(range(10**9))

        def track_fast(t: PoseTracker = ta, it: Any = it_a, fr: list[MocapFrame] = frames) -> None:
            t.update(fr[next(it) % len(fr)])

        def track_naive(t: PoseTracker = tb, it: Any = it_b, fr: list[MocapFrame] = frames) -> None:
            t.update(fr[next(it) % len(fr)])

        def track_agree(fr: list[MocapFrame] = frames, ids: list[int] = ids) -> float:
            a = PoseTracker(ids, 0.6, 0.2)
            with naive.scalar_paths(False):
                b = PoseTracker(ids, 0.6, 0.2)
            for f in fr:
                a.update(f)
                b.update(f)
            return float(max(np.abs(a.x - b.x).max(), np.abs(a.v - b.v).max()))

        path = "compiled per body" if m + 1 <= PoseTracker.scalar_max_n else "numpy"
        pairs.append(_pair("pose tracker update", f"{m + 1} bodies", track_fast, track_naive, n, track_agree, path))

    pairs += bench_mpc(sizes, n)
    pairs += bench_cbf([m for m in sizes if m >= 2], n)
    pairs += bench_runlog(n)
    return pairs


def _cbf_states(m: int, count: int, seed: int = 9) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``count`` CBF filter inputs (positions, velocities, nominal inputs) of ``m`` robots on a circle with
    neighbours 0.6 m apart, closing on their neighbours (pair rows bind: the QP is solved)."""
    from ground_station.ftcc.collision import CbfSettings

    rng = np.random.default_rng(seed)
    radius = 0.6 * m / (2 * math.pi) if m > 2 else 0.3
    umax = CbfSettings().accel_max_mps2
    out = []
    for _ in range(count):
        th = np.linspace(0.0, 2 * math.pi, m, endpoint=False) + rng.normal(0.0, 0.02, m)
        p = radius * np.stack([np.cos(th), np.sin(th)], axis=1)
        v = -0.2 * p / max(radius, 1e-9) + rng.normal(0.0, 0.05, (m, 2))
        u = np.clip(-p + rng.normal(0.0, 0.3, (m, 2)), -umax, umax)
        out.append((p, v, u))
    return out


def bench_cbf(sizes: Sequence[int], n: int) -> list[Pair]:
    """The CBF safety filter where pair rows bind: the exact active-set solve (the program) beside OSQP
    warm-started (the previous program, eps 1e-6), cycling through the same states; *agree* in m/s²."""
    from ground_station.ftcc.collision import CbfFilter, CbfSettings

    pairs = []
    for m in sizes:
        states = _cbf_states(m, 20)
        exact, admm = CbfFilter(m), CbfFilter(m, CbfSettings(solver="osqp"))
        it_a, it_b = itertools.cycle(states), itertools.cycle(states)

        def run_exact(f: CbfFilter = exact, it: Any = it_a) -> None:
            f.filter(*next(it))

        def run_admm(f: CbfFilter = admm, it: Any = it_b) -> None:
            f.filter(*next(it))

        def agree(states: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = states, m: int = m) -> float:
            a, b = CbfFilter(m), CbfFilter(m, CbfSettings(solver="osqp"))
            return float(max(np.abs(a.filter(*st) - b.filter(*st)).max() for st in states))

        pairs.append(
            _pair("CBF filter (rows binding)", f"{m} UGV", run_exact, run_admm, max(20, n // 10), agree,
                  "exact active set (compiled) vs OSQP warm-started")
        )  # fmt: skip
    return pairs


def _mpc_problems(m: int, count: int, seed: int = 5) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` MPC problems of ``m`` robots from a saturated transient: robots 0.5–3 m from slots moving
    at 0.2 m/s, so that input and velocity rows bind (the take-off and re-assignment case)."""
    rng = np.random.default_rng(seed)
    out = []
    horizon = ugvc.MpcSettings().horizon
    for _ in range(count):
        z0 = np.column_stack([rng.uniform(-3.0, 3.0, (m, 2)), rng.uniform(-0.3, 0.3, (m, 2))])
        vel = rng.uniform(-0.2, 0.2, (m, 2))
        t = 0.02 * np.arange(1, horizon + 1)[None, :, None]
        pos = rng.uniform(-1.0, 1.0, (m, 1, 2)) + vel[:, None, :] * t
        ref = np.concatenate([pos, np.repeat(vel[:, None, :], horizon, 1)], 2)
        out.append((z0, ref))
    return out


def bench_mpc(sizes: Sequence[int], n: int) -> list[Pair]:
    """The MPC solve of a saturated transient: the exact active-set kernel (the program) beside OSQP warm-started
    (the previous program, ADMM to eps 1e-4), cycling through the same problems; *agree* in m/s² (the first
    inputs)."""
    pairs = []
    for m in sizes:
        probs = _mpc_problems(m, 20)
        exact = ugvc.FormationMpc(ugvc.MpcSettings(), m)
        admm = ugvc.FormationMpc(ugvc.MpcSettings(solver="osqp"), m)
        it_a, it_b = itertools.cycle(probs), itertools.cycle(probs)

        def run_exact(mpc: ugvc.FormationMpc = exact, it: Any = it_a) -> None:
            mpc.solve(*next(it))

        def run_admm(mpc: ugvc.FormationMpc = admm, it: Any = it_b) -> None:
            mpc.solve(*next(it))

        def agree(probs: list[tuple[np.ndarray, np.ndarray]] = probs, m: int = m) -> float:
            a = ugvc.FormationMpc(ugvc.MpcSettings(), m)
            b = ugvc.FormationMpc(ugvc.MpcSettings(solver="osqp"), m)
            return float(max(np.abs(a.solve(z, r) - b.solve(z, r)).max() for z, r in probs))

        pairs.append(
            _pair("MPC solve (saturated)", f"{m} UGV", run_exact, run_admm, max(20, n // 10), agree,
                  "exact active set (compiled) vs OSQP warm-started")
        )  # fmt: skip
    return pairs


def _tick_messages(n_followers: int) -> list[tuple[str, str, float, dict[str, Any]] | tuple[str, float]]:
    """The log messages of one control tick of a 1 + ``n_followers`` team (as the runner writes them).

    Entries are ``(topic, schema, t_s, payload)`` for :meth:`RunLog.log`, or ``(vehicle, t_s)`` for
    :meth:`RunLog.pose`.
    """
    rng = np.random.default_rng(5)
    t = 12.34
    names = ["leader"] + [f"f{j + 1}" for j in range(n_followers)]

    def v3() -> tuple[float, float, float]:
        x, y, z = rng.normal(size=3).tolist()
        return (x, y, z)

    out: list[tuple[str, str, float, dict[str, Any]] | tuple[str, float]] = []
    bodies = [{"id": k + 1, "pos_m": v3(), "quat_xyzw": (*v3(), 0.9), "valid": True} for k in range(len(names))]
    out.append(("/mocap", "gs.MocapFrame", t, {"t_s": t, "frame_number": 99, "latency_s": 0.004, "bodies": bodies}))
    out.append(("/reference/leader", "gs.Reference", t, {"t_s": t, "pos_m": list(v3()), "vel_mps": list(v3())}))
    est: dict[str, Any] = {}
    for name in names[1:]:
        d, a, e = rng.normal(size=3).tolist()
        out.append(
            (f"/formation/{name}", "gs.Formation", t, {"t_s": t, "distance_m": d, "angle_deg": a, "slot_error_m": e})
        )
        out.append((f"/reference/{name}", "gs.Reference", t, {"t_s": t, "pos_m": list(v3()), "vel_mps": [0.0] * 3}))
        est[name] = {"pos_m": v3(), "vel_mps": v3()}
        r, left = rng.normal(size=2).tolist()
        out.append((f"/command/{name}", "gs.WheelSpeed", t, {"t_s": t, "right_radps": r, "left_radps": left}))
    out.append(("/estimate", "gs.Estimates", t, {"t_s": t, "vehicles": est}))
    for name in names:
        out.append((name, t))
    for _ in range(4):
        out.append(("/command/leader", "gs.MotorPwm", t, {"t_s": t, "pwm": rng.uniform(0, 0.05, 4).tolist()}))
    return out


def _write_tick(log: RunLog, msgs: list[tuple[str, str, float, dict[str, Any]] | tuple[str, float]]) -> None:
    for m in msgs:
        if len(m) == 4:
            log.log(m[0], m[1], m[2], m[3])
        else:
            log.pose(m[0], m[1], (0.1, 0.2, 0.3), (0.0, 0.0, 0.38268343236508984, 0.9238795325112867))


def _mcap_messages(path: Path) -> list[tuple[str, int, Any]]:
    """Every message of an MCAP file as (topic, log time [ns], decoded JSON), read with CRC checks."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        return [(ch.topic, m.log_time, json.loads(m.data)) for _, ch, m in reader.iter_messages(log_time_order=False)]


def _bench_mocap_record(calls: int, bodies: int = 51) -> Pair:
    """The ``/mocap`` record of a 1 + 50 frame (noisy 17-digit floats): orjson (``json_bytes``) against
    ``json.dumps``; *agree* 0 when both texts decode to the same numbers."""
    from ground_station.messages import MocapFrame, RigidBodyPose
    from ground_station.runlog import json_bytes
    from ground_station.runner import mocap_payload

    rng = np.random.default_rng(11)
    poses = tuple(
        RigidBodyPose(
            i + 1, tuple(rng.normal(0, 3, 3).tolist()), tuple(rng.normal(0, 1, 4).tolist()), True, 0.0, f"v{i}"
        )
        for i in range(bodies)
    )
    frame = MocapFrame(12.345678901234567, 2469, poses, 0.004)
    pair = _pair(
        "run log, a mocap frame's record",
        f"{bodies} bodies",
        lambda: json_bytes(mocap_payload(frame)),
        lambda: json.dumps(mocap_payload(frame)).encode(),
        calls,
        lambda: (
            0.0
            if json.loads(json_bytes(mocap_payload(frame))) == json.loads(json.dumps(mocap_payload(frame)))
            else math.inf
        ),
        "orjson vs json.dumps (floats as shortest round-trip digits either way)",
    )
    return pair


def bench_runlog(n: int) -> list[Pair]:
    """Cost of one control tick's log messages (1 + 6 team): this log's writer against json.dumps + mcap.Writer.

    Also one chunk-size series (the program's writer at 4, 16 and 64 KiB chunks) reported against 16 KiB.
    """
    msgs = _tick_messages(6)
    per_tick = len(msgs)
    pairs: list[Pair] = []
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        (root / "fast").mkdir()
        (root / "naive").mkdir()
        fast = RunLog(root / "fast")
        slow = naive.LegacyRunLog(root / "naive")
        calls = max(20, n // 10)
        pair = _pair(
            "run log, one control tick",
            f"{per_tick} messages (1+6)",
            lambda: _write_tick(fast, msgs),
            lambda: _write_tick(slow, msgs),
            calls,
            lambda: math.nan,
            "fast JSON + own MCAP framing vs json.dumps + mcap.Writer",
        )
        fast.close()
        slow.close()
        a, b = _mcap_messages(root / "fast" / "log.mcap"), _mcap_messages(root / "naive" / "log.mcap")
        same = len(a) == len(b) and sorted(a, key=repr) == sorted(b, key=repr)
        pair.agree = 0.0 if same else math.inf
        pairs.append(pair)
        pairs.append(_bench_mocap_record(calls))
        base: Stats | None = None
        series: list[tuple[int, Stats]] = []
        for kib in (16, 4, 64):
            sub = root / f"chunk{kib}"
            sub.mkdir()
            log = RunLog(sub, chunk_size=kib * 1024)
            st = Stats.of(time_calls(lambda log=log: _write_tick(log, msgs), calls))  # type: ignore[misc]
            log.close()
            if kib == 16:
                base = st
            series.append((kib, st))
        assert base is not None
        for kib, st in series[1:]:
            pairs.append(
                Pair("run log, chunk size", f"16 KiB vs {kib} KiB", base, st, 0.0, "same writer; naive = other size")
            )
    return pairs


# --------------------------------------------------------------------------- tick compute


@dataclass
class TickRow:
    """Tick compute of one team size [ms]: the program's tick and the same with the MPC rebuilt every tick."""

    team: str
    control: Stats
    """Control ticks (every ``uav_inner_multiple``-th: MPC, all commands)."""
    all_ticks: Stats
    control_rebuild: Stats
    all_rebuild: Stats
    target_ms: float | None
    all_total: Stats | None = None
    """Every tick, its log records (written after the commands) included (``tick_total_ms``)."""
    control_osqp: Stats | None = None
    """Control ticks with the MPC solved by OSQP warm-started (``controller.mpc.solver: osqp``)."""
    all_osqp: Stats | None = None

    @property
    def ratio_p50(self) -> float:
        """Rebuilt-MPC median / program median, control ticks."""
        return self.control_rebuild.median / self.control.median

    @property
    def ratio_p99(self) -> float:
        """Rebuilt-MPC p99 / program p99, control ticks."""
        return self.control_rebuild.p99 / self.control.p99

    @property
    def met(self) -> bool | None:
        """Target (p99 over every tick) met; None without a target."""
        return None if self.target_ms is None else self.all_ticks.p99 <= self.target_ms


TICK_TARGETS_MS = {2: 0.5, 6: 1.0, 100: 10.0}


def _run_ticks(cfg: ExperimentConfig, mpc: str = "program") -> tuple[list[float], list[float], list[float]]:
    """Run ``cfg`` in lockstep; (control-tick, all-tick) compute times [ms] (``ExperimentRunner.tick_ms``: tick
    start → last command out) and every tick's total with its logging (``tick_total_ms``).

    ``mpc``: ``program`` (the config's MPC: the exact active-set solver by default), ``osqp`` (OSQP
    warm-started) or ``rebuild`` (a new OSQP problem every tick, the naive way)."""
    with tempfile.TemporaryDirectory() as d:
        runner = ExperimentRunner(cfg, Path(d))
        n = max(1, len(runner.followers))
        if mpc == "rebuild":
            runner.mpc = ugvc.FormationMpc(mpc_settings(cfg), n, rebuild_each_tick=True)
        elif mpc == "osqp":
            runner.mpc = ugvc.FormationMpc(replace(mpc_settings(cfg), solver="osqp"), n)
        runner.run()
        ticks = list(runner.tick_ms)
        totals = list(runner.tick_total_ms)
        mult = runner.multiple
    return [t for k, t in enumerate(ticks) if k % mult == 0], ticks, totals


def bench_ticks(sizes: Sequence[int], duration_s: float) -> list[TickRow]:
    """Tick compute over team sizes (1 + n followers), each run three times: the program, the MPC on OSQP
    warm-started, and OSQP rebuilt every tick."""
    rows = []
    for n in sizes:
        cfg = team_config(n, duration_s)
        c, a, tot = _run_ticks(cfg)
        co, ao, _ = _run_ticks(cfg, "osqp")
        cr, ar, _ = _run_ticks(cfg, "rebuild")
        target = TICK_TARGETS_MS.get(n)
        row = TickRow(f"1+{n}", Stats.of(c), Stats.of(a), Stats.of(cr), Stats.of(ar), target, Stats.of(tot))
        row.control_osqp, row.all_osqp = Stats.of(co), Stats.of(ao)
        rows.append(row)
    return rows


# --------------------------------------------------------------------------- lockstep speed


@dataclass
class LockstepRow:
    """Real-time factor (simulated s per wall s) of one whole lockstep experiment, both ways."""

    experiment: str
    sim_s: float
    wall_s: list[float]
    wall_naive_s: list[float] = field(default_factory=list)
    target_rtf: float | None = None
    final_diff_m: float | None = None
    """Largest distance between a vehicle's final true position in the naive run and in the program's [m]."""
    same_summary: bool | None = None
    """The naive run's summary (vehicles, formation, separation, UAV; rounded to 0.1 mm) equals the program's."""

    @property
    def wall_median_s(self) -> float:
        """Median wall time of the program's runs [s]."""
        return float(np.median(self.wall_s))

    @property
    def wall_naive_median_s(self) -> float:
        """Median wall time of the naive runs [s] (NaN if not measured)."""
        return float(np.median(self.wall_naive_s)) if self.wall_naive_s else math.nan

    @property
    def rtf(self) -> float:
        """Median real-time factor of the program."""
        return self.sim_s / self.wall_median_s

    @property
    def rtf_naive(self) -> float:
        """Median real-time factor with the optimisations undone (NaN if not measured)."""
        return self.sim_s / self.wall_naive_median_s

    @property
    def met(self) -> bool | None:
        """Target met; None without a target."""
        return None if self.target_rtf is None else self.rtf >= self.target_rtf


def _run_whole(cfg: ExperimentConfig) -> tuple[float, dict[str, Any], np.ndarray]:
    """Run one experiment; returns the loop's wall time [s] (results writing excluded), the summary and
    the final true positions of the vehicles ``(n, 3)`` [m]."""
    with tempfile.TemporaryDirectory() as d:
        gc.collect()
        runner = ExperimentRunner(cfg, Path(d))
        summary = runner.run()
        final = runner.world.true_poses()[0] if runner.world is not None else np.zeros((0, 3))
    return float(summary["wall_time_s"]), summary, final


def _result_keys(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: summary.get(k) for k in ("vehicles", "formation", "min_ground_separation_m", "uav")}


def lockstep_cases(quick: bool) -> list[tuple[str, ExperimentConfig, float | None]]:
    """The experiments timed by :func:`bench_lockstep`: (label, config, target real-time factor)."""
    if quick:
        return [("1+2 (generated, 1 s)", team_config(2, 1.0), None)]
    off = ["outputs.figures=false"]
    return [
        ("paper_case1_severe (1+2, 60 s)", load_config(REPO / "config/experiments/paper_case1_severe.yaml", off), 50.0),
        ("hexagon_nominal (1+6, 60 s)", load_config(REPO / "config/experiments/hexagon_nominal.yaml", off), 20.0),
        ("1+50 (generated, 20 s)", team_config(50, 20.0), 2.0),
    ]


def bench_lockstep(quick: bool, repeat: int, compare_naive: bool) -> list[LockstepRow]:
    """Real-time factor of whole experiments; with ``compare_naive`` also inside :func:`naive.naive_mode`."""
    rows = []
    for label, cfg, target in lockstep_cases(quick):
        row = LockstepRow(label, cfg.duration_s, [], target_rtf=target)
        for _ in range(repeat):  # alternate, so that load changes on the machine hit both alike
            wall, summary, final = _run_whole(cfg)
            row.wall_s.append(wall)
            if compare_naive:
                with naive.naive_mode():
                    wall_n, summary_n, final_n = _run_whole(cfg)
                row.wall_naive_s.append(wall_n)
                row.final_diff_m = float(np.linalg.norm(final - final_n, axis=1).max())
                row.same_summary = _result_keys(summary) == _result_keys(summary_n)
        rows.append(row)
    return rows


# --------------------------------------------------------------------------- profile


def profile_case(cfg: ExperimentConfig, top: int = 18) -> list[tuple[str, int, float, float]]:
    """cProfile of one lockstep experiment: the ``top`` functions by own time (name, calls, own s, cumulative s).

    Under the profiler everything is ≈ 2× slower; the shares, not the absolute times, are the point.
    """
    import cProfile
    import pstats

    with tempfile.TemporaryDirectory() as d:
        runner = ExperimentRunner(cfg, Path(d))
        prof = cProfile.Profile()
        prof.enable()
        runner.run()
        prof.disable()
    st = pstats.Stats(prof)
    rows = []
    entries: dict[Any, Any] = st.stats  # type: ignore[attr-defined]
    for (file, line, fn), (_cc, nc, tt, ct, _callers) in entries.items():
        short = file.replace(str(REPO) + "/", "")
        if "site-packages/" in short:
            short = short.split("site-packages/", 1)[1]
        rows.append((f"{short}:{line}({fn})", int(nc), float(tt), float(ct)))
    rows.sort(key=lambda r: r[2], reverse=True)
    return rows[:top]
