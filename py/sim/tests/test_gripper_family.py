"""A corpus over a family of parallel-jaw grippers (issue 19, simulation side).

The ``[gripper_family]`` table (parsing and refusals naming the key), the members (deterministic
from the family seed, member 0 the gripper file), a configuration without the table (its hash and
a scene's arrays as before the family existed), the acceptance test of the issue (the analytic
tier and the simulator use the same gripper for every scene: changing g moves both), and a few
scenes through ``generate`` and ``report`` (shard keys, manifest, member files, per-gripper rows).
"""

from __future__ import annotations

import dataclasses
import io
import math
from pathlib import Path

import numpy as np
import pytest

from obdata.dataset import load_dataset, load_fold, load_manifest
from obsim.config import (
    DEFAULT_PAD_FRICTION,
    GRIPPER_DESCRIPTOR,
    ConfigError,
    GripperGeometry,
    SimConfig,
    load_config,
    load_gripper_geometry,
    repository_root,
)
from obsim.family import family_members, member_toml, scene_member
from obsim.generate import FAMILY_KEYS, SCENE_KEYS, SceneGenerator, generate, scene_keys
from obsim.gripper import PAD_GEOMS
from obsim.proposal import sample_nu
from obsim.scene import STATE_LOG_FRICTION, SceneModel, analytic_state
from outcome_bottleneck import wrench

ROOT = repository_root()
FAMILY = ROOT / "configs" / "sim" / "gripper-family.toml"
TABLE = FAMILY.read_text()[FAMILY.read_text().index("[gripper_family]") :]


def _variant(tmp_path: Path, old: str, new: str, name: str = "v.toml") -> Path:
    text = FAMILY.read_text()
    assert old in text, old
    p = tmp_path / name
    p.write_text(text.replace(old, new))
    return p


@pytest.fixture(scope="module")
def family_config() -> SimConfig:
    return load_config(FAMILY)


# -- the table ----------------------------------------------------------------


def test_family_config_parses(family_config: SimConfig) -> None:
    fam = family_config.gripper_family
    assert fam is not None and fam.members == 5 and fam.sampling == "cycle"
    assert tuple(fam.ranges) == GRIPPER_DESCRIPTOR
    assert fam.ranges["max_grip_force_n"] == (8.0, 40.0)
    # each gripper gets 600 / 50 / 100 / 100 scenes
    assert family_config.dataset.folds == {"train": 3000, "val": 250, "cal": 500, "test": 500}
    assert family_config.camera.width <= 96 and family_config.proposal.candidates == 8
    d = family_config.to_dict()
    assert d["gripper_family"]["ranges"]["pad_friction"] == [0.1, 1.0]
    bare = dataclasses.replace(family_config, gripper_family=None)
    assert "gripper_family" not in bare.to_dict() and bare.hash() != family_config.hash()


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (
            "max_opening_m = [0.08, 0.12]",
            "max_opening_m = [0.09, 0.12]",
            r"gripper_family\.max_opening_m.*member 0",
        ),
        ("pad_friction = [0.1, 1.0]", "pad_friction = [0.2, 1.0]", r"gripper_family\.pad_friction.*0\.1"),
        ("members = 5", "members = 5\ncolour = 1", r"unknown key 'gripper_family\.colour'"),
        ("members = 5", "members = 1", r"gripper_family\.members"),
        ("members = 5", "members = 2.5", r"gripper_family\.members"),
        ('sampling = "cycle"', 'sampling = "random"', r"gripper_family\.sampling"),
        ("pad_width_m = [0.012, 0.03]\n", "", r"missing key 'gripper_family\.pad_width_m'"),
        ("pad_width_m = [0.012, 0.03]", "pad_width_m = [0.012]", r"gripper_family\.pad_width_m"),
        ("pad_width_m = [0.012, 0.03]", "pad_width_m = [0.03, 0.012]", r"gripper_family\.pad_width_m"),
        ("pad_width_m = [0.012, 0.03]", 'pad_width_m = [0.012, "x"]', r"gripper_family\.pad_width_m\[1\]"),
        ("finger_depth_m = [0.03, 0.06]", "finger_depth_m = [0.01, 0.06]", r"gripper_family\.finger_depth_m"),
    ],
)
def test_bad_family_refused_naming_the_key(tmp_path: Path, old: str, new: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_config(_variant(tmp_path, old, new))


def test_members_deterministic_from_the_seed(family_config: SimConfig, tmp_path: Path) -> None:
    fam = family_config.gripper_family
    assert fam is not None
    a, b = family_members(family_config), family_members(family_config)
    assert a == b and len(a) == 5
    base = load_gripper_geometry(ROOT / "configs" / "gripper.toml")
    assert a[0] == base and base.pad_friction == DEFAULT_PAD_FRICTION
    np.testing.assert_array_equal(base.descriptor(), [0.08, 0.022, 0.018, 0.045, 20.0, 0.1])
    for g in a:
        assert GripperGeometry.from_descriptor(g.descriptor(), base) == g
        for name, v in zip(GRIPPER_DESCRIPTOR, g.descriptor(), strict=True):
            lo, hi = fam.ranges[name]
            assert lo <= v <= hi, (name, v)
    assert len({tuple(g.descriptor()) for g in a}) == 5
    other = load_config(_variant(tmp_path, "seed = 34", "seed = 35"))
    c = family_members(other)
    assert c[0] == a[0] and all(x != y for x, y in zip(a[1:], c[1:], strict=True))
    # the member file is the wrench crate's format and reads back to the member
    for k, g in enumerate(a):
        p = tmp_path / f"m{k}.toml"
        p.write_text(member_toml(family_config, k, g))
        assert load_gripper_geometry(p, pad_friction=g.pad_friction) == g
        d = wrench.Gripper.load(str(p)).to_dict()
        assert d["max_opening_m"] == g.max_opening_m and d["max_grip_force_n"] == g.max_grip_force_n


def test_scene_member_sampling(family_config: SimConfig, tmp_path: Path) -> None:
    assert [scene_member(family_config, 0, i, i) for i in range(7)] == [0, 1, 2, 3, 4, 0, 1]
    assert scene_member(family_config, 1, 0, 600) == 0  # the global index counts over the folds
    uni = load_config(_variant(tmp_path, 'sampling = "cycle"', 'sampling = "uniform"'))
    draws = [scene_member(uni, 0, i, i) for i in range(200)]
    assert draws == [scene_member(uni, 0, i, i) for i in range(200)]
    assert set(draws) == set(range(5)) and draws != [i % 5 for i in range(200)]
    tiny = load_config(ROOT / "configs" / "sim" / "tiny.toml")
    assert scene_member(tiny, 0, 3, 3) == 0


# -- a configuration without the table draws what it drew ---------------------

# configs/sim/tiny.toml, scene 1 of the train fold, generated before the family existed.
TINY_HASH = "de7e777968c93b2dabf2db85ecbd38cc9b5e3e32011a2d25e5d7b3e8063c0e0c"
GOLDEN_STATE = [-0.012790492735803127, -0.014805677346885204, 0.014967703260481358, 2.512367010116577,
                1.1183403730392456, 2.512178897857666, -4.199705123901367, -4.017383575439453,
                -3.10109281539917, -0.5255767703056335, -2.3291332721710205, 0.003836885327473283,
                -0.0077898744493722916, 0.009139243513345718]  # fmt: skip
GOLDEN_WIDTHS = [0.05919650197029114, 0.060047004371881485, 0.05045172944664955, 0.06259046494960785]
GOLDEN_MARGIN = [0.21804934740066528, 0.21631628274917603, 0.2130773365497589, 0.08730248361825943]
GOLDEN_WEIGHT = [0.36074861884117126, 1.6598212718963623, 1.038118839263916, 0.8454689979553223]
GOLDEN_SLIP = [0.012965118512511253, 0.004927795380353928, 0.019716352224349976, 0.014782889746129513]


def test_without_the_table_nothing_changes(tiny_config: SimConfig) -> None:
    assert tiny_config.gripper_family is None and "gripper_family" not in tiny_config.to_dict()
    assert tiny_config.hash() == TINY_HASH
    assert scene_keys(tiny_config) == SCENE_KEYS
    gen = SceneGenerator("procedural", tiny_config)
    try:
        s = gen.scene(0, 1, 1)
    finally:
        gen.close()
    assert not set(FAMILY_KEYS) & set(s)
    assert int(s["object_id"]) == 1 and int(s["settle_steps"]) == 122 and int(s["settle_redraws"]) == 0
    np.testing.assert_allclose(s["state"], GOLDEN_STATE, rtol=0, atol=1e-5)
    np.testing.assert_allclose(s["actions"][:, 6], GOLDEN_WIDTHS, rtol=0, atol=1e-6)
    np.testing.assert_allclose(s["weight"], GOLDEN_WEIGHT, rtol=1e-6)
    np.testing.assert_allclose(s["margin"], GOLDEN_MARGIN, rtol=0, atol=1e-4)
    np.testing.assert_allclose(s["slip"], GOLDEN_SLIP, rtol=0, atol=1e-3)
    assert s["success"].tolist() == [1, 1, 1, 1] and s["analytic_success"].tolist() == [1, 1, 1, 1]


def test_the_family_adds_no_draw_to_the_scene_stream(family_config: SimConfig) -> None:
    """Cycle sampling: scene (f, i) drops the same object with the same physics with and without
    the table (the member comes from the global index, not from the scene's stream)."""
    bare = dataclasses.replace(family_config, gripper_family=None)
    ga, gb = SceneGenerator("procedural", family_config), SceneGenerator("procedural", bare)
    try:
        for i in (1, 2):
            a, b = ga.settle(0, i, i), gb.settle(0, i, i)
            assert a.member == i and b.member == 0 and a.object_id == b.object_id
            assert a.physics == b.physics
            np.testing.assert_allclose(a.qpos, b.qpos, atol=1e-9)
    finally:
        ga.close()
        gb.close()


def test_a_bounded_model_cache_changes_no_value(family_config: SimConfig) -> None:
    """The generator keeps at most MODEL_CACHE compiled (object, member) models (a 200-member
    family kept them all and grew a worker past 11 GB); rebuilding an evicted one changes no
    byte of a scene."""
    big = SceneGenerator("procedural", family_config)
    small = SceneGenerator("procedural", family_config, model_cache=1)
    try:
        order = [(1, 1), (2, 2), (1, 1)]  # the third needs the model evicted by the second
        for i, g in order:
            a, b = big.scene(0, i, g), small.scene(0, i, g)
            assert len(small._models) == 1
            assert set(a) == set(b)
            for key in a:
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        assert len(big._models) == 2
    finally:
        big.close()
        small.close()


# -- acceptance: the analytic tier and the simulator use the same gripper -------


def _pad_contacts(sm: SceneModel) -> list[float]:
    """The sliding friction of every pad-object contact in the model's data."""
    m, d = sm.model, sm.data
    pads = {m.geom(n).id for n in PAD_GEOMS}
    obj = {int(g) for g in sm.object_geoms}
    out = []
    for i in range(d.ncon):
        c = d.contact[i]
        if (c.geom1 in pads and c.geom2 in obj) or (c.geom2 in pads and c.geom1 in obj):
            out.append(float(c.friction[0]))
    return out


def test_analytic_tier_and_simulator_use_the_same_gripper(family_config: SimConfig) -> None:
    """Scene 1 of the train fold with member 1 (8.4 N, pad friction 0.136) and member 2 (39.8 N,
    0.774): same object, physics and drop; the MuJoCo hand (pads, actuators, contact friction) and
    the analytic tier (margin, success) both move with g, and each scene's analytic gripper is the
    file its MJCF was built from."""
    gen = SceneGenerator("procedural", family_config)
    try:
        m1, m2 = gen.members[1], gen.members[2]
        assert m2.max_grip_force_n > 3 * m1.max_grip_force_n and m2.pad_friction > 0.7 > m1.pad_friction
        # the real path: scene 1 with global index 1 (member 1) and 27 (object 27 mod 13 = 1,
        # member 27 mod 5 = 2)
        s1, s2 = gen.scene(0, 1, 1), gen.scene(0, 1, 27)
        assert int(s1["object_id"]) == int(s2["object_id"]) == 1
        assert (int(s1["gripper_id"]), int(s2["gripper_id"])) == (1, 2)
        np.testing.assert_array_equal(s1["gripper"], m1.descriptor().astype(np.float32))
        np.testing.assert_array_equal(s2["gripper"], m2.descriptor().astype(np.float32))
        np.testing.assert_array_equal(s1["state"], s2["state"])  # the same object at rest

        st1 = gen.settle_stream(np.random.SeedSequence([5, 0, 1]), 1, member=1)
        st2 = gen.settle_stream(np.random.SeedSequence([5, 0, 1]), 1, member=2)
        assert st1.physics == st2.physics
        # each member's model is built from its file, and the analytic gripper is that file
        for k, st in ((1, st1), (2, st2)):
            g = gen.members[k]
            path = gen.member_paths[k]
            assert st.model.grip == g == load_gripper_geometry(path, pad_friction=g.pad_friction)
            assert gen.wrench_grippers[k].to_dict() == wrench.Gripper.load(str(path)).to_dict()
            m = st.model.model
            pad = m.geom(PAD_GEOMS[0]).id
            np.testing.assert_allclose(
                m.geom_size[pad],
                [g.finger_thickness_m / 2, g.pad_half_width_m, g.pad_half_height_m],
                rtol=1e-6,
            )
            assert m.geom_friction[pad, 0] == pytest.approx(g.pad_friction, rel=1e-6)
            assert int(m.geom_priority[pad]) == 1
            act = m.actuator("finger_neg").id
            np.testing.assert_allclose(
                m.actuator_forcerange[act], [-g.max_grip_force_n / 2, g.max_grip_force_n / 2]
            )
            jnt = m.joint("finger_neg").id
            assert m.jnt_range[jnt, 1] == pytest.approx(g.max_opening_m / 2, rel=1e-6)
            w = wrench.Gripper.load(str(path)).to_dict()
            assert w["max_grip_force_n"] == pytest.approx(m.actuator_forcerange[act, 1] * 2, rel=1e-6)
            assert w["pad_half_width_m"] == pytest.approx(m.geom_size[pad, 1], rel=1e-6)
        # the same actions, both tiers, both members
        actions = sample_nu(np.random.default_rng(3), 6, st1.admissible).actions
        actions = actions[actions[:, 6] <= min(m1.max_opening_m, m2.max_opening_m)]
        assert len(actions) >= 3
        mu = math.exp(st1.state[STATE_LOG_FRICTION])
        x1, x2 = analytic_state(st1.state, m1, family_config), analytic_state(st2.state, m2, family_config)
        assert x1[STATE_LOG_FRICTION] == pytest.approx(math.log(max(mu, m1.pad_friction)))
        assert x2[STATE_LOG_FRICTION] == pytest.approx(math.log(max(mu, m2.pad_friction)))
        e1 = wrench.evaluate(x1[None], actions[None], gen.wrench_grippers[1])
        e2 = wrench.evaluate(x2[None], actions[None], gen.wrench_grippers[2])
        hit = (np.asarray(e1["miss"][0]) == 0) & (np.asarray(e2["miss"][0]) == 0)
        assert hit.any()
        assert not np.allclose(np.asarray(e1["margin"][0])[hit], np.asarray(e2["margin"][0])[hit])
        r1 = [st1.executor.rollout(st1.qpos, a) for a in actions]
        r2 = [st2.executor.rollout(st2.qpos, a) for a in actions]
        sim1 = [(r.success, round(r.lift_m, 4), round(r.slip_m, 4)) for r in r1]
        sim2 = [(r.success, round(r.lift_m, 4), round(r.slip_m, 4)) for r in r2]
        assert sim1 != sim2
        # 39.8 N and pad friction 0.774 hold more than 8.4 N and 0.136, in both tiers
        assert sum(r.success for r in r2) > sum(r.success for r in r1)
        assert float(np.mean(np.asarray(e2["margin"][0])[hit])) > float(
            np.mean(np.asarray(e1["margin"][0])[hit])
        )
        # the contact's friction in MuJoCo is max(object mu, pad friction), what the analytic tier got
        for k, st in ((1, st1), (2, st2)):
            executable = [a for a in actions if st.executor.executable(st.qpos, a)]
            assert executable
            ok, _, _ = st.executor.close_jaws(st.qpos, executable[0])
            fr = _pad_contacts(st.model)
            assert ok and fr, "the pads touch the object"
            x = analytic_state(st.state, gen.members[k], family_config)
            np.testing.assert_allclose(fr, math.exp(x[STATE_LOG_FRICTION]), rtol=1e-5)
    finally:
        gen.close()


def test_generate_and_report_a_few_family_scenes(tmp_path: Path) -> None:
    cfg_path = _variant(
        tmp_path,
        "folds = { train = 3000, val = 250, cal = 500, test = 500 }\nshard_size = 20",
        "folds = { train = 3, val = 2, cal = 0, test = 0 }\nshard_size = 2",
    )
    cfg = load_config(cfg_path)
    cfg = dataclasses.replace(cfg, proposal=dataclasses.replace(cfg.proposal, candidates=3))
    out = tmp_path / "ds"
    summary = generate("procedural", cfg, out, progress=False)
    assert summary["complete"]
    man = load_manifest(out, verify=True)
    fam = man["gripper_family"]
    assert fam["names"] == list(GRIPPER_DESCRIPTOR) and fam["sampling"] == "cycle"
    assert fam["min"][4] == 8.0 and fam["max"][4] == 40.0 and len(fam["members"]) == 5
    assert fam["members"] == [[float(x) for x in g.descriptor()] for g in family_members(cfg)]
    for k, f in enumerate(fam["files"]):
        g = GripperGeometry.from_descriptor(fam["members"][k], family_members(cfg)[0])
        assert load_gripper_geometry(out / f, pad_friction=fam["members"][k][5]) == g
    train = load_fold(out, "train")
    assert train["gripper"].dtype == np.float32 and train["gripper"].shape == (3, 6)
    assert train["gripper_id"].dtype == np.int16 and train["gripper_id"].tolist() == [0, 1, 2]
    val = load_fold(out, "val", ("gripper_id", "object_id"))
    assert val["gripper_id"].tolist() == [3, 4] and val["object_id"].tolist() == [3, 4]
    np.testing.assert_array_equal(train["gripper"], np.asarray(fam["members"], np.float32)[[0, 1, 2]])
    fold = load_dataset(out, ("train",)).folds["train"]
    assert fold.gripper is not None and fold.gripper_id is not None and fold.gripper.shape == (3, 6)

    from obsim.report import report

    buf = io.StringIO()
    result = report(out, out=buf)
    assert "per-gripper base rates" in buf.getvalue()
    rows = result["per_gripper"]
    assert [r["scenes"] for r in rows] == [1, 1, 1, 1, 1]
    assert rows[2]["gripper"] == fam["members"][2]
    assert all(r["candidates"] == 3 for r in rows)
    # a rerun resumes (the member files are what this configuration writes)
    again = generate("procedural", cfg, out, progress=False)
    assert again["scenes_generated"] == 0 and again["complete"]
    (out / "grippers" / "member-3.toml").write_text("# edited\n")
    with pytest.raises(ConfigError, match=r"member-3\.toml"):
        generate("procedural", cfg, out, progress=False)
