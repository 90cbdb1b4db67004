"""A run never overwrites another's records: ``--out`` must be new or empty, or ``--overwrite`` given."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from ground_station.cli import main
from ground_station.config import load_config
from ground_station.runner import default_run_dir

PAPER = Path(__file__).resolve().parents[2] / "config" / "experiments" / "paper_nominal.yaml"
QUICK = ["-q", "--set", "duration_s=1", "--set", "outputs.figures=false", "--set", "outputs.report=false"]


def test_a_second_run_into_the_same_directory_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["run", str(PAPER), "--out", str(out), *QUICK]) == 0
    first = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    capsys.readouterr()
    assert main(["run", str(PAPER), "--out", str(out), *QUICK]) == 2
    err = capsys.readouterr().err
    assert f"{out} already holds" in err and "config.json" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == first  # untouched


def test_overwrite_replaces_the_previous_run_whole(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", str(PAPER), "--out", str(out), *QUICK]) == 0
    (out / "mavlink.tlog").write_bytes(b"a previous run's traffic")  # appended to by a run: must not mix
    before = (out / "events.jsonl").stat().st_mtime_ns
    assert main(["run", str(PAPER), "--out", str(out), "--overwrite", *QUICK]) == 0
    assert not (out / "mavlink.tlog").exists()
    assert (out / "summary.json").is_file() and (out / "events.jsonl").stat().st_mtime_ns != before


def test_overwrite_only_replaces_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "notes"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    assert main(["run", str(PAPER), "--out", str(out), "--overwrite", *QUICK]) == 2
    assert "no run" in capsys.readouterr().err
    assert (out / "thesis.tex").read_text() == "precious"
    f = tmp_path / "a_file"
    f.write_text("x")
    assert main(["run", str(PAPER), "--out", str(f), *QUICK]) == 2
    assert "is a file" in capsys.readouterr().err


def test_an_empty_directory_is_fine(tmp_path: Path) -> None:
    out = tmp_path / "empty"
    out.mkdir()
    assert main(["run", str(PAPER), "--out", str(out), *QUICK]) == 0


def test_runs_started_in_the_same_second_get_their_own_directories(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = load_config(PAPER, [f"outputs.dir={tmp_path}"])
    frozen = time.gmtime(1_800_000_000)
    monkeypatch.setattr("ground_station.runner.time.gmtime", lambda *a: frozen)
    first = default_run_dir(cfg)
    first.mkdir()
    second = default_run_dir(cfg)
    second.mkdir()
    third = default_run_dir(cfg)
    assert first.name == "paper_nominal-20270115T080000Z"
    assert (second.name, third.name) == (first.name + "-2", first.name + "-3")


def test_overwrite_never_deletes_a_run_that_is_still_going(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A run holds its directory (``.running``, locked) while it runs: another ``run --overwrite`` into it
    is refused and deletes nothing; once the run has ended (its lock gone, or left by one that died),
    the directory may be replaced."""
    import subprocess
    import sys

    out = tmp_path / "run"
    assert main(["run", str(PAPER), "--out", str(out), *QUICK]) == 0
    assert not (out / ".running").exists()  # removed at the end
    before = {p.name for p in out.iterdir()}
    holder = subprocess.Popen(  # a process holding the directory as a running ground station does
        [sys.executable, "-c", "import sys; from ground_station.cli import _hold_run_dir; "
         f"h = _hold_run_dir(__import__('pathlib').Path({str(out)!r})); print('held', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        capsys.readouterr()
        assert main(["run", str(PAPER), "--out", str(out), "--overwrite", *QUICK]) == 2
        err = capsys.readouterr().err
        assert f"a run is still going in {out} (pid {holder.pid})" in err
        assert {p.name for p in out.iterdir()} == before | {".running"}  # nothing deleted
    finally:
        holder.communicate("")  # it exits: its lock goes with it
    assert (out / ".running").exists()  # left behind, as by a run that was killed
    assert main(["run", str(PAPER), "--out", str(out), "--overwrite", *QUICK]) == 0
