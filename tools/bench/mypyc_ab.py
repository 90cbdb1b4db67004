"""Lockstep runs of the interpreted program against the same program with some modules compiled by mypyc.

::

    python -m tools.bench.mypyc_ab                              # paper Case 1 and hexagon_nominal, 20 s, 2 runs each
    python -m tools.bench.mypyc_ab --repeat 3 --module ground_station/runlog.py --module drivers/codec.py

The program is typed (``mypy`` clean), so mypyc can compile its modules to C extensions without a
change to the code. This copies ``ground_station/``, ``drivers/`` and ``sim_backends/`` to a temporary
directory, compiles the given modules there (default: :data:`DEFAULT_MODULES`, the modules where a
profile of paper Case 1 finds most of the interpreted time that mypyc can compile: classes that other,
interpreted modules subclass cannot be), checks that the compiled modules are the ones imported, and
runs each experiment with the interpreted tree and with the compiled copy, alternating, in fresh
processes. It prints the loop's wall time (``summary.json`` → ``wall_time_s``) of each run, the ratio
of the medians, and whether both trees wrote the same ``log.mcap`` (they must: same arithmetic).
Results and figures are not written. Needs a C compiler and the Python headers (mypyc's own needs).
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Final, TextIO

from tools.bench.ab_report import run_ab

REPO: Final = Path(__file__).resolve().parents[2]
PACKAGES: Final = ("ground_station", "drivers", "sim_backends")
DEFAULT_MODULES: Final = (
    "ground_station/runlog.py",
    "ground_station/series.py",
    "ground_station/estimation.py",
    "ground_station/control/uav.py",
    "sim_backends/world.py",
    "sim_backends/quadrotor.py",
)
DEFAULT_EXPERIMENTS: Final = ("config/experiments/paper_case1_severe.yaml", "config/experiments/hexagon_nominal.yaml")


def copy_tree(dest: Path) -> None:
    """The program's packages (sources only) and its ``pyproject.toml`` under ``dest``."""
    ignore = shutil.ignore_patterns("*.so")  # numba's caches are copied (valid: copy2 keeps the sources' times)
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, dest / pkg, ignore=ignore)
    shutil.copy2(REPO / "pyproject.toml", dest / "pyproject.toml")  # mypy's settings, which mypyc reads


def compile_modules(tree: Path, modules: list[str], log: Path) -> None:
    """mypyc ``modules`` (paths relative to ``tree``) in place; raises with mypyc's output if it fails."""
    with open(log, "wb") as f:
        rc = subprocess.run(
            [sys.executable, "-m", "mypyc", *modules], cwd=tree, stdout=f, stderr=subprocess.STDOUT
        ).returncode
    if rc != 0:
        tail = log.read_text(errors="replace").splitlines()[-15:]
        raise RuntimeError(f"mypyc failed (exit {rc}; {log}):\n" + "\n".join(tail))


def imported_files(pythonpath: Path, modules: list[str]) -> list[str]:
    """The files Python imports for ``modules`` with ``PYTHONPATH=pythonpath``."""
    names = [m.removesuffix(".py").replace("/", ".") for m in modules]
    code = "import importlib, sys\nfor n in sys.argv[1:]: print(importlib.import_module(n).__file__)"
    out = subprocess.run(
        [sys.executable, "-c", code, *names],
        cwd=pythonpath,
        env=_env(pythonpath),
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.split()


def _env(pythonpath: Path) -> dict[str, str]:
    """``PYTHONPATH`` for a run of the tree ``pythonpath`` (which is also its working directory: ``python -m``
    and ``-c`` put the working directory before ``PYTHONPATH``)."""
    return {**os.environ, "PYTHONPATH": str(pythonpath)}


def run_once(pythonpath: Path, config: Path, duration_s: float, out_dir: Path, python: str = sys.executable) -> float:
    """One lockstep run in a fresh process of ``python`` (default: this one); returns the loop's wall time [s]."""
    cmd = [python, "-m", "ground_station.cli", "run", str(config), "--out", str(out_dir)]
    for s in ("outputs.figures=false", "outputs.report=false", f"duration_s={duration_s}"):
        cmd += ["--set", s]
    p = subprocess.run(cmd, cwd=pythonpath, env=_env(pythonpath), capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"run failed ({pythonpath}): {' '.join(cmd)}\n{p.stderr[-2000:]}")
    return float(json.loads((out_dir / "summary.json").read_text())["wall_time_s"])


RunSpec = tuple[str, Path, str]
"""A variant of :func:`compare_runs`: its label, the tree on ``PYTHONPATH`` and the interpreter."""


def compare_runs(
    out: TextIO, config: Path, duration_s: float, repeat: int, work: Path, a: RunSpec, b: RunSpec
) -> tuple[float, float, bool]:
    """Run ``config`` with ``a`` and ``b``, alternating, ``repeat`` times each (:func:`run_once`, scratch
    directories under ``work``), print the lines of :func:`tools.bench.ab_report.run_ab`; return the two
    medians [s] and whether every pair of runs wrote the same ``log.mcap``."""
    same: list[bool] = []

    def run_a(i: int) -> float:
        return run_once(a[1], config, duration_s, work / f"a{i}", python=a[2])

    def run_b(i: int) -> float:
        first, second = work / f"a{i}", work / f"b{i}"
        wall = run_once(b[1], config, duration_s, second, python=b[2])
        same.append(filecmp.cmp(first / "log.mcap", second / "log.mcap", shallow=False))
        shutil.rmtree(first)
        shutil.rmtree(second)
        return wall

    title = f"{config.stem}, {duration_s:g} s simulated"
    ma, mb = run_ab(out, title, repeat, (a[0], run_a), (b[0], run_b))
    return ma, mb, all(same)


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    out = stdout if stdout is not None else sys.stdout
    p = argparse.ArgumentParser(prog="python -m tools.bench.mypyc_ab", description=__doc__.split("\n", 1)[0])
    p.add_argument("configs", nargs="*", type=Path, default=[REPO / c for c in DEFAULT_EXPERIMENTS])
    p.add_argument("--module", action="append", dest="modules", help="a module to compile (path); repeatable")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args(argv)
    modules: list[str] = args.modules or list(DEFAULT_MODULES)
    with tempfile.TemporaryDirectory(prefix="mypyc_ab_") as d:
        tree = Path(d) / "tree"
        copy_tree(tree)
        compile_modules(tree, modules, Path(d) / "mypyc.log")
        files = imported_files(tree, modules)
        not_compiled = [f for f in files if not f.endswith(".so")]
        if not_compiled:
            raise RuntimeError(f"compiled tree imports interpreted modules: {not_compiled}")
        compiled_here = [f for f in imported_files(REPO, modules) if not f.endswith(".py")]
        if compiled_here:
            raise RuntimeError(f"the interpreted tree imports compiled modules: {compiled_here}")
        print(f"compiled with mypyc: {', '.join(modules)}", file=out)
        for config in args.configs:
            a = ("interpreted (the program)", REPO, sys.executable)
            b = ("mypyc-compiled modules", tree, sys.executable)
            mi, mc, same = compare_runs(out, config, args.duration, args.repeat, Path(d), a, b)
            print(f"  interpreted / compiled: {mi / mc:.3f}; same log.mcap: {'yes' if same else 'NO'}", file=out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
