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
