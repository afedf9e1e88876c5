"""LIBERO assets (tiny config): all 13 objects load, settle, render depth; placement; split; report.

Reads the repository's ``assets/libero-hope`` (``OB_LIBERO_DIR`` overrides it);
a missing folder fails. Settled: the object rests on the table (lowest hull
point within 10 mm of z = 0: MuJoCo's default soft contacts let heavy draws sink
a few mm). Non-empty depth: in every view at least 20 pixels are nearer than the
bare table at that pixel by more than 5 mm (the object is seen). Placement: the
placed spec is the XML's geometry rotated by LIBERO's placement quaternions
(``obsim.objects``), its extents stand the tall objects up, and a real drop ends
upright (object-frame z within 20 degrees of world z; with the model's compiled
physics, since a sampled high centre of mass may tip a tall bottle over). Split:
the paper's single-box / curved lists.
"""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from obsim.config import SimConfig, load_gripper_geometry, repository_root, resolve_gripper_path
from obsim.generate import generate
from obsim.objects import (
    LIBERO_CURVED,
    LIBERO_DIR,
    LIBERO_SINGLE_BOX,
    libero_corpus,
    libero_placement_quat,
    quat_to_matrix,
)
from obsim.physics import sample_physics
from obsim.report import report
from obsim.scene import SceneModel

NAMES = [
    "alphabet_soup", "bbq_sauce", "butter", "chocolate_pudding", "cookies", "cream_cheese", "ketchup",
    "macaroni_and_cheese", "milk", "orange_juice", "popcorn", "salad_dressing", "tomato_sauce",
]  # fmt: skip
# The paper's split (not derived from the hulls: bbq_sauce has 3 boxes, macaroni_and_cheese 1).
SINGLE_BOX = {"butter", "cookies", "cream_cheese", "chocolate_pudding", "popcorn", "bbq_sauce"}
CURVED = {
    "alphabet_soup", "ketchup", "macaroni_and_cheese", "milk", "orange_juice", "salad_dressing",
    "tomato_sauce",
}  # fmt: skip
TALL = {"ketchup", "milk", "orange_juice", "salad_dressing", "bbq_sauce", "macaroni_and_cheese"}
CANS = {"alphabet_soup", "tomato_sauce"}
FLAT = {"butter", "chocolate_pudding", "cookies", "cream_cheese", "popcorn"}
UPRIGHT_COS = math.cos(math.radians(20.0))


def _up_cos(qpos: np.ndarray) -> float:
    """Cosine between the object-frame z axis and world z at a free-joint pose."""
    return float(quat_to_matrix(qpos[3:7])[2, 2])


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
            qpos, _, _ = sm.drop_and_settle(rng)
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


def test_default_dir_is_in_repository(libero_dir: Path) -> None:
    """The default asset folder is the repository's assets/libero-hope, with the NOTICE beside the objects."""
    default = repository_root() / LIBERO_DIR
    assert LIBERO_DIR == Path("assets/libero-hope")
    assert (default / "NOTICE.md").is_file()
    assert sorted(p.name for p in default.iterdir() if p.is_dir()) == NAMES


def test_paper_single_box_curved_split(libero_dir: Path) -> None:
    """The paper's split: single box = butter, cookies, cream cheese, chocolate pudding, popcorn,
    BBQ sauce; curved = the other 7."""
    assert set(LIBERO_SINGLE_BOX) == SINGLE_BOX and set(LIBERO_CURVED) == CURVED
    assert not SINGLE_BOX & CURVED and sorted(SINGLE_BOX | CURVED) == NAMES
    specs = {s.name: s for s in libero_corpus(libero_dir)}
    assert {n for n, s in specs.items() if s.single_box} == SINGLE_BOX
    assert {n for n, s in specs.items() if not s.single_box} == CURVED
    # the split is the paper's list, not the hull's box count
    assert len(specs["bbq_sauce"].collision) == 3 and len(specs["macaroni_and_cheese"].collision) == 1


def test_placement_quaternions() -> None:
    """LIBERO's placement (hope_objects.py rotations, read as MuJoCo does) for each group of objects."""
    h = math.sqrt(0.5)
    expected = {
        **{n: (h, 0.0, 0.0, h) for n in ("bbq_sauce", "cookies")},  # default pi/2 about x
        **{n: (0.0, 0.0, h, h) for n in CANS},  # pi/2 about z
        **{n: (0.0, 0.0, 0.0, 1.0) for n in FLAT - {"cookies"}},  # 0 about x
        **{n: (0.5, 0.5, 0.5, 0.5) for n in TALL - {"bbq_sauce"}},  # pi/2 about x, then pi/2 about z
    }
    assert sorted(expected) == NAMES
    for name, q in expected.items():
        np.testing.assert_allclose(libero_placement_quat(name), q, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(libero_placement_quat("not_a_hope_object"), (h, 0.0, 0.0, h), atol=1e-12)


def test_spec_is_xml_geometry_rotated(libero_dir: Path) -> None:
    """Hull points, collision and visual poses are the XML's rotated by the placement (one frame)."""
    for spec in libero_corpus(libero_dir):
        rot = quat_to_matrix(libero_placement_quat(spec.name))
        body = next(b for b in ET.parse(libero_dir / spec.name / f"{spec.name}.xml").iter("body")
                    if b.get("name") == "object")  # fmt: skip
        corners = []
        boxes = [g for g in body.iter("geom") if g.get("group", "0") == "0" and g.get("type") == "box"]
        visual = next(g for g in body.iter("geom") if g.get("group") == "1")
        assert len(boxes) == len(spec.collision), spec.name
        for g, c in zip(boxes, spec.collision, strict=True):
            pos = np.array([float(v) for v in g.get("pos", "0 0 0").split()])
            q = np.array([float(v) for v in g.get("quat", "1 0 0 0").split()])
            size = np.array([float(v) for v in g.get("size", "").split()])
            r_geom = quat_to_matrix(q / np.linalg.norm(q))
            np.testing.assert_allclose(c.pos, rot @ pos, atol=1e-12)
            np.testing.assert_allclose(quat_to_matrix(c.quat), rot @ r_geom, atol=1e-12)
            signs = np.array([[a, b, d] for a in (-1, 1) for b in (-1, 1) for d in (-1, 1)], dtype=float)
            corners.append((signs * size) @ r_geom.T + pos)
        np.testing.assert_allclose(spec.hull_points(), np.concatenate(corners) @ rot.T, atol=1e-12)
        vpos = np.array([float(v) for v in visual.get("pos", "0 0 0").split()])
        vq = np.array([float(v) for v in visual.get("quat", "1 0 0 0").split()])
        np.testing.assert_allclose(spec.visual_pos, rot @ vpos, atol=1e-12)
        np.testing.assert_allclose(quat_to_matrix(spec.visual_quat), rot @ quat_to_matrix(vq), atol=1e-12)
        p = spec.hull_points()
        np.testing.assert_allclose(spec.half_extents(), (p.max(0) - p.min(0)) / 2)
        np.testing.assert_allclose(spec.centre(), (p.max(0) + p.min(0)) / 2)


def test_placed_extents_upright(libero_dir: Path) -> None:
    """In the placed frame: bottles, cartons, BBQ sauce and the macaroni box are tallest along z; the
    cans stand on their flat face (round footprint in x-y, axis along z); the flat boxes lie on their
    largest face (thinnest along z)."""
    for spec in libero_corpus(libero_dir):
        e = spec.half_extents()
        if spec.name in TALL:
            assert int(np.argmax(e)) == 2 and e[2] > 1.3 * max(e[0], e[1]), (spec.name, e)
        elif spec.name in CANS:
            assert abs(e[0] - e[1]) < 0.001 and e[2] > max(e[0], e[1]), (spec.name, e)
        else:
            assert spec.name in FLAT
            assert int(np.argmin(e)) == 2 and e[2] < 0.6 * min(e[0], e[1]), (spec.name, e)


@pytest.mark.parametrize("name", ["ketchup", "milk", "alphabet_soup", "macaroni_and_cheese"])
def test_drop_ends_upright(libero_dir: Path, tiny_config: SimConfig, name: str) -> None:
    """A real MuJoCo drop and settle (tiny config, the model's compiled physics, 3 seeds) ends upright:
    the object-frame z axis within 20 degrees of world z, the hull resting on the table."""
    spec = next(s for s in libero_corpus(libero_dir) if s.name == name)
    grip = load_gripper_geometry(resolve_gripper_path(tiny_config))
    sm = SceneModel(spec, tiny_config, grip)
    try:
        for seed in range(3):
            qpos = sm.drop_and_settle(np.random.default_rng(100 + seed))[0]
            assert _up_cos(qpos) > UPRIGHT_COS, (name, seed, qpos)
            low = float(sm.hull_world(qpos)[:, 2].min())
            assert -0.01 < low < 0.01, (name, seed, low)
    finally:
        sm.close()
