"""Smoke run of ``python -m tools.bench.breakdown`` (CPU time per part of a lockstep run), so it never rots.

No timing is asserted: the parts must nest (a child never costs more than its parent), the counts must be
those of the run (one simulator step and one tick per inner period, a control tick every 4th), and the
wrappers must be gone afterwards.
"""

from __future__ import annotations

import io

from tools.bench import breakdown as bd


def test_breakdown_counts_every_part_and_leaves_nothing_wrapped() -> None:
    from ground_station.control import ugv
    from ground_station.runner import ExperimentRunner
    from sim_backends.world import SimWorld

    before = (SimWorld.advance, ExperimentRunner._tick, ugv.FormationMpc.solve, ugv.ugv_control_step)
    out = io.StringIO()
    assert bd.main(["--team", "2", "--duration", "1"], out) == 0
    assert (SimWorld.advance, ExperimentRunner._tick, ugv.FormationMpc.solve, ugv.ugv_control_step) == before
    from drivers.loopback import LoopbackTransport

    assert "send" not in LoopbackTransport.__dict__  # an inherited method: the wrapper was deleted, not left behind
    text = out.getvalue()
    rows = {line.split("|")[1].strip().replace("&nbsp;", ""): line.split("|")[2:5] for line in text.splitlines()
            if line.startswith("| ") and "CPU [s]" not in line}  # fmt: skip
    ticks = int(rows["ground station: ExperimentRunner._tick"][2])
    control = int(rows["control tick (50 Hz): supervisor … MPC, FL, wheel commands"][2])
    # 1 s at 200 Hz; the control tick every 4th once every vehicle has been seen (not at the first tick)
    assert ticks == 200 and 45 <= control <= 50
    assert float(rows["control tick (50 Hz): supervisor … MPC, FL, wheel commands"][0]) <= float(
        rows["ground station: ExperimentRunner._tick"][0]
    )
    assert "Loop total" in text and "50× target" in text
