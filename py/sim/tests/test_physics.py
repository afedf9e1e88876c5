"""Physics of the simulation tier: grasps on a light procedural box.

Thresholds: the centred grasp must lift the box by >= 0.05 m (the success
height) and slip < 1 cm; the grasp beside the box must not lift it at all
(< 5 mm). The statistical test compares 24 jittered grasps under the prior's
centre (mu_f = 0.8, m = 0.25 kg) with 24 under low friction and high mass
(mu_f = 0.15, m = 2.0 kg): one-sided Fisher exact test p < 0.05 and at least
8 fewer successes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import fisher_exact

from obsim.config import SimConfig, load_gripper_geometry, resolve_gripper_path
from obsim.objects import procedural_corpus, quat_to_matrix
from obsim.physics import Physics
from obsim.rollout import GraspExecutor
from obsim.scene import SceneModel


@pytest.fixture(scope="module")
def box_scene(tiny_config: SimConfig) -> tuple[SceneModel, GraspExecutor]:
    spec = procedural_corpus()[0]  # tea_box, half-extents 35 x 22 x 45 mm
    assert spec.single_box
    sm = SceneModel(spec, tiny_config, load_gripper_geometry(resolve_gripper_path(tiny_config)))
    return sm, GraspExecutor(sm)


def _settle(sm: SceneModel, phys: Physics, seed: int) -> np.ndarray:
    sm.set_physics(phys)
    qpos, _, _ = sm.drop_and_settle(np.random.default_rng(seed))
    return qpos


def _short_side_grasp(qpos: np.ndarray, dx: float = 0.0, dy: float = 0.0, yaw_err: float = 0.0) -> np.ndarray:
    """Top-down grasp closing across the box's short horizontal axis (object y), pads at mid-height."""
    r = quat_to_matrix(qpos[3:7])
    ax = r[:, 1]
    yaw = math.atan2(ax[1], ax[0]) + yaw_err
    rot = Rotation.from_euler("z", yaw) * Rotation.from_rotvec([math.pi, 0.0, 0.0])
    centre = qpos[:3] + np.array([dx, dy, 0.0])
    return np.concatenate([centre, rot.as_rotvec(), [0.07]])


def test_centred_short_side_grasp_succeeds(box_scene: tuple[SceneModel, GraspExecutor]) -> None:
    sm, ex = box_scene
    qpos = _settle(sm, Physics(0.8, 0.15, (0.0, 0.0, 0.0)), seed=1)
    res = ex.rollout(qpos, _short_side_grasp(qpos))
    assert res.executable
    assert res.success
    assert res.lift_m >= 0.05
    assert res.slip_m < 0.01


def test_grasp_beside_object_fails(box_scene: tuple[SceneModel, GraspExecutor]) -> None:
    sm, ex = box_scene
    qpos = _settle(sm, Physics(0.8, 0.15, (0.0, 0.0, 0.0)), seed=1)
    beside = _short_side_grasp(qpos, dx=0.12)
    res = ex.rollout(qpos, beside)
    assert res.executable
    assert not res.success
    assert abs(res.lift_m) < 0.005


def test_narrow_opening_is_not_executable(box_scene: tuple[SceneModel, GraspExecutor]) -> None:
    sm, ex = box_scene
    qpos = _settle(sm, Physics(0.8, 0.15, (0.0, 0.0, 0.0)), seed=1)
    a = _short_side_grasp(qpos)
    a[6] = 0.03  # narrower than the 44 mm box: the pads start inside it
    assert not ex.executable(qpos, a)
    below = _short_side_grasp(qpos)
    below[2] = 0.0  # pad centre on the table: the pads penetrate it
    assert not ex.executable(qpos, below)


def _success_count(sm: SceneModel, ex: GraspExecutor, phys: Physics, n: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    wins = 0
    for i in range(n):
        qpos = _settle(sm, phys, seed=100 + i)
        a = _short_side_grasp(
            qpos, dx=rng.uniform(-0.02, 0.02), dy=rng.uniform(-0.008, 0.008), yaw_err=rng.uniform(-0.3, 0.3)
        )
        a[2] = qpos[2] + rng.uniform(-0.01, 0.02)
        wins += ex.rollout(qpos, a).success
    return wins


def test_low_friction_and_high_mass_lower_success(box_scene: tuple[SceneModel, GraspExecutor]) -> None:
    sm, ex = box_scene
    n = 24
    easy = _success_count(sm, ex, Physics(0.8, 0.25, (0.0, 0.0, 0.0)), n, seed=5)
    hard = _success_count(sm, ex, Physics(0.15, 2.0, (0.0, 0.0, 0.0)), n, seed=5)
    _, p = fisher_exact([[easy, n - easy], [hard, n - hard]], alternative="greater")
    assert easy - hard >= 8, (easy, hard)
    assert p < 0.05, (easy, hard, p)


def test_friction_median_follows_the_material(tiny_config: SimConfig) -> None:
    """The friction prior is centred on the object's contact material (docs/sim.md, "Hidden physics";
    a deliberate deviation from the paper's single median, "Corpus, Architecture, and Training"):
    over 2,000 draws the median of mu_f lies within 3 % of the configured material median, and the
    spread stays the paper's log-sd."""
    from obsim.objects import MATERIALS
    from obsim.physics import sample_physics

    corpus = procedural_corpus()
    assert {s.material for s in corpus} == set(MATERIALS)
    table = tiny_config.scene.material_friction
    assert len(set(table.values())) > 1  # the demo/test configs use distinct medians
    for material in MATERIALS:
        spec = next(s for s in corpus if s.material == material)
        rng = np.random.default_rng(7)
        mu = np.array([sample_physics(tiny_config, spec, rng).friction for _ in range(2000)])
        assert abs(float(np.median(mu)) / table[material] - 1.0) < 0.03, material
        assert abs(float(np.log(mu).std()) - tiny_config.scene.log_friction_std) < 0.02, material
