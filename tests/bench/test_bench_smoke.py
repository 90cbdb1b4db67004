"""Smoke run of the benchmarks (``python -m tools.bench --quick``) so that they never rot.

No timing is asserted: only that every benchmark runs, that the report is complete, and that each
optimised part and its naive alternative compute the same thing.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ground_station.estimation import PoseTracker
from sim_backends import world as world_mod
from sim_backends.unicycle import UnicycleBackend
from tools.bench import suite
from tools.bench.__main__ import main


def test_quick_bench_runs_and_writes_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tools.bench.__main__ import NOTES_BEGIN, NOTES_END
    from tools.bench.hotspots import BEGIN_MARK as HOT_BEGIN
    from tools.bench.hotspots import END_MARK as HOT_END
    from tools.bench.realtime_bench import BEGIN_MARK, END_MARK

    doc = tmp_path / "benchmarks.md"
    # the hand-written notes, the real-time section and the profiles of the old report survive its regeneration
    doc.write_text(
        f"old tables\n{NOTES_BEGIN}\nmy analysis\n{NOTES_END}\n{BEGIN_MARK}\nrt numbers\n{END_MARK}\n"
        f"{HOT_BEGIN}\nprofiles\n{HOT_END}\n"
    )
    assert main(["--quick", "--doc", str(doc)]) == 0
    text = doc.read_text()
    for heading in ("## Machine", "## Lockstep speed", "## Tick compute", "## Hot parts"):
        assert heading in text
    assert "1 leader + 2" in text and "1 leader + 6" in text
    assert "written to" in capsys.readouterr().out
    assert "old tables" not in text
    assert f"{NOTES_BEGIN}\nmy analysis\n{NOTES_END}" in text and f"{BEGIN_MARK}\nrt numbers\n{END_MARK}" in text
    assert f"{HOT_BEGIN}\nprofiles\n{HOT_END}" in text


@pytest.mark.parametrize("numpy_paths", [False, True])
def test_optimised_parts_agree_with_the_naive_ones(numpy_paths: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    if numpy_paths:  # the program's own numpy paths (large teams) against the naive code
        monkeypatch.setattr(world_mod, "_MOCAP_SCALAR_MAX_N", 0)
        monkeypatch.setattr(UnicycleBackend, "scalar_max_n", 0)
        monkeypatch.setattr(PoseTracker, "scalar_max_n", 0)
    pairs = suite.bench_components([2, 7], n=10)
    parts = {p.part for p in pairs}
    assert {"quadrotor physics, 5 steps", "unicycle physics, 5 steps", "mocap frame", "pose tracker update"} <= parts
    assert "MPC solve (saturated)" in parts and "CBF filter (rows binding)" in parts
    for p in pairs:
        assert p.fast.n > 0 and p.naive.n > 0
        if p.part.startswith(("MPC solve", "CBF filter")):
            # exact optimum vs OSQP's ADMM stopped at eps_abs 1e-4: within its tolerance, not to rounding
            assert 0.0 < p.agree < 2e-3, (p.part, p.size, p.agree)
        elif not math.isnan(p.agree):
            assert p.agree < 1e-9, (p.part, p.size, p.agree)


def test_whole_run_same_summary_with_and_without_optimisations() -> None:
    (row,) = suite.bench_lockstep(quick=True, repeat=1, compare_naive=True)
    assert row.final_diff_m is not None and row.final_diff_m < 1e-6
    assert row.same_summary
    assert row.rtf > 0 and row.rtf_naive > 0


def test_lockstep_table_gives_the_median_and_every_run() -> None:
    from tools.bench.__main__ import Results, render

    row = suite.LockstepRow("case (1+2, 60 s)", 60.0, [2.0, 4.0, 1.5], [10.0, 12.0, 11.0], target_rtf=25.0)
    text = render(Results(command="python -m tools.bench", quick=False, lockstep=[row]))
    (line,) = [ln for ln in text.splitlines() if ln.startswith("| case (1+2, 60 s)")]
    cells = [c.strip() for c in line.strip("|").split("|")]
    # median wall 2.0 s → 30.0× (a mean would give 23.2×, the slow run alone 15×), each run in the order run
    assert cells[1:4] == ["2.00", "30.0×", "2.00, 4.00, 1.50"]
    assert cells[4:7] == ["11.00", "5.5×", "10.00, 12.00, 11.00"]
    assert cells[-1] == "**met**"
    # an even number of runs: the wall column and the RTF are the same median (mean of the middle two)
    two = suite.LockstepRow("two (1+2, 60 s)", 60.0, [2.0, 4.0], target_rtf=25.0)
    text = render(Results(command="python -m tools.bench", quick=False, lockstep=[two]))
    (line,) = [ln for ln in text.splitlines() if ln.startswith("| two (1+2, 60 s)")]
    assert [c.strip() for c in line.strip("|").split("|")][1:4] == ["3.00", "20.0×", "2.00, 4.00"]


@pytest.mark.parametrize(
    ("argv", "says"),
    [(["--repeat", "0"], "--repeat must be ≥ 1 (got 0)"), (["--skip", "tick"], "unknown section(s) tick")],
)
def test_bad_arguments_are_refused_before_anything_runs(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--quick", "--no-doc", *argv])
    assert exc.value.code == 2
    assert says in capsys.readouterr().err
