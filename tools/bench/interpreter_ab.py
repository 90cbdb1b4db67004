"""Lockstep runs of the program on this interpreter against the same program on another interpreter.

::

    python -m tools.bench.interpreter_ab --python /usr/bin/python3.11             # Case 1 and 1 + 6, 60 s, 3 runs each
    python -m tools.bench.interpreter_ab --python /usr/bin/python3.11 --venv /tmp/venv-other --repeat 5

The same source tree, the same dependency versions, the same experiment: only the interpreter's build
differs. The other interpreter gets a virtual environment of its own (``--venv DIR``, created and
filled with the project's dependencies if it has no ``bin/python`` yet; default: a temporary one,
≈ 35 s to install), from which the tree is run with ``PYTHONPATH`` set to it. Each experiment runs
with both interpreters, alternating, in fresh processes; the lines give the loop's wall time
(``summary.json`` → ``wall_time_s``) of each run, the ratio of the medians, and whether both wrote
the same ``log.mcap`` (they must: same arithmetic, same random draws).

Why: CPython built without profile-guided optimisation and link-time optimisation, with the
interpreter in a shared ``libpython`` (pyenv's default build), runs the same Python code slower than
a distribution's build of the same version (Debian's, a static executable built with both). The
``Makefile`` builds ``.venv`` on the distribution's interpreter when there is one (``PY``); this
measures what that choice is worth on the machine at hand.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Final, TextIO

from tools.bench.mypyc_ab import REPO, compare_runs

DEFAULT_EXPERIMENTS: Final = ("config/experiments/paper_case1_severe.yaml", "config/experiments/hexagon_nominal.yaml")
_DESCRIBE: Final = """
import platform, sys
shared = "libpython" in open("/proc/self/maps").read()
where = "shared" if shared else "in the executable"
name = f"{platform.python_implementation()} {platform.python_version()}"
print(f"{name}, {sys.base_prefix}, libpython {where}")
"""


def describe(python: str) -> str:
    """One line on the interpreter ``python``: version, prefix, and whether libpython is a shared library."""
    p = subprocess.run([python, "-c", _DESCRIBE], capture_output=True, text=True, check=True)
    return p.stdout.strip()


def ensure_venv(python: str, venv: Path, log: Path) -> str:
    """``venv``'s interpreter, after creating ``venv`` with ``python`` and installing the project's
    dependencies into it if it has none yet; raises with pip's output if that fails."""
    exe = venv / "bin" / "python"
    if exe.exists():
        return str(exe)
    with open(log, "wb") as f:
        for cmd in (
            [python, "-m", "venv", str(venv)],
            [str(exe), "-m", "pip", "install", "--quiet", "--upgrade", "pip"],
            [str(exe), "-m", "pip", "install", "--quiet", "-e", str(REPO)],
        ):
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT).returncode
            if rc != 0:
                tail = log.read_text(errors="replace").splitlines()[-15:]
                raise RuntimeError(f"{' '.join(cmd)} failed (exit {rc}; {log}):\n" + "\n".join(tail))
    return str(exe)


def main(argv: list[str] | None = None, stdout: TextIO | None = None) -> int:
    out = stdout if stdout is not None else sys.stdout
    p = argparse.ArgumentParser(prog="python -m tools.bench.interpreter_ab", description=__doc__.split("\n", 1)[0])
    p.add_argument("configs", nargs="*", type=Path, default=[REPO / c for c in DEFAULT_EXPERIMENTS])
    p.add_argument("--python", required=True, help="the other interpreter (e.g. /usr/bin/python3.11)")
    p.add_argument("--venv", type=Path, help="its virtual environment (created if missing; default: a temporary one)")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat must be at least 1 (got {args.repeat})")
    if shutil.which(args.python) is None:
        p.error(f"--python {args.python}: no such interpreter")
    with tempfile.TemporaryDirectory(prefix="interpreter_ab_") as d:
        venv = args.venv if args.venv is not None else Path(d) / "venv"
        other = ensure_venv(args.python, venv, Path(d) / "pip.log")
        here = sys.executable
        print(f"A (this one): {here}: {describe(here)}", file=out)
        print(f"B (--python): {other}: {describe(other)}", file=out)
        for config in args.configs:
            a, b = ("A, this interpreter", REPO, here), ("B, --python", REPO, other)
            ma, mb, same = compare_runs(out, config, args.duration, args.repeat, Path(d), a, b)
            rtf = f"real-time factor {args.duration / ma:.1f}× (A), {args.duration / mb:.1f}× (B)"
            print(f"  A / B: {ma / mb:.3f}; {rtf}; same log.mcap: {'yes' if same else 'NO'}", file=out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
