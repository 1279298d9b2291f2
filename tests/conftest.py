"""Shared fixtures: random generators with fixed seeds, the paper's obstacle sets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "configs" / "scenarios"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261212)
