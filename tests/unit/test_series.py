"""Run time series with bounded memory (ground_station.series): spilled rows come back intact and in order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ground_station import series


def test_columns_spill_full_blocks_and_read_back_every_row_in_order(tmp_path: Path) -> None:
    store = series.SpillStore(tmp_path / "series.f64")
    pos, speed = store.column(3), store.column()
    bp, bs = pos._block_rows, speed._block_rows
    assert bp != bs and all(series.BLOCK_ROWS <= b < 2 * series.BLOCK_ROWS for b in (bp, bs))  # staggered
    n = 3 * max(bp, bs) + 7
    for i in range(n):
        pos.append((float(i), 2.0 * i, -1.0))
        speed.append(0.5 * i)
        assert pos[-1] == (float(i), 2.0 * i, -1.0) and len(speed) == i + 1  # live reads during the run
    assert store.spilled_rows == (n // bp) * bp + (n // bs) * bs  # full blocks of each column
    assert len(pos._rows) == n % bp and len(speed._rows) == n % bs  # only the last partial block in memory
    with pytest.raises(RuntimeError, match="after finish"):
        pos.array()  # spilled rows cannot be read while the run is still recording
    store.finish()
    a, s = np.asarray(pos), np.asarray(speed)
    assert a.shape == (n, 3) and s.shape == (n,)
    np.testing.assert_array_equal(a[:, 0], np.arange(n))
    np.testing.assert_array_equal(a[:, 1], 2.0 * np.arange(n))
    np.testing.assert_array_equal(s, 0.5 * np.arange(n))
    assert min(speed) == 0.0 and bool(speed) and not bool(store.column())
    store.remove()
    assert not (tmp_path / "series.f64").exists()
    np.testing.assert_array_equal(np.asarray(speed), 0.5 * np.arange(n))  # already read: still there


def test_a_run_removes_its_spill_file_and_reports_from_the_spilled_series(tmp_path: Path) -> None:
    from ground_station.runner import ExperimentRunner
    from tools.bench.teams import team_config

    runner = ExperimentRunner(team_config(2, 12.0, mcap=False), tmp_path)  # 600 control ticks > one block
    summary = runner.run()
    assert runner.series.store.spilled_rows > 0 and not (tmp_path / "series.f64").exists()
    assert len(runner.series.t) == len(np.asarray(runner.series.form_dist["f1"])) > series.BLOCK_ROWS
    assert summary["formation"]["f1"]["final_distance_m"] == pytest.approx(
        float(np.asarray(runner.series.form_dist["f1"])[-1]), abs=1e-3
    )


def test_columns_growing_in_step_spill_in_different_ticks(tmp_path: Path) -> None:
    store = series.SpillStore(tmp_path / "series.f64")
    cols = [store.column() for _ in range(60)]  # a 1 + 6 run has about this many
    spills_per_row = []
    for i in range(4 * series.BLOCK_ROWS):
        before = store.spilled_rows
        for c in cols:
            c.append(float(i))
        spills_per_row.append((store.spilled_rows - before) // series.BLOCK_ROWS)
    assert max(spills_per_row) <= 2  # never all 60 in one tick (measured before: ≈ 10 ms for that tick)
    store.remove()


def test_a_runs_per_tick_figures_spill_and_stay_readable(tmp_path: Path) -> None:
    """The per-tick loop figures are spilled columns too (a real-time run's memory stays flat); their
    file stays in the run directory, so they can be read after the run (the benchmarks do)."""
    from ground_station.runner import TIMING_FILE, ExperimentRunner
    from tools.bench.teams import team_config

    runner = ExperimentRunner(team_config(2, 6.0, mcap=False), tmp_path)  # 1200 ticks at 200 Hz
    summary = runner.run()
    ticks = np.asarray(runner.tick_ms)
    assert runner.timing.spilled_rows > 0 and (tmp_path / TIMING_FILE).exists()
    assert len(ticks) == len(runner.tick_total_ms) == summary["loop"]["ticks"] == 1200
    assert (ticks > 0).all() and (np.asarray(runner.tick_total_ms) >= ticks).all()
    assert summary["loop"]["tick_compute_ms"]["max"] == pytest.approx(float(ticks.max()), abs=1e-3)
    assert not runner.lateness_ms and summary["loop"]["lateness_ms"] is None  # lockstep: no lateness
