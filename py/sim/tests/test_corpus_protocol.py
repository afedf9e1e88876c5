"""The corpus to the paper's protocol: hidden physics that acts, rho on the admissible set.

Named regressions of the corpus issue, on all 26 objects (13 procedural, 13
LIBERO-HOPE from the repository's assets):

* ``com_is_applied``: after the physics write MuJoCo's ``xipos`` is the drawn
  centre of mass (paper, "Corpus, Architecture, and Training": the centre of
  mass is displaced inside the hull, "so scenes that render identically grasp
  differently").
* ``collision_box_follows_com``: with the centre of mass at the edge of its
  range every object comes to rest within 400 steps (a stale collision box
  culls contacts on one side and the object keeps rocking).
* ``mass_constants_refreshed``: a 1 kg draw of each object is grasped and
  lifted without a MuJoCo instability warning (``mj_setConst`` recomputes the
  mass-derived constants).
* ``rho_on_admissible_set``: >= 95% of rho's draws are executable with both
  jaws on the object (paper, "Learning Problem": rho "supported on the
  admissible set"; A3).
* ``rho_weighted_equals_rho``: the w-weighted mean outcome of nu's draws equals
  the mean under direct rho draws within 3 standard errors (Algorithm 1,
  w = d rho / d nu).
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from obsim.config import SimConfig, load_gripper_geometry, resolve_gripper_path
from obsim.generate import SceneGenerator
from obsim.objects import ObjectSpec, libero_corpus, procedural_corpus, quat_to_matrix
from obsim.physics import Physics, com_range, inside_hull, sample_physics
from obsim.proposal import (
    Admissible,
    admissible_from_box,
    focus_density,
    sample_nu,
    sample_rho,
    weights_from_tau,
)
from obsim.rollout import GraspExecutor
from obsim.scene import SceneModel


@pytest.fixture(scope="module")
def all_objects(libero_dir: Path) -> list[ObjectSpec]:
    return procedural_corpus() + libero_corpus(libero_dir)


@pytest.fixture(scope="module")
def models(all_objects: list[ObjectSpec], tiny_config: SimConfig) -> list[tuple[SceneModel, GraspExecutor]]:
    grip = load_gripper_geometry(resolve_gripper_path(tiny_config))
    out = []
    for spec in all_objects:
        sm = SceneModel(spec, tiny_config, grip)
        out.append((sm, GraspExecutor(sm)))
    return out


def _edge_com(spec: ObjectSpec, cfg: SimConfig) -> np.ndarray:
    """The point of the centre-of-mass range (inside the hull) farthest out, relative to the range."""
    centre, half = com_range(spec, cfg.scene)
    rng = np.random.default_rng(0)
    cand = centre + rng.uniform(-1.0, 1.0, (4096, 3)) * half
    cand = cand[inside_hull(spec, cand, cfg.scene.com_inset_m)]
    assert len(cand), spec.name
    score = np.max(np.abs(cand - centre) / np.maximum(half, 1e-9), axis=1)
    out: np.ndarray = cand[int(np.argmax(score))] - centre
    return out


def test_com_is_applied(models: list[tuple[SceneModel, GraspExecutor]], tiny_config: SimConfig) -> None:
    # Paper "Corpus, Architecture, and Training": the centre of mass is displaced inside the hull.
    rng = np.random.default_rng(3)
    for sm, _ in models:
        for _ in range(2):
            phys = sample_physics(tiny_config, sm.spec, rng)
            assert np.linalg.norm(phys.com_offset_m) > 1e-4, sm.spec.name
            sm.set_physics(phys)
            qpos = np.array([0.01, -0.02, 0.3, math.cos(0.3), 0.0, 0.0, math.sin(0.3)])
            sm.restore(qpos)
            mujoco.mj_forward(sm.model, sm.data)
            want = qpos[:3] + quat_to_matrix(qpos[3:7]) @ (sm.spec.centre() + np.asarray(phys.com_offset_m))
            got = sm.data.xipos[sm.object_body]
            np.testing.assert_allclose(got, want, atol=1e-9, err_msg=sm.spec.name)
            assert sm.model.body_mass[sm.object_body] == pytest.approx(phys.mass_kg)
            inside = inside_hull(sm.spec, (sm.spec.centre() + np.asarray(phys.com_offset_m))[None])
            assert bool(inside[0]), f"{sm.spec.name}: the centre of mass left the hull"


def test_collision_box_follows_com(
    models: list[tuple[SceneModel, GraspExecutor]], tiny_config: SimConfig
) -> None:
    # Paper "Corpus, Architecture, and Training" (scene prior: drop and settle with the sampled COM).
    slow = []
    for k, (sm, _) in enumerate(models):
        off = _edge_com(sm.spec, tiny_config)
        sm.set_physics(Physics(0.8, 0.25, (float(off[0]), float(off[1]), float(off[2]))))
        _, steps, ok = sm.drop_and_settle(np.random.default_rng(k))
        if not (ok and steps <= 400):
            slow.append((sm.spec.name, steps, ok))
    assert not slow, f"objects that did not come to rest within 400 steps at an edge COM: {slow}"


def test_mass_constants_refreshed(
    models: list[tuple[SceneModel, GraspExecutor]], tiny_config: SimConfig
) -> None:
    # Paper "A Two-Tier Physics Stack": the rollout uses the scene's sampled mass; a 1 kg draw
    # must not run on the compiled 0.25 kg body's constants (diverging, MuJoCo warnings).
    flagged = []
    lifted = 0
    for k, (sm, ex) in enumerate(models):
        sm.set_physics(Physics(1.5, 1.0, (0.0, 0.0, 0.0)))
        qpos, _, ok = sm.drop_and_settle(np.random.default_rng(50 + k))
        assert ok, sm.spec.name
        _, box = sm.state(qpos, Physics(1.5, 1.0, (0.0, 0.0, 0.0)))
        adm = admissible_from_box(box, ex.scene.grip, tiny_config.proposal)
        ran = 0
        for a in sample_rho(np.random.default_rng(k), 3, adm).actions:
            r = ex.rollout(qpos, a)
            ran += int(r.executable)
            if r.unstable:
                flagged.append(sm.spec.name)
            lifted += int(r.success)
        assert ran >= 1, f"{sm.spec.name}: no executable grasp to lift"
    print(f"1 kg, mu 1.5: {lifted} of 78 grasps lifted the object (12 N grip)")
    assert not flagged, f"1 kg rollouts flagged unstable: {flagged}"
    assert lifted >= 2, f"only {lifted} of 78 grasps lifted a 1 kg object with mu 1.5"


def _settled_scenes(corpus: str, cfg: SimConfig, n: int) -> tuple[SceneGenerator, list[object]]:
    gen = SceneGenerator(corpus, cfg)
    return gen, [gen.settle(3, 500 + i, i) for i in range(n)]


@pytest.mark.parametrize("corpus", ["procedural", "libero"])
def test_rho_on_admissible_set(corpus: str, tiny_config: SimConfig, libero_dir: Path) -> None:
    # Paper "Learning Problem": rho is supported on the admissible set and has full support on it
    # (A3); executable with both jaws on the object for >= 95% of rho's draws.
    name = "procedural" if corpus == "procedural" else f"libero:{libero_dir}"
    gen, scenes = _settled_scenes(name, tiny_config, 26)
    ok = total = 0
    fails: dict[str, int] = {}
    try:
        for st in scenes:
            draws = sample_rho(st.rng, 8, st.admissible)  # type: ignore[attr-defined]
            for a in draws.actions:
                good = st.executor.executable(st.qpos, a) and st.executor.jaws_on_object(st.qpos, a)  # type: ignore[attr-defined]
                ok += int(good)
                total += 1
                if not good:
                    nm = st.model.spec.name  # type: ignore[attr-defined]
                    fails[nm] = fails.get(nm, 0) + 1
    finally:
        gen.close()
    print(f"{corpus}: {ok}/{total} rho draws executable with both jaws on the object; misses {fails}")
    assert ok / total >= 0.95, (ok, total, fails)


def test_admissible_families_and_bounds(tiny_config: SimConfig) -> None:
    """A 60 x 40 x 80 mm upright box: both horizontal axes fit the 80 mm opening, each with the top
    family and both side families; every tau maps inside the box's bounds."""
    grip = load_gripper_geometry(resolve_gripper_path(tiny_config))
    p = tiny_config.proposal
    adm = Admissible(np.array([0.0, 0.0, 0.04]), np.eye(3), np.array([0.03, 0.02, 0.04]), grip, p)
    names = sorted(f.name for f in adm.families)
    assert names == ["side+/0", "side+/1", "side-/0", "side-/1", "top/0", "top/1"], names
    rng = np.random.default_rng(0)
    for fam in adm.families:
        for tau in rng.random((200, 6)):
            a = adm.action(fam, tau)
            assert 2 * 0.02 + p.clearance_min_m - 1e-9 <= a[6] <= grip.max_opening_m + 1e-9
            if fam.axis == 0:
                assert a[6] >= 2 * 0.03 + p.clearance_min_m - 1e-9
            assert p.height_margin_m - 1e-9 <= a[2] <= 0.08 - p.height_margin_m + 1e-9
            assert np.linalg.norm(a[3:6]) <= math.pi + 1e-9
    # a box too wide for the opening across both horizontal axes admits nothing
    wide = Admissible(np.array([0.0, 0.0, 0.02]), np.eye(3), np.array([0.05, 0.045, 0.02]), grip, p)
    assert wide.families == []


def test_weights_closed_form(tiny_config: SimConfig) -> None:
    """f integrates to 1 on [0, 1]^6, E_nu[w] = 1, w <= 1 / lambda, and nu's tau follow f."""
    p = tiny_config.proposal
    rng = np.random.default_rng(1)
    u = rng.random((200_000, 6))
    assert float(focus_density(u, p).mean()) == pytest.approx(1.0, abs=0.01)
    grip = load_gripper_geometry(resolve_gripper_path(tiny_config))
    adm = Admissible(np.array([0.0, 0.0, 0.04]), np.eye(3), np.array([0.03, 0.02, 0.04]), grip, p)
    d = sample_nu(np.random.default_rng(2), 4000, adm)
    assert float(d.weight.mean()) == pytest.approx(1.0, abs=0.03)
    assert float(d.weight.max()) <= 1 / p.rho_mix + 1e-12
    np.testing.assert_allclose(d.weight, weights_from_tau(d.tau, p))
    # the focused coordinates are pushed to the edges: E|2 tau - 1| = 0.5 under rho, more under nu
    edge = np.abs(2 * d.tau[:, 0] - 1)
    assert float(edge.mean()) > 0.55
    # self-normalised weights recover rho's mean of the edge statistic (0.5)
    assert float((d.weight * edge).sum() / d.weight.sum()) == pytest.approx(0.5, abs=0.02)


def test_rho_weighted_equals_rho(tiny_config: SimConfig) -> None:
    # Algorithm 1: w = d rho / d nu. Over 26 settled scenes (2 per procedural object), 2,080 nu
    # draws and 2,080 rho draws on the same scenes: the per-scene self-normalised w-weighted mean of
    # the analytic tier's outcomes (success, and margin above the rho draws' median) equals the
    # rho mean within 3 standard errors.
    from outcome_bottleneck import wrench

    gen, scenes = _settled_scenes("procedural", tiny_config, 26)
    per = 80
    rows_nu, rows_rho = [], []
    try:
        for st in scenes:
            x = st.state[None]  # type: ignore[attr-defined]
            dn = sample_nu(st.rng, per, st.admissible)  # type: ignore[attr-defined]
            dr = sample_rho(st.rng, per, st.admissible)  # type: ignore[attr-defined]
            en = wrench.evaluate(x, dn.actions[None], gen.wrench_gripper)
            er = wrench.evaluate(x, dr.actions[None], gen.wrench_gripper)
            rows_nu.append((np.asarray(en["margin"][0]), np.asarray(en["success"][0]), dn.weight))
            rows_rho.append((np.asarray(er["margin"][0]), np.asarray(er["success"][0])))
    finally:
        gen.close()
    thr = float(np.median(np.concatenate([r[0] for r in rows_rho])))
    for which in ("margin", "success"):

        def label(m: np.ndarray, s: np.ndarray, which: str = which) -> np.ndarray:
            return (m > thr).astype(float) if which == "margin" else s.astype(float)

        rho_scene = np.array([label(m, s).mean() for m, s in rows_rho])
        nu_scene = np.array([(w * label(m, s)).sum() / w.sum() for m, s, w in rows_nu])
        diff = nu_scene - rho_scene
        se = float(diff.std(ddof=1) / math.sqrt(len(diff)))
        print(f"{which}: rho {rho_scene.mean():.4f}, w-weighted nu {nu_scene.mean():.4f}, SE {se:.4f}")
        assert abs(float(diff.mean())) <= 3 * max(se, 1e-3), (which, diff.mean(), se)


def test_old_corpus_version_refused(tmp_path: Path) -> None:
    """A corpus written before the corpus issue (no ``corpus_version``, or 1) is refused by both
    readers with the version named, not read with the wrong meaning."""
    import json

    from obdata.dataset import CORPUS_VERSION, DatasetError, load_manifest
    from obtrain.data import DatasetError as TrainDatasetError
    from obtrain.data import load_dataset

    assert CORPUS_VERSION == 3
    for manifest, old in (
        ({"simulator": {"mujoco": "4.0.1"}, "folds": {}}, 1),
        ({"simulator": {}, "corpus_version": 1}, 1),
        ({"simulator": {}, "corpus_version": 2}, 2),
    ):
        (tmp_path / "manifest.json").write_text(json.dumps(manifest))
        with pytest.raises(DatasetError, match=f"corpus_version {old}"):
            load_manifest(tmp_path)
        with pytest.raises(TrainDatasetError, match=f"corpus_version {old}"):
            load_dataset(tmp_path)
