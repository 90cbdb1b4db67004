"""Smoke run of ``python -m tools.bench.interpreter_ab`` (the program on two interpreters), so it never
rots: the other interpreter is this one's, in a venv of its own made by the tool; one short run each."""

from __future__ import annotations

import io
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tools.bench import interpreter_ab

pytestmark = pytest.mark.slow


def test_describe_names_the_version_and_where_libpython_is() -> None:
    line = interpreter_ab.describe(sys.executable)
    assert re.match(r"CPython 3\.\d+\.\d+, /\S+, libpython (shared|in the executable)$", line), line


def test_interpreter_ab_makes_the_venv_runs_both_and_compares_the_logs(tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    # a venv of this interpreter that sees this venv's packages (a .pth file): nothing to download
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    (site,) = (venv / "lib").glob("python3*/site-packages")
    (site / "parent_venv.pth").write_text("\n".join(p for p in sys.path if p.endswith("site-packages")) + "\n")
    out = io.StringIO()
    cfg = str(interpreter_ab.REPO / "config/experiments/paper_case1_severe.yaml")
    argv = [cfg, "--python", sys.executable, "--venv", str(venv), "--duration", "0.5", "--repeat", "1"]
    assert interpreter_ab.main(argv, stdout=out) == 0
    text = out.getvalue()
    assert re.search(r"^A \(this one\): .*CPython 3\.", text, re.M), text
    assert re.search(rf"^B \(--python\): {re.escape(str(venv))}/bin/python: CPython 3\.", text, re.M), text
    assert re.search(r"A, this interpreter: +\d+\.\d{3}\s+median", text), text
    assert re.search(r"B, --python: +\d+\.\d{3}\s+median", text), text
    # the same tree on the same interpreter build: the same log, byte for byte
    assert re.search(r"A / B: \d+\.\d{3}; real-time factor [\d.]+× \(A\), [\d.]+× \(B\); same log.mcap: yes", text)


def test_a_missing_interpreter_is_refused() -> None:
    with pytest.raises(SystemExit) as e:
        interpreter_ab.main(["--python", "/no/such/python3"], stdout=io.StringIO())
    assert e.value.code == 2


def test_a_venv_that_cannot_be_made_is_reported(tmp_path: Path) -> None:
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\necho 'no venv here' >&2\nexit 3\n")
    fake.chmod(0o755)
    with pytest.raises(RuntimeError, match=r"-m venv .* failed \(exit 3"):
        interpreter_ab.ensure_venv(str(fake), tmp_path / "v", tmp_path / "pip.log")
