"""Smoke run of ``python -m tools.bench.noise_probe`` (the machine's own noise), so it never rots.
No timing is asserted: the counts must be the run's, the figures ordered and the report complete."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from tools.bench import noise_probe


def test_the_probe_runs_its_iterations_and_reports_every_figure(tmp_path: Path) -> None:
    out = io.StringIO()
    js = tmp_path / "probe.json"
    assert noise_probe.main(["--duration", "0.3", "--rate", "100", "--work-us", "100", "--json", str(js)], out) == 0
    r = json.loads(js.read_text())
    assert 20 <= r["iterations"] <= 31 and r["work_rounds"] > 0 and r["scheduling"] == "normal"
    for name in ("wall_ms", "cpu_ms", "lateness_ms"):
        x = r[name]
        assert x["p50"] <= x["p99"] <= x["max"]
        assert x["over_median_plus_5ms"] <= x["over_median_plus_2ms"] <= x["over_median_plus_1ms"] <= r["iterations"]
    text = out.getvalue()
    assert text.startswith(f"noise probe: {r['iterations']} iterations") and "| thread CPU |" in text
    b = r["back_to_back_cpu_ms"]
    assert b["iterations"] == 2 * 100 and b["p50"] > 0  # a block before and one after, rate_hz each (≥ 50)
    # the ratio of the two medians (both printed rounded to 0.1 µs, the ratio to 0.001)
    assert r["paced_over_back_to_back"] == pytest.approx(r["cpu_ms"]["p50"] / b["p50"], rel=3e-3, abs=1e-3)
    assert "paced ÷ back to back" in text
    assert noise_probe.calibrate(50.0) >= 1
