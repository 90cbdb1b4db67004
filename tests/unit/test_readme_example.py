"""The experiment shown in the README is a valid experiment (so the README never shows a stale key)."""

from __future__ import annotations

import re
from pathlib import Path

from ground_station.config import load_config

README = Path(__file__).resolve().parents[2] / "README.md"


def test_the_readme_experiment_validates(tmp_path: Path) -> None:
    m = re.search(r"```yaml\n(version: 1\n.*?)```", README.read_text(), re.S)
    assert m is not None, "README: the ```yaml experiment block is gone"
    path = tmp_path / "readme_example.yaml"
    path.write_text(m.group(1))
    cfg = load_config(path)
    assert cfg.experiment == "my_run" and len(cfg.vehicles) == 2
    assert cfg.safety.stop_repeat_s == 0.25 and cfg.safety.on_write_failure == "abort"
