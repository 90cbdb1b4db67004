"""A run killed mid-way (SIGKILL: no exit path at all) keeps its records: the journal, the log up to its
last chunk, which replays exactly and recovers to a complete file; its summary and report are rebuilt
from them (``ground-station recover``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from ground_station.cli import main
from ground_station.logread import LogScan

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


@pytest.mark.slow
def test_a_killed_run_keeps_its_log_and_journal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "ground_station.cli", "run", str(EXP / "hexagon_nominal.yaml"), "--out", str(run),
           "-q", "--set", "outputs.figures=false"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120.0
        log = run / "log.mcap"
        while not (log.exists() and log.stat().st_size > 4_000_000):  # a few seconds into the experiment
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the run did not get going"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        if proc.stderr is not None:
            proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "summary.json").exists()  # it really died before its end

    # the journal: whole lines, from the start
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    assert events[0]["type"] == "start"

    # the log: everything up to its last whole chunk
    scan = LogScan(log)
    ticks = [json.loads(m.data)["k"] for _, c, m in scan if c.topic == "/tick"]
    assert scan.end is not None and not scan.end.complete
    assert ticks == list(range(len(ticks))) and len(ticks) > 500  # no tick missing before the cut
    with open(log, "rb") as fh, pytest.raises(McapError):  # the seeking reader starts at the missing end
        make_reader(fh).get_summary()

    # replays exactly (its last, possibly cut, tick dropped)
    assert main(["replay", str(run)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["identical"] and rep["ticks"] == len(ticks) - 1
    assert "the run did not close it" in rep["log"]

    # and recovers to a complete, indexed file with every message read, and its results are rebuilt
    assert main(["recover", str(run)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["complete"] is False and out["summary"] == str(run / "summary.json")
    s = json.loads((run / "summary.json").read_text())
    rc = s["recovered"]
    assert rc["log_complete"] is False and "the run did not close it" in rc["log"]
    assert rc["replay_identical"] and rc["ticks_replayed"] == len(ticks) - 1
    assert s["loop"]["ticks"] == len(ticks) - 1 and s["links"] is None and s["wall_time_s"] is None
    assert s["sim_time_s"] == pytest.approx(rc["last_tick_t_s"]) and rc["last_tick_t_s"] > 2.0
    assert set(s["vehicles"]) == {"leader", "f1", "f2", "f3", "f4", "f5", "f6"}
    assert s["events"][0]["type"] == "start" and rc["events_from"] == "events.jsonl"
    assert rc["timing_rows"] > 0 and s["loop"]["tick_compute_ms"]["p50"] > 0
    assert "Rebuilt after the run died" in (run / "report.html").read_text()
    with open(run / "log.recovered.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == scan.end.messages
        topics = {c.topic for c in summary.channels.values()}
    assert {"/tick", "/mocap", "/command/leader", "/command/f1", "/estimate"} <= topics


def test_results_rebuilt_from_a_whole_recording_equal_the_runs_own(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """What ``recover`` rebuilds is what the run computed: with a complete recording (its summary
    removed), every mission result (vehicles, formation, UAV, FTCC counters, events) is the same."""
    run = tmp_path / "run"
    args = ["run", str(EXP / "paper_case1_severe.yaml"), "--out", str(run), "-q", "--set", "duration_s=30"]
    assert main(args) == 0
    own = json.loads((run / "summary.json").read_text())
    assert main(["recover", str(run)]) == 0  # a finished run: nothing to rebuild, its summary untouched
    assert "the run finished" in capsys.readouterr().err
    assert json.loads((run / "summary.json").read_text()) == own
    (run / "summary.json").unlink()
    (run / "report.html").unlink()
    assert main(["recover", str(run)]) == 0
    capsys.readouterr()
    rebuilt = json.loads((run / "summary.json").read_text())
    mission = ("experiment", "mode", "seed", "vehicles", "formation", "min_ground_separation_m", "uav", "events")
    for key in (*mission, "ftcc"):
        assert rebuilt[key] == own[key], key
    assert [e["decision"] for e in rebuilt["events"] if e.get("decision")] == ["reassign"]
    # the loop's stops as replayed (f2's removal, confirmed 5 ms later); the run's own also counts the
    # exit path's (one a vehicle), which a replay does not run
    assert rebuilt["stops"] == {"f2": {"stops": 1, "confirmed": 1, "unconfirmed": 0, "max_after_s": 0.005}}
    assert own["stops"]["f2"] == {**rebuilt["stops"]["f2"], "stops": 2, "confirmed": 2}
    assert rebuilt["recovered"]["log_complete"] and rebuilt["recovered"]["replay_identical"]
    assert (run / "report.html").exists()
    assert main(["recover", str(run)]) == 0  # a rebuilt summary may be rebuilt again
    capsys.readouterr()
    assert json.loads((run / "summary.json").read_text())["formation"] == own["formation"]
