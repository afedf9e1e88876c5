"""Shared fixtures of the obtrain tests. torch runs on one thread (the CI
machine is shared). ``small_synthetic`` is the seeded multi-view loop fixture
of ``synthetic_data.py``; the synthetic-oracle test writes its data with
``obsim.synthetic``."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))

from synthetic_data import write_dataset

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="session")
def small_synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic dataset (fast tests of the training loop)."""
    path: Path = write_dataset(
        tmp_path_factory.mktemp("small-synth"), {"train": 384, "val": 128, "cal": 200, "test": 200}, seed=3
    )
    return path
