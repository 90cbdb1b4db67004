"""Smoke run of ``python -m tools.bench.writers_ab`` (direct against threaded run files), so it never rots."""

from __future__ import annotations

import io
import re

from drivers.background_io import BackgroundWriter, DirectWriter
from ground_station import runlog, series
from tools.bench import writers_ab


def test_writers_ab_runs_both_ways_and_restores_the_program() -> None:
    opened: list[type] = []
    real = runlog.open_writer

    def spy(*a: object, **k: object) -> object:
        w = real(*a, **k)  # type: ignore[arg-type]
        opened.append(type(w))
        return w

    runlog.open_writer = series.open_writer = spy  # type: ignore[assignment]
    try:
        with writers_ab.threaded_writers():
            assert runlog.open_writer is not spy
        assert runlog.open_writer is spy and series.open_writer is spy
        out = io.StringIO()
        assert writers_ab.main(["--duration", "0.5", "--repeat", "1"], stdout=out) == 0
    finally:
        runlog.open_writer = series.open_writer = real
    text = out.getvalue()
    assert re.search(r"threads / direct: \d+\.\d{3}", text), text
    assert DirectWriter in opened  # the direct runs went through the program's own choice (lockstep)
    assert BackgroundWriter not in opened  # the threaded runs bypass the spy: it was replaced inside
