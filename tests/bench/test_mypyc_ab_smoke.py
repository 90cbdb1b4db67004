"""Smoke run of ``python -m tools.bench.mypyc_ab`` (interpreted against mypyc-compiled modules), so it
never rots: one small module, one short run each."""

from __future__ import annotations

import io
import re
import shutil
from pathlib import Path

import pytest

from tools.bench import mypyc_ab

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="mypyc needs a C compiler"),
]


def test_copy_tree_takes_no_compiled_module(tmp_path: Path) -> None:
    mypyc_ab.copy_tree(tmp_path)
    for pkg in mypyc_ab.PACKAGES:
        assert (tmp_path / pkg / "__init__.py").is_file()
    assert not list(tmp_path.rglob("*.so"))


def test_mypyc_ab_compiles_runs_both_and_compares_the_logs() -> None:
    out = io.StringIO()
    cfg = str(mypyc_ab.REPO / "config/experiments/paper_case1_severe.yaml")
    argv = [cfg, "--module", "ground_station/clock.py", "--duration", "0.5", "--repeat", "1"]
    assert mypyc_ab.main(argv, stdout=out) == 0
    text = out.getvalue()
    assert "compiled with mypyc: ground_station/clock.py" in text, text
    assert re.search(r"interpreted \(the program\): \d+\.\d{3}\s+median", text), text
    assert re.search(r"mypyc-compiled modules: +\d+\.\d{3}\s+median", text), text
    # the compiled clock does the same arithmetic: the same log, byte for byte
    assert re.search(r"interpreted / compiled: \d+\.\d{3}; same log.mcap: yes", text), text


def test_a_module_mypyc_cannot_compile_is_reported(tmp_path: Path) -> None:
    (tmp_path / "bad.py").write_text("x: int = 'not an int'\n")
    with pytest.raises(RuntimeError, match="mypyc failed"):
        mypyc_ab.compile_modules(tmp_path, ["bad.py"], tmp_path / "mypyc.log")
