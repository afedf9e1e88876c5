"""The PyTorch head, its distribution math, and export, against the Rust crate."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import outcome_bottleneck as ob
from obtrain.cli import main as cli_main
from obtrain.config import FitConfig, HeadConfig, ModelConfig
from obtrain.distributions import (
    d_marg,
    d_post,
    kl_standard_normal,
    log_lik,
    success_moments,
)
from obtrain.export import export_head, fresh_head, load_checkpoint, load_head_bundle
from obtrain.head import OutcomeHead, action_features, rotation_columns


def test_default_parameter_count_is_the_paper_size() -> None:
    n = OutcomeHead().n_parameters()
    assert n == 234_246
    assert 230_000 <= n <= 250_000


def test_cross_equals_pairwise_forward() -> None:
    model = fresh_head(HeadConfig(latent_dim=16), seed=1)
    z = torch.randn(4, 16)
    a = torch.randn(3, 7)
    cross = model.cross(z, a)
    pair = model(z[:, None, :].expand(4, 3, 16), a[None, :, :].expand(4, 3, 7))
    torch.testing.assert_close(cross, pair)


def test_layer_lists_are_recorded_in_head_json(tmp_path: Path) -> None:
    cfg = HeadConfig(latent_dim=8, action_layers=(32, 16), trunk_layers=(24,))
    export_head(fresh_head(cfg, seed=2), tmp_path, "h")
    spec = json.loads((tmp_path / "head.json").read_text())
    assert spec["action_layers"] == [32, 16] and spec["trunk_layers"] == [24]
    assert spec["outputs"][0] == "success_logit" and len(spec["outputs"]) == 6
    head = ob.Head.load(tmp_path)
    assert head.n_parameters == fresh_head(cfg, seed=2).n_parameters()


def test_cli_export_head_prints_parameter_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["export-head", "--seed", "3", "--out", str(tmp_path / "b")]) == 0
    assert "234,246 parameters" in capsys.readouterr().out
    assert ob.Head.load(tmp_path / "b").latent_dim == 64


def test_log_likelihoods_match_rust() -> None:
    rng = np.random.default_rng(0)
    out = rng.standard_normal((50, 6)).astype(np.float32)
    success = rng.random(50) < 0.5
    margin = rng.standard_normal(50).astype(np.float32)
    slip = np.where(rng.random(50) < 0.3, 0.0, rng.random(50) * 0.05).astype(np.float32)
    ref = log_lik(
        torch.from_numpy(out).double(),
        torch.from_numpy(success),
        torch.from_numpy(margin).double(),
        torch.from_numpy(slip).double(),
    ).numpy()
    np.testing.assert_allclose(ob.log_lik(out, success, margin, slip), ref, rtol=1e-9, atol=1e-9)


def test_d_marg_matches_rust_and_logsumexp() -> None:
    lp = torch.tensor([-0.1, -2.0, -7.5, -0.3], dtype=torch.float64)
    expect = -math.log(float(torch.exp(lp).mean()))
    assert float(d_marg(lp)) == pytest.approx(expect, abs=1e-12)
    assert ob.d_marg(lp.tolist()) == pytest.approx(expect, abs=1e-12)
    assert ob.d_post(lp.tolist()) == pytest.approx(float(d_post(lp)), abs=1e-12)


def test_marginal_not_posterior() -> None:
    # Named regression marginal_not_posterior (docs/contracts.md); paper "The Marginal-Likelihood Estimator",
    # Prop. marginal: E[D_post] >= E[D_marg] by Jensen, strictly when the
    # per-sample likelihoods differ; training uses D_marg.
    gen = torch.Generator().manual_seed(0)
    lp = -torch.rand(1000, 8, generator=gen, dtype=torch.float64) * 5.0
    post = d_post(lp, dim=1)
    marg = d_marg(lp, dim=1)
    assert torch.all(post >= marg - 1e-12)
    assert float((post - marg).mean()) > 0.1


def test_kl_closed_form() -> None:
    # Named regression kl_closed_form (docs/contracts.md); paper Eq. klclosed, against torch.distributions.
    gen = torch.Generator().manual_seed(1)
    mu = torch.randn(5, 16, generator=gen, dtype=torch.float64)
    logvar = torch.randn(5, 16, generator=gen, dtype=torch.float64)
    q = torch.distributions.Normal(mu, torch.exp(0.5 * logvar))
    p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    ref = torch.distributions.kl_divergence(q, p).sum(-1)
    torch.testing.assert_close(kl_standard_normal(mu, logvar), ref)


def test_success_moments_use_divisor_k() -> None:
    logits = torch.tensor([[0.0], [0.0], [math.log(3.0)], [math.log(3.0)]])
    s, v = success_moments(logits)
    assert float(s) == pytest.approx(0.625)
    assert float(v) == pytest.approx(0.015625)


def _top_down(yaw: float, pitch: float) -> list[float]:
    """Axis-angle (principal branch) of Rz(yaw) Ry(pitch) Rx(pi), a top-down grasp, in float64.

    The quaternion qz(yaw) qy(pitch) qx(pi) has scalar part sin(pitch/2) sin(yaw/2), so the
    axis of the principal representative flips as the pitch crosses 0.
    """
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    w, v = sy * sp, np.array([cy * cp, sy * cp, -cy * sp])
    if w < 0:
        w, v = -w, -v
    n = float(np.linalg.norm(v))
    return list(2.0 * math.atan2(n, w) * v / n)


def _grasp(r: list[float]) -> list[float]:
    return [0.05, -0.02, 0.11, *r, 0.04]


def test_rotation_chart_continuous() -> None:
    # Named regression rotation_chart_continuous; paper "Spaces, Kernels, and the Generative
    # Model", Eq. action: r_a is the axis-angle vector on a fixed local logarithm branch, and a
    # top-down grasp has rotation angle pi, on the branch cut. Grasps whose rotations differ by at
    # most 1e-4 rad across the cut (pitch +1e-6 vs -1e-6 at a fixed yaw; +pi n vs -pi n, the same
    # rotation; (pi - 5e-5) n vs -(pi - 5e-5) n, 1e-4 rad apart) get rot6d features within 1e-3,
    # while under axis_angle they are about 2 pi apart. Same check in the Rust crate:
    # crates/outcome-head/tests/rotation_chart.rs.
    pairs = [(_grasp(_top_down(yaw, 1e-6)), _grasp(_top_down(yaw, -1e-6))) for yaw in (0.7, -1.3, 1.5)]
    for yaw in (0.3, -1.1):
        n = np.array([math.cos(yaw / 2), math.sin(yaw / 2), 0.0])
        for angle in (math.pi, math.pi - 5e-5):
            pairs.append((_grasp(list(angle * n)), _grasp(list(-angle * n))))
    model = fresh_head(HeadConfig(latent_dim=8, hidden=32, action_features="rot6d"), seed=4)
    z = torch.randn(3, 8, generator=torch.Generator().manual_seed(0))
    for dtype in (torch.float32, torch.float64):
        for pa, pb in pairs:
            a, b = torch.tensor(pa, dtype=dtype), torch.tensor(pb, dtype=dtype)
            fa, fb = action_features(a, "rot6d"), action_features(b, "rot6d")
            assert fa.dtype == dtype and fa.shape == (10,)
            assert float(torch.linalg.vector_norm(fa - fb)) < 1e-3
            raw = action_features(a, "axis_angle") - action_features(b, "axis_angle")
            assert float(torch.linalg.vector_norm(raw)) > 6.0
            assert abs(float(fa[8]) + 1.0) < 1e-6  # gripper z onto world -z
            with torch.no_grad():
                out = model.to(dtype).cross(z.to(dtype), torch.stack([a, b]))
            assert float((out[:, 0] - out[:, 1]).abs().max()) < 1e-3


def test_rot6d_columns_match_the_matrix_exponential() -> None:
    gen = torch.Generator().manual_seed(2)
    r = torch.randn(64, 3, generator=gen, dtype=torch.float64) * 1.5
    r[0] = 0.0
    r[1] = torch.tensor([1e-5, -2e-5, 3e-5], dtype=torch.float64)  # the series branch
    hat = torch.zeros(64, 3, 3, dtype=torch.float64)
    hat[:, 0, 1], hat[:, 0, 2], hat[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
    hat = hat - hat.transpose(1, 2)
    rot = torch.linalg.matrix_exp(hat)
    col1, col3 = rotation_columns(r)
    torch.testing.assert_close(col1, rot[:, :, 0], rtol=0, atol=1e-12)
    torch.testing.assert_close(col3, rot[:, :, 2], rtol=0, atol=1e-12)
    c1, c3 = rotation_columns(r.float())
    assert c1.dtype == torch.float32
    torch.testing.assert_close(c1.double(), rot[:, :, 0], rtol=0, atol=1e-6)
    torch.testing.assert_close(c3.double(), rot[:, :, 2], rtol=0, atol=1e-6)


def test_action_chart_layout_config_and_export(tmp_path: Path) -> None:
    assert ModelConfig().action_features == "rot6d"  # new models
    assert ModelConfig().head_config().action_features == "rot6d"
    assert HeadConfig().action_features == "axis_angle"  # the layout of heads without the field
    with pytest.raises(ValueError, match="action_features"):
        HeadConfig(action_features="euler")
    with pytest.raises(ValueError, match="action_features"):
        ModelConfig(action_features="euler")
    cfg = HeadConfig(latent_dim=8, hidden=16, action_features="rot6d")
    model = fresh_head(cfg, seed=5)
    assert model.action[0].in_features == 10 and model.action_mean.shape == (10,)
    with pytest.raises(ValueError, match="10 values"):
        model.set_action_normalisation(torch.zeros(7), torch.ones(7))
    export_head(model, tmp_path / "b", "h")
    spec = json.loads((tmp_path / "b" / "head.json").read_text())
    assert spec["action_features"] == "rot6d" and len(spec["action_mean"]) == 10
    back = load_head_bundle(tmp_path / "b")
    assert back.config == cfg
    head = ob.Head.load(tmp_path / "b")
    assert head.n_parameters == model.n_parameters()
    a = np.array([_grasp(_top_down(0.4, 0.02)), [0.1, 0.0, 0.2, 0.3, -0.2, 0.1, 0.05]], np.float32)
    z = np.random.default_rng(0).standard_normal((4, 8)).astype(np.float32)
    with torch.no_grad():
        ref = model.cross(torch.from_numpy(z), torch.from_numpy(a)).numpy()
    assert np.abs(head.forward(z, a) - ref).max() <= 1e-5
    # A checkpoint keeps the chart; a head_config without the key is an axis_angle head.
    ckpt = {"head_config": cfg.to_dict(), "head_state": model.state_dict(), "config_hash": "h"}
    torch.save(ckpt, tmp_path / "c.pt")
    assert load_checkpoint(tmp_path / "c.pt")[0].config.action_features == "rot6d"
    old = fresh_head(HeadConfig(latent_dim=8, hidden=16), seed=5)
    legacy = {k: v for k, v in old.config.to_dict().items() if k != "action_features"}
    torch.save({"head_config": legacy, "head_state": old.state_dict()}, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt")[0].config.action_features == "axis_angle"


def test_run_folder_keeps_the_chart_and_normalisation_is_of_the_features(tmp_path: Path) -> None:
    from obtrain.fit import build_model, load_run

    config = FitConfig(
        model=ModelConfig(encoder="mlp", latent_dim=8, features=16, mlp_hidden=(16,), head_hidden=16)
    )
    model = build_model(config, (8,), None)
    assert model.head.config.action_features == "rot6d"
    gen = torch.Generator().manual_seed(3)
    actions = torch.randn(200, 7, generator=gen, dtype=torch.float64)
    actions[:, 3:6] = torch.tensor([_top_down(float(y), 0.0) for y in torch.linspace(-1.5, 1.5, 200)])
    model.head.fit_action_normalisation(actions.float())
    f = action_features(actions, "rot6d")
    torch.testing.assert_close(model.head.action_mean, f.mean(0).float())
    torch.testing.assert_close(
        model.head.action_std, f.std(0, correction=0).clamp(min=1e-3).float(), rtol=1e-5, atol=1e-6
    )
    assert float(model.head.action_std[8]) == pytest.approx(1e-3)  # R e_3 = -e_3 on every top-down grasp
    ckpt = {
        "fit_config": config.to_dict(),
        "config_hash": config.hash(),
        "view_shape": [8],
        "encoder_state": model.encoder.state_dict(),
        "head_state": model.head.state_dict(),
        "head_config": model.head.config.to_dict(),
    }
    torch.save(ckpt, tmp_path / "checkpoint.pt")
    back, back_config, _ = load_run(tmp_path / "checkpoint.pt")
    assert back.head.config.action_features == "rot6d" == back_config.model.action_features
    torch.testing.assert_close(back.head.action_mean, model.head.action_mean)


def test_head_config_has_one_reader() -> None:
    # HeadConfig.from_dict reads what to_dict writes (a checkpoint's head_config, a bundle's head.json)
    # for every field, and refuses a recorded layout it cannot build instead of dropping the field.
    cfg = HeadConfig(latent_dim=12, hidden=24, action_layers=(24, 16), trunk_layers=(8,), action_features="rot6d")
    assert HeadConfig.from_dict(cfg.to_dict()) == cfg
    old = {k: v for k, v in cfg.to_dict().items() if k != "action_features"}
    assert HeadConfig.from_dict(old).action_features == "axis_angle"  # records before the field
    with pytest.raises(ValueError, match="activation"):
        HeadConfig.from_dict({**cfg.to_dict(), "activation": "relu"})
    with pytest.raises(KeyError):
        HeadConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "action_dim"})
