"""E4's simulator-measured outcome-invariant subspace (obtrain.experiments.e4_sim), fast.

A known-answer case of the finite-difference null space (crate ``rank_kernel``), and real
MuJoCo rollouts on one settled scene of ``configs/sim/tiny.toml`` (train scene 0, the tea
box; candidates drawn from the scene's generator as ``obsim generate`` does): a probe that
misses the object does not respond to the pose or the centre of mass, a real grasp responds
to the centre of mass (MuJoCo applies it since the corpus issue: ``simple="false"`` and
``mj_setConst``), and the angles to the analytic kernel lie in [0, 90] degrees.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from obsim.config import load_config
from obsim.generate import SceneGenerator
from obsim.proposal import sample_nu
from obtrain.experiments import e4_sim

REPO = Path(__file__).resolve().parents[3]


def test_measured_null_space_known_answer() -> None:
    # outcome depends on coordinates 0, 3, 9 (and 0 * coordinate 10); coordinates 11-13 never matter
    a = np.array([[1.0, 2.0, 0.5], [0.0, 1.0, -1.0], [3.0, 0.0, 1.0]])

    def outcome(x: np.ndarray) -> np.ndarray:
        return np.asarray(a @ x[[0, 3, 9]] + 0.0 * x[10] ** 2, dtype=np.float64)

    x0 = np.linspace(0.1, 1.4, 14)
    got = e4_sim.measured_null_space(outcome, x0, e4_sim.PERTURBABLE, 1e-3, 1e-6)
    assert got["rank"] == 3
    assert got["kernel"].shape == (14, 8)
    jac = got["jacobian"]
    assert jac.shape == (3, 11)
    np.testing.assert_allclose(jac[:, [0, 3, 6]], a, atol=1e-9)
    # the kernel is spanned by the 8 perturbable coordinates that do not enter
    expected = np.eye(14)[:, [1, 2, 4, 5, 10, 11, 12, 13]]
    angles = e4_sim.subspace_angles_deg(got["kernel"], expected)
    assert angles is not None and len(angles) == 8
    assert max(angles) < 1e-6
    # the extents (6-8) are never perturbed: no kernel vector has weight there
    assert np.abs(got["kernel"][6:9]).max() == 0.0


def test_state_error_ignores_box_relabelling() -> None:
    x = np.zeros(14)
    x[3:6] = [0.1, -0.2, 0.3]
    x[11:14] = [0.01, 0.02, -0.005]
    from scipy.spatial.transform import Rotation

    p = e4_sim.BOX_SYMMETRIES[5]
    r = Rotation.from_rotvec(x[3:6]).as_matrix() @ p
    y = x.copy()
    y[3:6] = Rotation.from_matrix(r).as_rotvec()
    y[11:14] = p.T @ x[11:14]
    assert e4_sim.state_error(y, x) < 1e-12
    y[0] += 2e-3
    assert e4_sim.state_error(y, x) == pytest.approx(2e-3, abs=1e-12)


def test_rollout_null_space_on_a_tiny_scene() -> None:
    cfg = load_config(REPO / "configs" / "sim" / "tiny.toml")
    gen = SceneGenerator("procedural", cfg)
    try:
        # the settled scene is a pure function of the seed (generate's first draws)
        st = gen.settle(0, 0, 0)
        again = gen.settle(0, 0, 0)
        assert st.object_id == 0
        np.testing.assert_array_equal(st.state, again.state)
        np.testing.assert_array_equal(st.qpos, again.qpos)
        cands = sample_nu(st.rng, 16, st.admissible).actions
        lifting = [a for a in cands if st.executor.rollout(st.qpos, a).success]
        assert lifting, "no lifting grasp among 16 nu draws"
        grasp = lifting[0]
        # a top-down grasp 25 cm away from the object (world_from_gripper = Rx(pi))
        miss = np.array([0.25, 0.25, 0.05, np.pi, 0.0, 0.0, 0.05])
        assert st.executor.executable(st.qpos, miss)
        sc = e4_sim.SimIdentConfig(scenes_per_object=1, probes=2, step=1e-3, rel_tol=1e-2)

        only_miss = e4_sim.measure_scene(gen, 0, 0, 0, miss[None], gen.wrench_gripper, sc)
        assert only_miss["base_success"] == [0]
        assert only_miss["rollouts"] == 1 + 2 * 11
        # a probe that misses cannot move the object: its height and slip respond to the pose
        # (t, r), the centre of mass (c), friction and mass only through the resting object's
        # residual creep on the table (below 1e-4 and 1e-3 m per unit)
        jm = only_miss["jacobian"]
        pose_and_com = [0, 1, 2, 3, 4, 5, 8, 9, 10]
        assert np.abs(jm[:, pose_and_com]).max() < 1e-4  # residual creep of the resting object
        assert np.abs(jm).max() < 1e-3
        assert only_miss["measured_rank"] <= 1

        both = e4_sim.measure_scene(gen, 0, 0, 0, np.stack([miss, grasp]), gen.wrench_gripper, sc)
        assert both["measured_rank"] + both["measured_kernel_dim"] == 11
        assert both["analytic_rank"] + both["analytic_kernel_dim"] == 11
        assert both["measured_rank"] <= 3  # the missing probe's rows are (near) zero
        assert both["base_success"][1] == 1  # the grasp lifts the box
        # the centre of mass acts: the body is not compiled as simple, and the lifting grasp's
        # height or slip responds to c (the c columns of its rows are not all zero)
        assert int(st.model.model.body_simple[st.model.object_body]) == 0
        assert np.abs(both["jacobian"][2:, 8:11]).max() > 0.0
        assert both["angles_deg"] is not None
        assert all(0.0 <= a <= 90.0 for a in both["angles_deg"])
        assert both["max_angle_deg"] == max(both["angles_deg"])
        # a box: the realised perturbed states are the intended ones (no fit ambiguity)
        assert both["state_error_max"] < 1e-6
        assert both["unstable_rollouts"] == 0 and only_miss["unstable_rollouts"] == 0
        # the measured kernel lives in the perturbable coordinates and is orthonormal
        k = both["measured_kernel"]
        assert np.abs(k[6:9]).max() == 0.0
        np.testing.assert_allclose(k.T @ k, np.eye(k.shape[1]), atol=1e-9)
    finally:
        gen.close()
