"""The loss of Algorithm 1: sum_j beta_j D_j + w_R R (Eqs. loss, rate, klclosed, estimators).

Per minibatch of B scenes with N_a candidates each:

- z_k = mu + sigma * eps_k, k <= K, so z is (B, K, d); the head runs over the
  full K x N_a cross product of each scene, (B, K, N_a, 6).
- For each outcome coordinate j (success, margin, slip) and each pair (b, i),
  the marginal estimator D^marg = -log (1/K) sum_k p_j(y | z_k, a)
  (Prop. marginal), or the posterior estimator (1/K) sum_k -log p_j (variant).
- D_j is the self-normalised importance-weighted mean over the batch's
  executable pairs: within each scene the weights w = d rho / d nu of its
  executable pairs are normalised to sum to one (Algorithm 1's per-scene
  estimate of the rho-risk of that scene), and the scenes that hold an
  executable pair are averaged with equal weight (:func:`scene_weights`;
  non-executable pairs carry weight zero).
- R is the mean over the batch of Eq. klclosed; w_R = min(1, e / E_R).
- beta multiplies the distortion (named regression ``beta_multiplies_distortion``).

Data parallel training normalises by the *global* batch: pass ``weight_total``
and ``batch_total`` (all-reduced sums over processes) and ``world_size``, so
that the gradient averaged by DistributedDataParallel equals the one-process
gradient of the same global batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from obtrain.distributions import d_marg, d_post, kl_standard_normal, log_lik
from obtrain.head import OutcomeHead

OUTCOMES = ("succ", "margin", "slip")


def rate_weight(epoch: int, anneal_epochs: int) -> float:
    """w_R = min(1, e / E_R) for 1-based epoch e (Algorithm 1, rate anneal)."""
    if epoch < 1:
        raise ValueError(f"epochs are 1-based, got {epoch}")
    return min(1.0, epoch / anneal_epochs)


def is_warmup(epoch: int, warmup_epochs: int) -> bool:
    """Deterministic warmup: for 1-based epochs e <= warmup_epochs z = mu (no sampling)."""
    return epoch <= warmup_epochs


def sample_latents(mu: torch.Tensor, logvar: torch.Tensor, eps: torch.Tensor | None) -> torch.Tensor:
    """z = mu + exp(logvar / 2) * eps: mu, logvar (B, d), eps (B, K, d) -> (B, K, d).

    ``eps=None`` is the deterministic path (z = mu, K = 1).
    """
    if eps is None:
        return mu[:, None, :]
    return mu[:, None, :] + torch.exp(0.5 * logvar)[:, None, :] * eps


def head_cross_batch(
    head: OutcomeHead, z: torch.Tensor, actions: torch.Tensor, gripper: torch.Tensor | None = None
) -> torch.Tensor:
    """Per-scene cross product: z (B, K, d), actions (B, N_a, 7) -> (B, K, N_a, 6); ``gripper``
    (B, G) each scene's descriptor for a head conditioned on it."""
    gamma, beta = head.film(z)
    e = head.embed_actions(actions, None if gripper is None else gripper[:, None, :])
    return head.head_from_film(gamma[:, :, None, :], beta[:, :, None, :], e[:, None, :, :])


@dataclass(frozen=True)
class LossWeights:
    """The outcome budget beta = (beta_succ, beta_margin, beta_slip) and the rate weight w_R."""

    beta_succ: float = 300.0
    beta_margin: float = 1e-2
    beta_slip: float = 1e-2
    rate: float = 1.0


@dataclass
class LossTerms:
    """The loss and its parts; D_j are importance-weighted means (nats), R in nats."""

    total: torch.Tensor
    d: dict[str, torch.Tensor]
    rate: torch.Tensor


def scene_weights(weight: torch.Tensor, executable: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-scene self-normalised d rho / d nu: (B, N_a) weights summing to one over each scene's
    executable pairs (zero rows for scenes without one), and the number of scenes that hold one.

    Divide the first by the (all-reduced) count to get pair weights that sum to one over the batch.
    """
    w = torch.where(executable, weight.to(torch.float32), torch.zeros_like(weight, dtype=torch.float32))
    total = w.sum(dim=-1, keepdim=True)
    has = total > 0
    out = torch.where(has, w / torch.where(has, total, torch.ones_like(total)), torch.zeros_like(w))
    return out, has.sum()


def pair_weights(
    weight: torch.Tensor, executable: torch.Tensor, weight_total: torch.Tensor | None = None
) -> torch.Tensor:
    """Per-scene self-normalised d rho / d nu (:func:`scene_weights`), scenes averaged: sums to one.

    ``weight_total``: the number of scenes with an executable pair over all processes (data
    parallel); default this batch's."""
    w, n_scenes = scene_weights(weight, executable)
    total = n_scenes.to(torch.float32) if weight_total is None else weight_total
    if not bool(total > 0):
        raise ValueError("the batch holds no scene with an executable pair of positive weight")
    return w / total


def outcome_loss(
    out: torch.Tensor,
    success: torch.Tensor,
    margin: torch.Tensor,
    slip: torch.Tensor,
    w: torch.Tensor,
    mu: torch.Tensor | None,
    logvar: torch.Tensor | None,
    weights: LossWeights,
    estimator: str = "marg",
    batch_total: int | None = None,
    world_size: int = 1,
) -> LossTerms:
    """Loss from head outputs ``out`` (B, K, N_a, 6) and labels (B, N_a).

    ``w`` are the normalised pair weights of :func:`pair_weights`; ``mu``/``logvar``
    None means no rate term (deterministic or constant-z variants). All in fp32.
    """
    out = out.float()
    k = out.shape[1]
    lp = log_lik(
        out,
        success[:, None, :].expand(-1, k, -1),
        margin[:, None, :].expand(-1, k, -1).float(),
        slip[:, None, :].expand(-1, k, -1).float(),
    )  # (B, K, N_a, 3)
    if estimator == "marg":
        per_pair = d_marg(lp, dim=1)
    elif estimator == "post":
        per_pair = d_post(lp, dim=1)
    else:
        raise ValueError(f"estimator must be 'marg' or 'post', got {estimator!r}")
    # A non-executable pair has weight 0; torch.where keeps a NaN/inf likelihood
    # of such a pair from leaking into the sum.
    contrib = torch.where(w[..., None] > 0, per_pair * w[..., None], torch.zeros_like(per_pair))
    d_all = contrib.sum(dim=(0, 1)) * world_size  # (3,)
    d = {name: d_all[j] for j, name in enumerate(OUTCOMES)}
    if mu is not None and logvar is not None:
        kl = kl_standard_normal(mu.float(), logvar.float())
        n = kl.shape[0] if batch_total is None else batch_total
        rate = kl.sum() / n * world_size
    else:
        rate = torch.zeros((), dtype=torch.float32, device=out.device)
    total = (
        weights.beta_succ * d["succ"]
        + weights.beta_margin * d["margin"]
        + weights.beta_slip * d["slip"]
        + weights.rate * rate
    )
    return LossTerms(total=total, d=d, rate=rate)
