"""Smoke run of ``python -m tools.bench.hotspots`` (pyinstrument profile of a lockstep loop), so it never rots,
and the marked-section helper every ``--write`` benchmark uses.

No timing is asserted: the profile must cover the loop (its samples add up to about the profiled loop's
time, and the tick and the simulator are on its stacks), the shares must add up, and ``--write`` must
replace only its own section.
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from tools.bench import hotspots as hs
from tools.bench.marked import marked, replace_marked

pytest.importorskip("pyinstrument")


def test_aggregate_counts_own_time_at_the_leaf_and_total_once_per_sample() -> None:
    root = f"{hs.REPO}/ground_station/runner.py"
    lib = "/x/site-packages/orjson/__init__.py"
    f = f"run\x00{root}\x001"
    g = f"_tick\x00{root}\x0020"
    h = f"dumps\x00{lib}\x003"
    th = "MainThread\x00<thread>\x00140"  # pyinstrument's root: the thread, not a function
    records = [([th, f, g], 0.5), ([th, f, g, h], 0.25), ([th, f, g, g], 0.125), ([th, f], 0.125), ([th], 0.0625)]
    hot, files = hs.aggregate(records)
    by = {x.function: x for x in hot}
    assert by["_tick"].own_s == 0.625 and by["_tick"].total_s == 0.875  # recursion counted once
    assert by["run"].own_s == 0.125 and by["run"].total_s == 1.0
    assert by["dumps"].where == "orjson/__init__.py:3"
    assert by["_tick"].where == "ground_station/runner.py:20"
    assert by["(no Python frame)"].own_s == 0.0625 and by["(no Python frame)"].where == "–"
    assert [h.function for h in hot] == ["_tick", "dumps", "run", "(no Python frame)"]
    assert dict(files) == {"ground_station/runner.py": 0.75, "orjson (library)": 0.25, "(no Python frame)": 0.0625}


def test_quick_profile_covers_the_loop_and_writes_only_its_section(tmp_path: Path) -> None:
    doc = tmp_path / "benchmarks.md"
    doc.write_text(f"# Benchmarks\n\nbefore\n\n{hs.BEGIN_MARK}\nold profile\n{hs.END_MARK}\n\nafter\n")
    out = io.StringIO()
    cfg = str(hs.CASES[0][1])
    assert hs.main([cfg, "--quick", "--top", "8", "--write", "--doc", str(doc)], out) == 0
    text = doc.read_text()
    assert "old profile" not in text and "quick smoke run" in text
    assert text.startswith("# Benchmarks\n\nbefore\n") and text.rstrip().endswith("after")
    assert text.count(hs.BEGIN_MARK) == text.count(hs.END_MARK) == 1
    assert str(tmp_path) not in text  # the command shown omits --doc PATH
    section = marked(text, hs.BEGIN_MARK, hs.END_MARK)
    assert section is not None and "python -m tools.bench.hotspots" in section
    rows = [line for line in section.splitlines() if line.startswith("| `")]
    functions = [r for r in rows if r.count("|") == 6]
    assert len(functions) == 8
    # the loop's own functions are sampled: the tick and the simulated world are on the stacks
    assert "ground_station/runner.py" in section and "sim_backends/" in section
    files = [r for r in rows if r.count("|") == 4]
    shares = [float(r.split("|")[3].strip().rstrip(" %")) for r in files]
    other = [line for line in section.splitlines() if line.startswith("| ") and "other files" in line]
    shares += [float(r.split("|")[3].strip().rstrip(" %")) for r in other]
    assert sum(shares) == pytest.approx(100.0, abs=0.1 * len(shares))


def test_profile_case_samples_about_the_profiled_loop() -> None:
    from ground_station.config import load_config

    cfg = load_config(hs.CASES[1][1], ["outputs.figures=false", "outputs.report=false", "duration_s=1.5"])
    p = hs.profile_case("1 + 6", cfg, repeat=1, top=5)
    assert len(p.bare_loop_s) == 1 and p.bare_s > 0 and p.profiled_loop_s > 0
    assert p.samples > 10
    # pyinstrument's samples account for the profiled window (its start and stop are the window's ends)
    assert 0.5 * p.profiled_loop_s <= p.sampled_s <= 1.05 * p.profiled_loop_s
    assert sum(t for _, t in p.by_file) == pytest.approx(p.sampled_s)
    assert [h.own_s for h in p.hot] == sorted((h.own_s for h in p.hot), reverse=True)
    assert all(h.total_s >= h.own_s for h in p.hot)
    # the numba kernels (physics, tracker, MPC) are found among the sampled functions
    assert p.kernel_count >= 2 and 0 < p.kernels_s < p.sampled_s


def test_compiled_kernels_are_found_where_pyinstrument_names_them() -> None:
    from ground_station.control import kernels

    code = kernels.formation_tick.py_func.__code__
    assert f"ground_station/control/kernels.py:{code.co_firstlineno}" in hs.compiled_kernels()


def test_replace_marked_replaces_or_appends_one_section() -> None:
    b, e = "<!-- x:begin -->", "<!-- x:end -->"
    assert marked("no section", b, e) is None
    assert marked(f"{e} {b}", b, e) is None  # an end before the begin is not a section
    text = f"head\n{b}\nold\n{e}\ntail\n"
    assert marked(text, b, e) == "\nold\n"
    assert replace_marked(text, b, e, "new\n\n") == f"head\n{b}\nnew\n{e}\ntail\n"
    assert replace_marked("head\n", b, e, "new", heading="## H") == f"head\n\n## H\n\n{b}\nnew\n{e}\n"
    assert replace_marked("head\n", b, e, "new") == f"head\n\n{b}\nnew\n{e}\n"


def test_a_config_that_cannot_run_in_lockstep_is_refused_by_name(capsys: pytest.CaptureFixture[str]) -> None:
    hil = hs.REPO / "config" / "experiments" / "hexagon_hil.yaml"  # NatNet mocap: real time only
    assert hs.main([str(hil), "--quick"], io.StringIO()) == 2
    err = capsys.readouterr().err
    assert err.startswith("hotspots: ") and "hexagon_hil.yaml" in err and "mocap.source" in err
