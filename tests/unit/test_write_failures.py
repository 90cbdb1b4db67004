"""A run file that cannot be written (a full disk) is never silent: the writer keeps the error and drops
what follows (bounded memory), and the loop stops every vehicle (``safety.on_write_failure``)."""

from __future__ import annotations

import errno
import time
from pathlib import Path
from typing import Any

import pytest

from drivers import background_io
from drivers.background_io import BackgroundWriter
from ground_station.config import load_config
from ground_station.runner import ExperimentRunner

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"
SHORT = ["duration_s=12", "outputs.figures=false", "outputs.report=false", "outputs.mcap=false"]


class _FullDisk:
    """A file whose writes fail as on a full disk, after ``room`` bytes."""

    def __init__(self, room: int = 0) -> None:
        self.room = room
        self.data = bytearray()

    def write(self, data: bytes) -> int:
        if len(self.data) + len(data) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.data += data
        return len(data)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def _failing_writer(path: Path, room: int = 0) -> BackgroundWriter:
    w = BackgroundWriter(path, flush_s=0.01)
    w._file.close()
    w._file = _FullDisk(room)  # type: ignore[assignment]
    return w


def _wait_for(cond: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline
        time.sleep(0.005)


def test_a_failed_background_write_is_kept_counted_and_bounds_memory(tmp_path: Path) -> None:
    before = len(background_io.FAILURES)
    w = _failing_writer(tmp_path / "log.mcap", room=10)
    w.write(b"12345")
    w.flush()
    _wait_for(lambda: w.bytes_written == 5)
    w.write(b"this does not fit")
    w.flush()
    _wait_for(lambda: w.error is not None)
    assert isinstance(w.error, OSError) and w.error.errno == errno.ENOSPC
    assert background_io.FAILURES[before:] == [(tmp_path / "log.mcap", w.error)]
    for _ in range(1000):  # from now on dropped, not queued
        w.write(b"x" * 1000)
    assert w._pending == 0 and not w._queue
    assert w.dropped_bytes == len(b"this does not fit") + 1_000_000
    w.close()  # never raises
    assert w.closed and w.bytes_written == 5


def test_a_failed_close_is_recorded_not_raised(tmp_path: Path) -> None:
    before = len(background_io.FAILURES)
    w = BackgroundWriter(tmp_path / "e.jsonl", flush_s=10.0)

    class _FailsOnClose(_FullDisk):
        def close(self) -> None:
            raise OSError(errno.EIO, "Input/output error")

    w._file.close()
    w._file = _FailsOnClose(room=1 << 20)  # type: ignore[assignment]
    w.write(b"last line\n")
    w.close()
    assert w.error is not None and w.error.errno == errno.EIO
    assert len(background_io.FAILURES) == before + 1


def _run_with_a_disk_filling_at(tmp_path: Path, t_fail_s: float, *extra: str) -> tuple[ExperimentRunner, Any]:
    runner = ExperimentRunner(load_config(EXP / "paper_nominal.yaml", [*SHORT, *extra]), tmp_path / "run")
    assert runner.world is not None
    world, orig = runner.world, runner.world.advance
    failing: list[BackgroundWriter] = []

    def advance(n: int) -> None:
        orig(n)
        if runner.clock.now() >= t_fail_s and not failing:  # a real-time run file fills the disk here
            w = _failing_writer(tmp_path / "can.log")
            failing.append(w)
            w.write(b"frame\n")
            w.flush()
            _wait_for(lambda: w.error is not None)

    world.advance = advance  # type: ignore[method-assign]
    summary = runner.run()
    for w in failing:
        w.close()
    return runner, summary


def test_the_loop_stops_every_vehicle_when_a_run_file_cannot_be_written(tmp_path: Path) -> None:
    runner, summary = _run_with_a_disk_filling_at(tmp_path, 6.0)
    (abort,) = [e for e in summary["events"] if e["type"] == "abort"]
    assert "run file can.log cannot be written" in abort["message"] and "No space left" in abort["message"]
    assert 6.0 <= abort["t_s"] <= 6.0 + 0.01  # at the next tick
    assert [e["type"] for e in summary["events"]].count("write_failed") == 1
    assert summary["write_failures"][0]["file"].endswith("can.log")
    assert set(runner.stop_sent) == {"leader", "f1", "f2"} and set(runner.stop_sent.values()) == {"error"}
    assert runner.world is not None and runner.world.ground is not None
    assert abs(runner.world.ground.v_mps).max() == 0.0  # the robots obeyed
    assert summary["sim_time_s"] < 7.0


def test_on_write_failure_continue_flies_on_and_says_so(tmp_path: Path) -> None:
    runner, summary = _run_with_a_disk_filling_at(tmp_path, 6.0, "safety.on_write_failure=continue")
    assert not [e for e in summary["events"] if e["type"] == "abort"]
    (ev,) = [e for e in summary["events"] if e["type"] == "write_failed"]
    assert ev["level"] == 4 and "No space left" in ev["error"]
    assert summary["sim_time_s"] == pytest.approx(12.0, abs=0.01)
    assert not runner.stop_sent or set(runner.stop_sent.values()) == {"exit"}
