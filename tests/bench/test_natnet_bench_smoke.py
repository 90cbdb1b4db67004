"""Smoke run of the NatNet decode benchmark (``python -m tools.bench.natnet_bench --quick``) so it never rots.

No timing is asserted: only that the benchmark runs (with and without the PyPI ``natnet`` package), that its
report and the docs section it writes are complete, and that both decoders agree on every frame.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

import pytest

from tools.bench import natnet_bench as nb

HAVE_NATNET = nb.load_natnet()[0] is not None
needs_natnet = pytest.mark.skipif(
    not HAVE_NATNET, reason=f"PyPI natnet not installed (`pip install {nb.NATNET_REQUIREMENT}`): comparison skipped"
)


def test_quick_run_prints_the_table_and_updates_only_the_marked_section(tmp_path: Path) -> None:
    doc = tmp_path / "natnet.md"
    doc.write_text(f"# NatNet\n\nbefore\n\n{nb.BEGIN_MARK}\nold numbers\n{nb.END_MARK}\n\nafter\n")
    out = io.StringIO()
    assert nb.main(["--quick", "--repeat", "1", "--number", "3", "--write", "--doc", str(doc)], out) == 0
    printed = out.getvalue()
    assert "| frame (NatNet 3.0) |" in printed and "written to" in printed
    for n in nb.BODY_COUNTS:
        assert f"| {n} rigid bod" in printed
    text = doc.read_text()
    assert "old numbers" not in text and "quick smoke run" in text
    assert text.startswith("# NatNet\n\nbefore\n") and text.rstrip().endswith("after")
    assert text.count(nb.BEGIN_MARK) == text.count(nb.END_MARK) == 1
    assert str(tmp_path) not in text  # the command shown omits --doc PATH


def test_every_case_decodes_to_the_encoder_input() -> None:
    cases = nb.build_cases()
    assert [c.n_bodies for c in cases if c.synthetic] == list(nb.BODY_COUNTS)
    for case in cases:
        agreement = nb.check_case(case, None)
        assert agreement.ok, agreement.problems
        assert agreement.bodies == case.n_bodies


@needs_natnet
def test_both_decoders_agree_on_positions() -> None:
    theirs, _ = nb.load_natnet()
    assert theirs is not None
    for case in nb.build_cases():
        agreement = nb.check_case(case, theirs)
        assert agreement.ok, (case.label, agreement.problems)
        mine = nb.our_poses(nb.our_decoder(case.clock_hz)(case.blob))
        other = nb.their_poses(theirs.make_decoder(nb.BENCH_VERSION)(case.blob))
        assert [p[1] for p in mine] == [p[1] for p in other]  # positions, exactly
    report = nb.run(quick=True, repeat=1, number=2)
    assert report.natnet_version is not None and report.all_agree
    assert all(r.theirs is not None and r.ratio is not None for r in report.rows)


def test_without_natnet_it_says_so_and_still_measures_ours(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("natnet", "natnet.data_frame", "natnet.packet_buffer", "natnet.version"):
        monkeypatch.setitem(sys.modules, name, None)  # import now raises ImportError
    theirs, why = nb.load_natnet()
    assert theirs is None and "not installed" in why
    out = io.StringIO()
    assert nb.main(["--quick", "--repeat", "1", "--number", "2"], out) == 0
    printed = out.getvalue()
    assert "not installed" in printed and "Only this decoder was measured" in printed
    report = nb.run(quick=True, repeat=1, number=2)
    assert report.natnet_version is None
    assert all(r.theirs is None and r.ours.fps > 0 for r in report.rows)


def test_a_disagreement_is_reported_and_fails_the_run(monkeypatch: pytest.MonkeyPatch) -> None:
    real_poses = nb.their_poses

    def shifted(df: object) -> tuple[nb.Pose, ...]:
        return tuple((i, (p[0] + 1.0, *p[1:]), q, e, v) for i, p, q, e, v in real_poses(df))

    if HAVE_NATNET:
        monkeypatch.setattr(nb, "their_poses", shifted)
    else:  # without natnet only the encoder-input check can fail: break our side instead
        monkeypatch.setattr(nb, "our_poses", lambda f: ())
    out = io.StringIO()
    assert nb.main(["--quick", "--repeat", "1", "--number", "2"], out) == 1
    assert "disagreement on" in out.getvalue()
