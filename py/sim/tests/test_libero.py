"""LIBERO assets (tiny config): all 13 objects load, settle, render non-empty depth; report base rates.

Reads ``OB_LIBERO_DIR`` (default ``../shared/assets/libero-hope``); a missing
folder fails. Settled: the object rests on the table (lowest hull point within
10 mm of z = 0: MuJoCo's default soft contacts let heavy draws sink a few mm).
Non-empty depth: in every view at least 20 pixels are nearer
than the bare table at that pixel by more than 5 mm (the object is seen).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from obsim.config import SimConfig, load_gripper_geometry, resolve_gripper_path
from obsim.generate import generate
from obsim.objects import libero_corpus
from obsim.report import report
from obsim.scene import SceneModel, sample_physics

NAMES = [
    "alphabet_soup", "bbq_sauce", "butter", "chocolate_pudding", "cookies", "cream_cheese", "ketchup",
    "macaroni_and_cheese", "milk", "orange_juice", "popcorn", "salad_dressing", "tomato_sauce",
]  # fmt: skip
SINGLE_BOX = {"butter", "chocolate_pudding", "cookies", "cream_cheese", "macaroni_and_cheese", "popcorn"}


def test_all_objects_load_settle_render(libero_dir: Path, tiny_config: SimConfig) -> None:
    specs = libero_corpus(libero_dir)
    assert [s.name for s in specs] == NAMES
    assert {s.name for s in specs if s.single_box} == SINGLE_BOX
    grip = load_gripper_geometry(resolve_gripper_path(tiny_config))
    for i, spec in enumerate(specs):
        sm = SceneModel(spec, tiny_config, grip)
        try:
            rng = np.random.default_rng(i)
            sm.set_physics(sample_physics(tiny_config, spec, rng))
            qpos, _ = sm.drop_and_settle(rng)
            low = float(sm.hull_world(qpos)[:, 2].min())
            assert -0.01 < low < 0.01, (spec.name, low)
            _, depth = sm.render_views()
            sm.restore(qpos)
            sm.data.qpos[sm.obj_qpos.start + 2] = 5.0  # lift the object out of view: bare table
            _, table = sm.render_views()
            seen = ((table - depth) > 0.005).sum(axis=(1, 2))
            assert np.all(seen >= 20), (spec.name, seen)
        finally:
            sm.close()


def test_libero_generate_and_report(libero_dir: Path, tiny_config: SimConfig, tmp_path: Path) -> None:
    out = tmp_path / "libero"
    summary = generate(f"libero:{libero_dir}", tiny_config, out, workers=2, progress=False)
    assert summary["complete"]
    buf = io.StringIO()
    result = report(out, out=buf)
    print(buf.getvalue())
    rows = {r["name"]: r for r in result["per_object"]}
    assert sorted(rows) == NAMES
    assert all(r["scenes"] == 1 and r["success_rate"] is not None for r in rows.values())
    for name in NAMES:
        assert name in buf.getvalue()


@pytest.mark.parametrize("name", ["ketchup", "bbq_sauce"])
def test_quirky_assets(libero_dir: Path, name: str) -> None:
    """ketchup: 12 box hulls with non-unit quaternions; bbq_sauce: a commented-out mesh path."""
    spec = next(s for s in libero_corpus(libero_dir) if s.name == name)
    for g in spec.collision:
        assert abs(np.linalg.norm(g.quat) - 1.0) < 1e-12
    assert spec.visual_msh is not None and len(spec.visual_msh) > 1000
    assert len(spec.collision) == {"ketchup": 12, "bbq_sauce": 3}[name]
