"""Reading data never pulls in the simulator: obsim.dataset, obsim.shards and obsim.synthetic import
without MuJoCo or the corpus generator (the shard format lives in obsim.shards, numpy only)."""

from __future__ import annotations

import subprocess
import sys


def test_reading_a_dataset_does_not_import_mujoco() -> None:
    code = (
        "import sys\n"
        "import obsim.dataset, obsim.shards, obsim.synthetic\n"
        "bad = sorted(m for m in ('mujoco', 'obsim.generate', 'obsim.scene', 'obsim.physics', 'torch')"
        " if m in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "", f"imported: {out.stdout.strip()}"
