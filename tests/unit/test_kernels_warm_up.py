"""The compiled kernels are compiled before a run's loop, never inside it (a compile takes ~1 s)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

from ground_station import tracker_kernel
from ground_station.config import load_config
from ground_station.control import dense_qp, uav_kernel
from ground_station.control import kernels as ugv_kernels
from ground_station.ftcc import kernels as ftcc_kernels
from ground_station.runner import ExperimentRunner
from sim_backends import kernels as sim_kernels
from tools.bench.teams import team_config

REPO = Path(__file__).resolve().parents[2]


def dispatchers() -> dict[str, CPUDispatcher]:
    out = {}
    for mod in (ugv_kernels, ftcc_kernels, dense_qp, tracker_kernel, sim_kernels, uav_kernel):
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == mod.__name__:
                out[f"{mod.__name__}.{name}"] = obj
    return out


@pytest.mark.parametrize("which", ["generated 1+3 (CBF filter)", "paper Case 1 (impedance)"])
def test_no_kernel_is_compiled_inside_the_loop(which: str) -> None:
    if which.startswith("paper"):
        sets = ["duration_s=3", "outputs.figures=false"]
        cfg = load_config(REPO / "config/experiments/paper_case1_severe.yaml", sets)
    else:
        cfg = team_config(3, duration_s=3.0)
    with tempfile.TemporaryDirectory() as d:
        runner = ExperimentRunner(cfg, Path(d))  # warms the kernels up
        before = {name: len(f.signatures) for name, f in dispatchers().items()}
        assert before["ground_station.control.kernels.formation_tick"] == 1
        assert before["ground_station.ftcc.kernels.cbf_rows"] == 1
        assert before["ground_station.tracker_kernel.track"] == 1
        assert before["sim_backends.kernels.mocap_sample"] == 1
        assert before["ground_station.ftcc.kernels.impedance_offsets"] == 1
        assert before["ground_station.ftcc.kernels.impedance_tick"] == 1
        assert before["ground_station.ftcc.kernels.cbf_exact"] == 1
        assert before["ground_station.control.uav_kernel.inner"] == 1
        runner.run()
        after = {name: len(f.signatures) for name, f in dispatchers().items()}
    assert after == before  # no new specialisation: nothing compiled while the loop ran
