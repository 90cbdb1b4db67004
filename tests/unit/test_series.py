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
    assert pos.in_memory == n % bp and speed.in_memory == n % bs  # only the last partial block in memory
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


@pytest.mark.parametrize("extra_spilled", [False, True])
def test_truncate_reads_a_column_back_as_its_first_rows(tmp_path: Path, extra_spilled: bool) -> None:
    store = series.SpillStore(tmp_path / "series.f64")
    col = store.column(2)
    # the extra row either waits in memory or has just been spilled with its block
    n = col._block_rows if extra_spilled else col._block_rows + 5
    for i in range(n):
        col.append((float(i), -float(i)))
    assert (col.in_memory == 0) == extra_spilled
    store.finish()
    col.truncate(n - 1)
    a = np.asarray(col)
    assert len(col) == n - 1 and a.shape == (n - 1, 2)
    np.testing.assert_array_equal(a[:, 0], np.arange(n - 1))
    np.testing.assert_array_equal(col[-1], (n - 2.0, -(n - 2.0)))
    col.truncate(n + 10)  # never longer than it is
    assert len(col) == n - 1


def test_a_control_tick_cut_inside_its_recording_leaves_every_series_aligned(tmp_path: Path) -> None:
    """Ctrl-C (or SIGTERM) half-way through a control tick's series: the summary is still written, every
    series holding the same control ticks (it failed with an index mismatch before)."""
    import json

    from ground_station.config import load_config
    from ground_station.runner import ExperimentRunner

    cfg = load_config(
        Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_case1_severe.yaml",
        ["duration_s=12", "outputs.figures=false", "outputs.report=false", "outputs.mcap=false"],
    )
    runner = ExperimentRunner(cfg, tmp_path)
    _, follower_columns = runner._record_columns()  # made now as the first control tick would make them
    f2_pos = follower_columns[runner.fnames.index("f2")][0]  # f2's first column
    append = f2_pos.append
    hits = {"n": 0}

    def interrupt_then_append(row: object) -> None:
        if runner.clock.now() >= 10.0:
            hits["n"] += 1
            if hits["n"] == 1:
                raise KeyboardInterrupt  # after f1's columns, before f2's
        append(row)

    f2_pos.append = interrupt_then_append  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        runner.run()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [e["type"] for e in summary["events"] if e["type"] in ("interrupted", "stop_all")] == [
        "interrupted",
        "stop_all",
    ]
    s = runner.series
    lengths = {len(c) for c in s.store.columns if len(c)}
    assert len(lengths) == 1, lengths  # f1's extra row dropped: all aligned
    assert np.asarray(s.t)[-1] < 10.0


def test_a_row_of_the_wrong_width_is_refused_when_appended_and_the_column_stays_aligned(tmp_path: Path) -> None:
    store = series.SpillStore(tmp_path / "series.f64", background=False)
    col = store.column(2)
    for i in range(5):
        col.append((float(i), 1.0))
    with pytest.raises(ValueError, match="a row of 3 values, width 2"):
        col.append((1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="a row of 1 values, width 2"):
        col.append((1.0,))
    assert len(col) == 5 and col[-1] == (4.0, 1.0)  # nothing of the refused rows went in
    for i in range(5, 2 * series.BLOCK_ROWS):
        col.append((float(i), 1.0))
    store.finish()
    a = np.asarray(col)
    assert a.shape == (2 * series.BLOCK_ROWS, 2)
    np.testing.assert_array_equal(a[:, 0], np.arange(2 * series.BLOCK_ROWS))
    with pytest.raises(ValueError, match="not whole rows of width 2"):
        series.SpillStore(tmp_path / "other.f64", background=False).spill(1, [1.0, 2.0, 3.0], 2)


def test_rows_in_memory_leave_nothing_for_the_garbage_collector(tmp_path: Path) -> None:
    """A row's tuple is not kept (its floats are): a real-time run's collections stay short."""
    import gc

    store = series.SpillStore(tmp_path / "series.f64", background=False)
    col = store.column(3)
    gc.collect()
    young = len(gc.get_objects(0))
    for i in range(300):
        col.append((float(i), 2.0 * i, 0.5))  # 300 fresh tuples
    assert len(gc.get_objects(0)) - young < 30  # kept as tuples: ≥ 300 more
    assert col.in_memory == 300 and col[-1] == (299.0, 598.0, 0.5)
    store.finish()
