"""Shared fixtures: repo paths and the shared/ data folder beside the clone."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXPERIMENTS = REPO / "config" / "experiments"


@pytest.fixture
def experiments_dir() -> Path:
    return EXPERIMENTS
