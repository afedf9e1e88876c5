"""Shared fixtures of the obsim tests.

Rendering runs headless (``MUJOCO_GL=egl`` unless set). The LIBERO assets are
read from the repository's ``assets/libero-hope`` (``OB_LIBERO_DIR`` overrides
it); a missing folder fails the LIBERO tests, never skips.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from obsim.config import SimConfig, load_config, repository_root
from obsim.objects import LIBERO_DIR

ROOT = repository_root()
TINY = ROOT / "configs" / "sim" / "tiny.toml"


@pytest.fixture(scope="session")
def tiny_config() -> SimConfig:
    """configs/sim/tiny.toml."""
    return load_config(TINY)


@pytest.fixture(scope="session")
def libero_dir() -> Path:
    """The LIBERO asset folder (must exist)."""
    d = Path(os.environ.get("OB_LIBERO_DIR", str(ROOT / LIBERO_DIR)))
    assert d.is_dir(), f"LIBERO assets not found at {d}: set OB_LIBERO_DIR"
    return d
