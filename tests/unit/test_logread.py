"""Reading a log.mcap as written, also cut off anywhere (a run that died), and recovering it."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from mcap.reader import make_reader

from ground_station.cli import main
from ground_station.config import load_config
from ground_station.logread import LogReadError, LogScan, recover
from ground_station.runner import ExperimentRunner

EXP = Path(__file__).resolve().parents[2] / "config" / "experiments"


@pytest.fixture(scope="module")
def complete_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("run")
    overrides = ["duration_s=2", "outputs.figures=false", "outputs.report=false"]
    cfg = load_config(EXP / "paper_case1_severe.yaml", overrides)
    ExperimentRunner(cfg, run_dir).run()
    return run_dir / "log.mcap"


def _scan(path: Path) -> tuple[LogScan, list[tuple[str, int, bytes]]]:
    scan = LogScan(path)
    return scan, [(c.topic, m.log_time, bytes(m.data)) for _, c, m in scan]


def _indexed(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as fh:
        return [(c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]


def test_a_complete_log_reads_as_the_indexed_reader_reads_it(complete_log: Path) -> None:
    scan, msgs = _scan(complete_log)
    assert scan.end is not None and scan.end.complete and scan.end.reason == ""
    assert msgs == _indexed(complete_log)
    assert scan.end.messages == len(msgs) > 1000
    assert scan.end.lost_bytes == 0
    assert scan.end.describe() == f"complete: {len(msgs)} messages"


def test_a_log_cut_anywhere_reads_up_to_its_last_whole_chunk(complete_log: Path, tmp_path: Path) -> None:
    data = complete_log.read_bytes()
    _, whole = _scan(complete_log)
    cut_file = tmp_path / "cut.mcap"
    rng = random.Random(7)
    cuts = [*sorted(rng.sample(range(200, len(data)), 40)), len(data) - 1]
    previous = 0
    for cut in cuts:
        cut_file.write_bytes(data[:cut])
        scan, msgs = _scan(cut_file)
        end = scan.end
        assert end is not None and not end.complete, cut
        assert end.reason in ("cut off inside a record", "it ends after its last whole record"), (cut, end.reason)
        assert msgs == whole[: len(msgs)], cut  # a prefix of what was written, in order
        assert len(msgs) >= previous  # more file, never fewer messages
        previous = len(msgs)
        assert end.read_bytes + end.lost_bytes == cut
        assert end.lost_bytes < 64 * 1024, cut  # at most a chunk and its indexes are lost
        if msgs:
            assert end.last_log_time_ns == msgs[-1][1]
            assert "the run did not close it" in end.describe()
    assert previous == len(whole)  # cut inside the footer: every message is still there


def test_recover_writes_a_complete_indexed_log_of_what_was_read(complete_log: Path, tmp_path: Path) -> None:
    data = complete_log.read_bytes()
    cut_file, out = tmp_path / "log.mcap", tmp_path / "log.recovered.mcap"
    cut_file.write_bytes(data[: len(data) * 2 // 3])
    _, msgs = _scan(cut_file)
    end = recover(cut_file, out)
    assert not end.complete and end.messages == len(msgs) > 100
    assert _indexed(out) == msgs  # the same messages, same order, same bytes, now with a summary
    with open(out, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(msgs)
    with open(complete_log, "rb") as fh:
        full = make_reader(fh).get_summary()
    assert full is not None
    # every channel and schema declared before the cut is kept, also those without a message yet
    assert {c.topic for c in summary.channels.values()} <= {c.topic for c in full.channels.values()}
    assert {s.name for s in summary.schemas.values()} <= {s.name for s in full.schemas.values()}
    with pytest.raises(ValueError, match="must not overwrite"):
        recover(out, out)


def test_what_is_not_an_mcap_log_is_refused_with_its_name(tmp_path: Path) -> None:
    for name, content in (("empty.mcap", b""), ("text.mcap", b"not a log at all\n"), ("short.mcap", b"\x89MCAP0")):
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(LogReadError, match=rf"{name}: not an MCAP log"):
            for _ in LogScan(p):
                pass


def test_recover_command(complete_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "log.mcap").write_bytes(complete_log.read_bytes()[:300_000])
    assert main(["recover", str(run)]) == 0
    out, err = capsys.readouterr()
    assert '"complete": false' in out and "the run did not close it" in err
    assert (run / "log.recovered.mcap").is_file() and _indexed(run / "log.recovered.mcap")
    assert main(["recover", str(complete_log)]) == 0  # complete: nothing written
    assert "nothing to recover" in capsys.readouterr().err
    assert not [p.name for p in complete_log.parent.iterdir() if "recovered" in p.name]
    assert main(["recover", str(tmp_path / "nowhere")]) == 2
    assert "no such log" in capsys.readouterr().err
