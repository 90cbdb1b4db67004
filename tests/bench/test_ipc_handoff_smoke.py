"""``python -m tools.bench.ipc_handoff`` at a tiny size: both hand-offs run and are reported."""

from __future__ import annotations

import io

from tools.bench.ipc_handoff import main, pipe_round_trips, spin_round_trips


def test_both_handoffs_complete_and_the_report_names_them() -> None:
    assert pipe_round_trips(50) > 0 and spin_round_trips(50) > 0  # every trip came back (else: a hang)
    out = io.StringIO()
    assert main(["--trips", "50", "--repeat", "1"], stdout=out) == 0
    text = out.getvalue()
    assert "blocking pipe" in text and "shared-memory spin" in text and "pipe / spin:" in text
