"""Cross-language: the bindings (Rust head) against PyTorch on the golden vectors.

The vectors are written by ``tests/vectors/head/generate.py``; the Rust crate
checks the same files in ``crates/outcome-head/tests/golden.rs``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

import outcome_bottleneck as ob
from obtrain.distributions import success_moments
from obtrain.export import load_head_bundle
from obtrain.head import OutcomeHead

VECTORS = Path(__file__).resolve().parent / "vectors" / "head"
CASES = ["d16-default", "d32-default", "d64-default", "d32-layers", "d32-rot6d"]
#: The cases committed before head.json had ``action_features`` (read as axis_angle).
AXIS_ANGLE_CASES = CASES[:4]
TOL = 1e-5


def torch_head(bundle: Path) -> OutcomeHead:
    return load_head_bundle(bundle)


@pytest.mark.parametrize("case", CASES)
def test_bindings_match_golden_outputs(case: str) -> None:
    bundle = VECTORS / case
    io = load_file(str(bundle / "io.safetensors"))
    head = ob.Head.load(bundle)
    out = head.forward(io["z"], io["actions"])
    assert out.dtype == np.float32
    assert out.shape == io["outputs"].shape
    assert np.abs(out - io["outputs"]).max() <= TOL


@pytest.mark.parametrize("case", CASES)
def test_bindings_match_torch_on_fresh_inputs(case: str) -> None:
    bundle = VECTORS / case
    head = ob.Head.load(bundle)
    model = torch_head(bundle)
    rng = np.random.default_rng(7)
    z = (rng.standard_normal((9, head.latent_dim)) * 2.0).astype(np.float32)
    a = (rng.standard_normal((11, 7)) * 0.3).astype(np.float32)
    with torch.no_grad():
        ref = model.cross(torch.from_numpy(z), torch.from_numpy(a)).numpy()
    assert np.abs(head.forward(z, a) - ref).max() <= TOL


@pytest.mark.parametrize("case", ["d16-default", "d64-default"])
def test_mixture_s_v_match_torch_given_the_same_samples(case: str) -> None:
    bundle = VECTORS / case
    head = ob.Head.load(bundle)
    model = torch_head(bundle)
    d = head.latent_dim
    rng = np.random.default_rng(3)
    mu = rng.standard_normal(d).astype(np.float32) * 0.4
    logvar = (rng.standard_normal(d) * 0.2 - 0.7).astype(np.float32)
    a = (rng.standard_normal((8, 7)) * 0.2).astype(np.float32)
    mix = head.mixture(mu, logvar, a, k=32, seed=11, stream=5)
    assert mix.z.shape == (32, d) and mix.s.shape == (8,) and mix.v.shape == (8,)
    # The samples follow the documented scheme: z = mu + exp(logvar/2) * eps.
    eps = ob.sample_latents(np.zeros(d, np.float32), np.zeros(d, np.float32), 32, 11, 5)
    np.testing.assert_allclose(mix.z, mu + np.exp(0.5 * logvar) * eps, rtol=0, atol=1e-6)
    with torch.no_grad():
        logits = model.cross(torch.from_numpy(mix.z), torch.from_numpy(a))[..., 0]
        s, v = success_moments(logits, dim=0)
    assert np.abs(mix.s - s.numpy()).max() <= TOL
    assert np.abs(mix.v - v.numpy()).max() <= TOL


def _near_cut_actions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Actions whose rotations are top-down grasps at angle pi or just below, both representatives."""
    yaw = rng.uniform(-np.pi / 2, np.pi / 2, n)
    axis = np.stack([np.cos(yaw / 2), np.sin(yaw / 2), rng.standard_normal(n) * 1e-3], axis=1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.pi - np.abs(rng.standard_normal(n)) * 1e-3 * (rng.random(n) < 0.5)
    sign = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    a = rng.standard_normal((n, 7)) * 0.2
    a[:, 3:6] = (sign * angle)[:, None] * axis
    return a.astype(np.float32)


def test_rot6d_bindings_match_torch_at_the_branch_cut() -> None:
    bundle = VECTORS / "d32-rot6d"
    head = ob.Head.load(bundle)
    model = torch_head(bundle)
    assert model.config.action_features == "rot6d" and model.action_mean.shape == (10,)
    rng = np.random.default_rng(5)
    z = (rng.standard_normal((7, head.latent_dim)) * 1.5).astype(np.float32)
    a = np.concatenate([_near_cut_actions(rng, 16), (rng.standard_normal((4, 7)) * 1e-4).astype(np.float32)])
    a[-1, 3:6] = 0.0  # the series branch at angle 0
    with torch.no_grad():
        ref = model.cross(torch.from_numpy(z), torch.from_numpy(a)).numpy()
    assert np.abs(head.forward(z, a) - ref).max() <= TOL


@pytest.mark.parametrize("case", AXIS_ANGLE_CASES)
def test_head_json_without_action_features_is_axis_angle(case: str) -> None:
    spec = json.loads((VECTORS / case / "head.json").read_text())
    assert "action_features" not in spec  # the committed vectors predate the field
    model = torch_head(VECTORS / case)
    assert model.config.action_features == "axis_angle" and model.action_mean.shape == (7,)


def test_unknown_action_chart_is_refused(tmp_path: Path) -> None:
    b = tmp_path / "b"
    shutil.copytree(VECTORS / "d32-rot6d", b)
    spec = json.loads((b / "head.json").read_text())
    spec["action_features"] = "euler"
    (b / "head.json").write_text(json.dumps(spec))
    _rehash(b, "head.json")
    with pytest.raises(ob.InvalidFieldError, match=r"head\.json.*action_features.*euler"):
        ob.Head.load(b)
    with pytest.raises(ValueError, match="action_features"):
        load_head_bundle(b)


def test_float64_is_converted_and_other_dtypes_refused() -> None:
    head = ob.Head.load(VECTORS / "d16-default")
    z = np.zeros((2, 16))
    a = np.zeros((3, 7))
    out64 = head.forward(z, a)
    out32 = head.forward(z.astype(np.float32), a.astype(np.float32))
    np.testing.assert_array_equal(out64, out32)
    with pytest.raises(TypeError, match="z must be a float32"):
        head.forward(np.zeros((2, 16), dtype=np.int64), a)
    with pytest.raises(ob.InputShapeError, match="z"):
        head.forward(np.zeros((2, 15), np.float32), a)
    bad = np.zeros((2, 16), np.float32)
    bad[1, 3] = np.nan
    with pytest.raises(ob.NonFiniteInputError):
        head.forward(bad, a)


def _rehash(bundle: Path, name: str) -> None:
    import hashlib

    manifest = json.loads((bundle / "manifest.json").read_text())
    manifest["files"][name] = hashlib.sha256((bundle / name).read_bytes()).hexdigest()
    (bundle / "manifest.json").write_text(json.dumps(manifest))


def test_bad_bundles_raise_their_own_exception_class(tmp_path: Path) -> None:
    def copy() -> Path:
        dst = tmp_path / f"b{len(list(tmp_path.iterdir()))}"
        shutil.copytree(VECTORS / "d16-default", dst)
        return dst

    b = copy()
    (b / "head.safetensors").write_bytes((b / "head.safetensors").read_bytes()[:100])
    with pytest.raises(ob.HashMismatchError, match=r"head\.safetensors"):
        ob.Head.load(b)
    _rehash(b, "head.safetensors")
    with pytest.raises(ob.SafetensorsError):
        ob.Head.load(b)

    b = copy()
    spec = json.loads((b / "head.json").read_text())
    spec["schema_version"] = 99
    (b / "head.json").write_text(json.dumps(spec))
    _rehash(b, "head.json")
    with pytest.raises(ob.SchemaVersionError, match="99"):
        ob.Head.load(b)

    b = copy()
    spec = json.loads((b / "head.json").read_text())
    spec["latent_dim"] = 17
    (b / "head.json").write_text(json.dumps(spec))
    _rehash(b, "head.json")
    with pytest.raises(ob.ShapeMismatchError, match=r"film\.gamma\.weight"):
        ob.Head.load(b)

    with pytest.raises(ob.BundleIoError):
        ob.Head.load(tmp_path / "absent")
    assert issubclass(ob.ShapeMismatchError, ob.HeadError)
    assert issubclass(ob.HeadError, ValueError)


def test_bindings_match_torch_with_a_gripper_descriptor() -> None:
    # issue 19: the head conditioned on g (tests/vectors/head/d32-gripper), through the bindings
    bundle = VECTORS / "d32-gripper"
    io = load_file(str(bundle / "io.safetensors"))
    head = ob.Head.load(bundle)
    assert head.gripper_names is not None and len(head.gripper_names) == 6 and head.gripper is None
    with pytest.raises(ob.GripperError, match="set_gripper"):
        head.forward(io["z"], io["actions"])
    with_g = head.with_gripper(io["gripper"].tolist())
    assert np.abs(with_g.forward(io["z"], io["actions"]) - io["outputs"]).max() <= TOL
    model = torch_head(bundle)
    g = io["gripper"] + 0.5 * model.gripper_std.numpy()
    z = np.random.default_rng(3).standard_normal((4, 32)).astype(np.float32)
    a = io["actions"][:5]
    with torch.no_grad():
        ref = model.cross(torch.from_numpy(z), torch.from_numpy(a), torch.from_numpy(g)).numpy()
    assert np.abs(head.with_gripper(g.tolist()).forward(z, a) - ref).max() <= TOL
    spec = json.loads((bundle / "head.json").read_text())["gripper"]
    with pytest.raises(ob.GripperOutOfRangeError, match="max_grip_force_n"):
        head.with_gripper([*io["gripper"][:4].tolist(), spec["max"][4] + 1.0, float(io["gripper"][5])])
    with pytest.raises(ob.GripperError, match="no gripper descriptor"):
        ob.Head.load(VECTORS / "d32-rot6d").with_gripper([0.0] * 6)
