"""Probe assimilation (Eq. tta): the Rust reverse-mode gradient against torch autograd.

The Rust crate writes the head's gradient with respect to z out by hand;
here torch differentiates the same objective (same head weights, same noise)
and the two must agree within 1e-4.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

import outcome_bottleneck as ob
from obtrain.distributions import log_lik

from .test_head_golden import VECTORS, torch_head


def torch_objective(
    model: torch.nn.Module,
    prior: tuple[np.ndarray, np.ndarray],
    q: tuple[np.ndarray, np.ndarray],
    eps: np.ndarray,
    action: np.ndarray,
    outcome: tuple[bool, float, float],
    lam: float,
) -> tuple[float, np.ndarray, np.ndarray]:
    mu0 = torch.tensor(prior[0], dtype=torch.float64)
    lv0 = torch.tensor(prior[1], dtype=torch.float64)
    mu = torch.tensor(q[0], dtype=torch.float64, requires_grad=True)
    lv = torch.tensor(q[1], dtype=torch.float64, requires_grad=True)
    z = mu + torch.exp(0.5 * lv) * torch.tensor(eps, dtype=torch.float64)
    m = eps.shape[0]
    a = torch.tensor(action, dtype=torch.float64).expand(m, 7)
    out = model.double()(z, a)
    success, margin, slip = outcome
    ll = log_lik(
        out,
        torch.full((m,), success),
        torch.full((m,), margin, dtype=torch.float64),
        torch.full((m,), slip, dtype=torch.float64),
    ).sum(-1)
    kl = 0.5 * (torch.exp(lv - lv0) + (mu - mu0) ** 2 / torch.exp(lv0) - 1.0 - (lv - lv0)).sum()
    loss = -ll.mean() + lam * kl
    loss.backward()
    assert mu.grad is not None and lv.grad is not None
    return float(loss.detach()), mu.grad.numpy(), lv.grad.numpy()


@pytest.mark.parametrize("case", ["d16-default", "d32-layers", "d64-default", "d32-rot6d"])
@pytest.mark.parametrize("outcome", [(True, 0.02, 0.0), (False, -0.01, 0.004)])
def test_rust_gradient_matches_torch_autograd(case: str, outcome: tuple[bool, float, float]) -> None:
    bundle: Path = VECTORS / case
    head = ob.Head.load(bundle)
    model = torch_head(bundle)
    d = head.latent_dim
    rng = np.random.default_rng(zlib.crc32(case.encode()))
    prior = (
        (rng.standard_normal(d) * 0.5).astype(np.float32),
        (rng.standard_normal(d) * 0.3 - 0.5).astype(np.float32),
    )
    q = (
        (prior[0] + rng.standard_normal(d) * 0.1).astype(np.float32),
        (prior[1] + rng.standard_normal(d) * 0.1).astype(np.float32),
    )
    eps = rng.standard_normal((12, d)).astype(np.float32)
    action = (rng.standard_normal(7) * 0.2).astype(np.float32)
    if case == "d32-rot6d":
        # A top-down grasp (rotation angle near pi, at the axis-angle branch cut): the rot6d
        # features change only the action MLP's input, the reverse pass in z is the same.
        action[3:6] = (np.pi - 1e-3) * np.array([np.cos(0.35), np.sin(0.35), 0.0], np.float32)
    loss, g_mu, g_lv = head.probe_gradient(prior[0], prior[1], q[0], q[1], eps, action, *outcome)
    ref_loss, ref_mu, ref_lv = torch_objective(model, prior, q, eps, action, outcome, 1.0)
    assert loss == pytest.approx(ref_loss, abs=1e-4)
    np.testing.assert_allclose(g_mu, ref_mu, rtol=0, atol=1e-4)
    np.testing.assert_allclose(g_lv, ref_lv, rtol=0, atol=1e-4)
    assert np.abs(g_lv).max() > 1e-3  # the variance gradient is not trivially zero


def test_assimilation_is_reproducible_and_bounded() -> None:
    head = ob.Head.load(VECTORS / "d16-default")
    mu = np.zeros(16, np.float32)
    logvar = np.full(16, -0.5, np.float32)
    action = np.zeros(7, np.float32)
    a = head.assimilate_probe(
        mu, logvar, action, True, 0.01, 0.0, steps=8, trust_radius=0.1, seed=3, stream=9
    )
    b = head.assimilate_probe(
        mu, logvar, action, True, 0.01, 0.0, steps=8, trust_radius=0.1, seed=3, stream=9
    )
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert len(a[2]) == 8
    assert np.linalg.norm(a[0] - mu) <= 0.1 + 1e-6
    with pytest.raises(ob.InvalidArgumentError, match="steps"):
        head.assimilate_probe(mu, logvar, action, True, 0.0, 0.0, steps=0)
    with pytest.raises(ob.InvalidArgumentError, match="outcome"):
        head.assimilate_probe(mu, logvar, action, True, 0.0, -1.0)
