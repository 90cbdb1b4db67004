"""Smoke run of the real-time loop benchmark (``python -m tools.bench.realtime_bench --quick``) so it never rots.

No timing is asserted (the machines are noisy): the two real-time runs must complete, their summaries must
carry the loop figures the report needs, and the docs section must be replaced in place.
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from tools.bench import realtime_bench as rb


@pytest.mark.slow
@pytest.mark.network
def test_quick_run_reports_every_mode_and_updates_only_the_marked_section(tmp_path: Path) -> None:
    doc = tmp_path / "benchmarks.md"
    doc.write_text(f"# Benchmarks\n\nbefore\n\n{rb.BEGIN_MARK}\nold numbers\n{rb.END_MARK}\n\nafter\n")
    out = io.StringIO()
    assert rb.main(["--quick", "--write", "--doc", str(doc), "--keep", str(tmp_path / "runs")], out) == 0
    printed = out.getvalue()
    for label in ("mocap, FIFO", "mocap, normal", "clock, FIFO"):
        assert f"| {label} | 2 |" in printed, printed
    text = doc.read_text()
    assert text.startswith("# Benchmarks\n\nbefore\n") and text.endswith("\nafter\n")
    assert "old numbers" not in text and text.count(rb.BEGIN_MARK) == 1
    import json

    modes = (("mocap-FIFO", "mocap", "fifo"), ("mocap-normal", "mocap", "other"), ("clock-FIFO", "clock", "fifo"))
    for slug, sync, policy in modes:
        loop = json.loads((tmp_path / "runs" / slug / "summary.json").read_text())["loop"]
        assert loop["tick_sync"] == sync
        assert loop["scheduling"]["policy"] == policy, loop["scheduling"]
        for key in ("lateness_ms", "e2e_latency_ms", "tick_compute_ms"):
            assert set(loop[key]) == {"p50", "p99", "max"}, (slug, key, loop[key])
        assert loop["e2e_latency_ms"]["p50"] > 0.0
        # what places the run in a system trace (tools.bench.sched_trace): the clock's origin, the loop
        # thread's kernel id among the named threads, the receive thread's too
        assert loop["clock_epoch_ns"] > 0 and loop["threads"][str(loop["loop_thread_id"])] == "MainThread"
        assert "natnet-rx" in loop["threads"].values(), loop["threads"]
    # the normal-policy run keeps the interpreter's switch interval (5 ms), the FIFO runs shorten it
    normal = json.loads((tmp_path / "runs" / "mocap-normal" / "summary.json").read_text())["loop"]["scheduling"]
    fifo = json.loads((tmp_path / "runs" / "mocap-FIFO" / "summary.json").read_text())["loop"]["scheduling"]
    assert normal["switch_interval_ms"] == 5.0 and fifo["switch_interval_ms"] == 0.5


def test_memory_growth_is_the_least_squares_slope_after_the_first_minute() -> None:
    samples = [(float(t), 100.0 + (t - 60) * 0.01 if t >= 60 else 50.0) for t in range(600)]
    r = rb.RunResult("mocap", 600.0, 0, {}, samples)
    g = r.growth_mib_per_min()
    assert g is not None and abs(g - 0.6) < 1e-9  # 0.01 MiB/s = 0.6 MiB/min; the first minute is ignored
    assert rb.RunResult("x", 5.0, 0, {}, [(0.0, 1.0)]).growth_mib_per_min() is None


def test_repeated_runs_of_the_defaults_alternate_with_the_other_modes() -> None:
    assert [slug for _, _, slug in rb.run_order(1)] == ["mocap-FIFO", "mocap-normal", "clock-FIFO"]
    assert [slug for _, _, slug in rb.run_order(3)] == [
        "mocap-FIFO", "mocap-normal", "mocap-FIFO-2", "clock-FIFO", "mocap-FIFO-3"
    ]  # fmt: skip
    # every mode runs, the defaults as often as asked, each run in a directory of its own
    for n in (1, 2, 3, 5):
        order = rb.run_order(n)
        labels = [label for label, _, _ in order]
        assert labels.count("mocap, FIFO") == n and labels.count("mocap, normal") == labels.count("clock, FIFO") == 1
        assert len({slug for _, _, slug in order}) == len(order)


def _run(label: str, late99: float, e2e99: float, overruns: int) -> rb.RunResult:
    loop = {
        "lateness_ms": {"p50": 0.1, "p99": late99, "max": 1.0},
        "e2e_latency_ms": {"p50": 0.4, "p99": e2e99, "max": 3.0},
        "tick_compute_ms": {"p50": 0.2, "p99": 1.5, "max": 2.0},
        "overruns": overruns,
    }
    return rb.RunResult(label, 60.0, 0, loop)


def test_report_numbers_the_repeated_runs_and_judges_each() -> None:
    runs = [
        _run("mocap, FIFO", 0.25, 1.7, 0),
        _run("mocap, normal", 0.30, 2.4, 1),
        _run("mocap, FIFO", 0.20, 1.9, 1),  # one overrun: this run does not meet the targets
        _run("clock, FIFO", 0.01, 3.5, 0),
        _run("mocap, FIFO", 0.28, 1.5, 0),
    ]
    text = rb.render(runs, None, "python -m tools.bench.realtime_bench", quick=False)
    rows = [ln for ln in text.splitlines() if ln.startswith("| mocap, FIFO")]
    assert [r.split("|")[1].strip() for r in rows] == ["mocap, FIFO (1/3)", "mocap, FIFO (2/3)", "mocap, FIFO (3/3)"]
    assert [r.rstrip(" |").rsplit("|", 1)[1].strip() for r in rows] == ["met", "**not met**", "met"]
    assert "overruns 0 / 1 / 0; every target met in 2 of 3" in text
    assert "lateness p99 0.250 / 0.200 / 0.280 ms (median 0.250)" in text
    # the other modes against the defaults' median p99 (e2e median 1.7 ms)
    assert "*mocap, normal* ÷ *mocap, FIFO*: lateness p99 1.20×, e2e p99 1.41×" in text
