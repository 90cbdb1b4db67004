"""Smoke run of ``python -m tools.bench.writers_ab`` (direct against threaded run files), so it never rots."""

from __future__ import annotations

import io
import re
from pathlib import Path

from drivers.background_io import BackgroundWriter, DirectWriter
from ground_station import runlog, series
from tools.bench import writers_ab


def test_threaded_writers_switch_the_run_files_and_restore_them(tmp_path: Path) -> None:
    program = runlog.open_writer, series.open_writer
    with writers_ab.threaded_writers():
        for i, open_writer in enumerate((runlog.open_writer, series.open_writer)):
            w = open_writer(tmp_path / f"t{i}.bin", "wb", background=False)  # what a lockstep run asks for
            assert isinstance(w, BackgroundWriter)
            w.close()
    assert (runlog.open_writer, series.open_writer) == program
    w = runlog.open_writer(tmp_path / "d.bin", "wb", background=False)
    assert isinstance(w, DirectWriter)
    w.close()


def test_writers_ab_prints_both_runs_and_their_ratio() -> None:
    out = io.StringIO()
    assert writers_ab.main(["--duration", "0.5", "--repeat", "1"], stdout=out) == 0
    text = out.getvalue()
    assert re.search(r"direct writers \(the program\): \d+\.\d{3}\s+median", text), text
    assert re.search(r"writer threads: +\d+\.\d{3}\s+median", text), text
    assert re.search(r"threads / direct: \d+\.\d{3}", text), text
