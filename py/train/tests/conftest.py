"""Shared fixtures of the obtrain tests. torch runs on one thread (the CI
machine is shared). ``small_synthetic`` is the seeded multi-view loop fixture
of ``synthetic_data.py``; ``tiny_corpus`` is one ``obsim generate`` of
configs/sim/tiny.toml shared by the tests that read a MuJoCo corpus; the
synthetic-oracle test writes its data with ``obsim.synthetic``."""

from __future__ import annotations

import os
import subprocess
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


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """configs/sim/tiny.toml through the ``obsim generate`` CLI (read-only for the tests that use it)."""
    data = tmp_path_factory.mktemp("tiny-corpus") / "tiny"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    tiny = str(REPO / "configs/sim/tiny.toml")
    subprocess.run(
        [sys.executable, "-m", "obsim.cli", "generate", "--config", tiny, "--out", str(data), "--quiet"],
        check=True,
        env=env,
        timeout=300,
        cwd=REPO,
    )
    return data
