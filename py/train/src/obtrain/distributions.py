"""Distribution math of the outcome model (Eqs. headfactor, smean/svar, estimators).

These are the training-side (differentiable) versions; the Rust crate
``outcome-head`` computes the same quantities at decision time, and the tests
check the two against each other.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

HALF_LN_2PI = 0.5 * math.log(2.0 * math.pi)


def log_lik_success(logit: torch.Tensor, success: torch.Tensor) -> torch.Tensor:
    """log Bern(success; sigmoid(logit)), stable for large |logit|."""
    y = success.to(logit.dtype)
    return -(y * F.softplus(-logit) + (1.0 - y) * F.softplus(logit))


def log_lik_margin(mean: torch.Tensor, log_std: torch.Tensor, margin: torch.Tensor) -> torch.Tensor:
    """log N(margin; mean, exp(log_std)^2)."""
    u = (margin - mean) * torch.exp(-log_std)
    return -HALF_LN_2PI - log_std - 0.5 * u * u


def log_lik_slip(
    zero_logit: torch.Tensor, log_mean: torch.Tensor, log_std: torch.Tensor, slip: torch.Tensor
) -> torch.Tensor:
    """Zero-inflated log-normal: P[slip = 0] = sigmoid(zero_logit), slip > 0 log-normal."""
    is_zero = slip <= 0
    safe = torch.where(is_zero, torch.ones_like(slip), slip)
    ls = torch.log(safe)
    u = (ls - log_mean) * torch.exp(-log_std)
    positive = -F.softplus(zero_logit) - ls - HALF_LN_2PI - log_std - 0.5 * u * u
    zero = -F.softplus(-zero_logit)
    return torch.where(is_zero, zero, positive)


def log_lik(
    out: torch.Tensor, success: torch.Tensor, margin: torch.Tensor, slip: torch.Tensor
) -> torch.Tensor:
    """Per-factor log-likelihoods, stacked on a last axis of 3 (success, margin, slip)."""
    return torch.stack(
        [
            log_lik_success(out[..., 0], success),
            log_lik_margin(out[..., 1], out[..., 2], margin),
            log_lik_slip(out[..., 3], out[..., 4], out[..., 5], slip),
        ],
        dim=-1,
    )


def d_marg(log_p: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """Marginal estimator -log (1/K) sum_k p_k from per-sample log p, via logsumexp."""
    k = log_p.shape[dim]
    return -(torch.logsumexp(log_p, dim=dim) - math.log(k))


def d_post(log_p: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """Posterior estimator (1/K) sum_k -log p_k; never below :func:`d_marg` (Jensen)."""
    return -log_p.mean(dim=dim)


def success_moments(logits: torch.Tensor, dim: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Mixture success mean s and variance v over the K samples on ``dim``.

    v uses the maximum-likelihood divisor K (Eq. svar), not K - 1.
    """
    p = torch.sigmoid(logits)
    s = p.mean(dim=dim)
    v = ((p - s.unsqueeze(dim)) ** 2).mean(dim=dim)
    return s, v


def kl_standard_normal(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, diag exp(logvar)) || N(0, I)) summed over the last axis (Eq. klclosed)."""
    return 0.5 * (torch.exp(logvar) + mu * mu - 1.0 - logvar).sum(dim=-1)
