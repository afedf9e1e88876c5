"""The synthetic validation oracle (docs/sim.md, "Synthetic oracle"; paper "Synthetic Validation Oracle").

A closed-form task kernel over a 6-D state ``x = (s, u)`` (``s, u`` in R^3)
whose outcomes depend on ``x`` only through the 3-D feature

    g(x) = s + h(u),   h(u) = (0.5 sin u0 + 0.2 u1 u2,
                               0.4 tanh u1 + 0.15 u0^2,
                               0.3 sin u2 cos u0).

So ``Dg = [I_3 | B(u)]`` with ``B = Dh`` has rank 3 everywhere and, for any
probe family whose outcome parameters have a rank-3 derivative in ``g``,
``ker J_N(x) = ker Dg(x) = span [-B(u); I_3]`` (:func:`kernel_basis`, exact).

Per action ``a = (p, d, k)`` in R^3 x R^3 x R (7-D like Eq. action) the outcome
parameters (p = 3 per probe) are

    success logit   l = 2 - 1.5 |g - p|^2 + d . g
    margin mean     mu = tanh(0.5 d . g + 0.8 k g_0 - 0.3 g_2)
    slip log-mean   lam = -2 + 0.5 sin(g . d) + 0.3 k g_1

and outcomes are drawn as ``success ~ Bernoulli(sigmoid l)``,
``margin = mu + 0.05 eps``, ``slip = 0`` with probability ``sigmoid(l + 1)``
else ``LogNormal(lam, 0.3^2)``. Observations are vectors
``o = tanh(C x) + 0.05 eps`` with a fixed 24 x 6 matrix ``C`` (seeded), so they
carry every state coordinate, the kernel directions included.

States ``x ~ N(0, I_6)``; actions ``a ~ rho``: ``p ~ U[-1, 1]^3``,
``d ~ U[-1, 1]^3``, ``k ~ U[0, 1]`` (the weights are 1: candidates come from
rho itself). The grasp-point box was ``U[-2.5, 2.5]^3`` before; there the
mean |g - p|^2 is about 10, so 6.3% of pairs succeed, and at alpha = 0.1 a
conformal set reaches 90% coverage almost only through {failure} and empty
sets, which tests little. With ``U[-1, 1]^3`` 20% of pairs succeed (base failure
rate 0.80 < 1 - alpha, so the sets must admit successes), two thirds of
8-candidate scenes hold both labels, and the within-scene AUC of the true
probability is 0.89 against 0.58 for the best action-only score
``E_x sigmoid(l)`` (6,000 scenes of 8).

Seeds: ``C`` from ``default_rng(seed_obs)`` (default 0); point ``i`` of fold
``f`` (index in ``train, val, cal, test``) from
``default_rng(SeedSequence([seed, f, i]))``, drawn in the order of
:func:`sample_point` (x, observation noise, p, d, k, success uniforms,
margin noise, slip-zero uniforms, slip noise). :func:`generate_synthetic`
makes only those draws per point and computes the rest over a shard at once
(:func:`sample_points`); it writes the same bytes as stacking
:func:`sample_point`, about 7 s for the default folds (the per-point loop
took ~95 s).

The ring variant (``views`` >= 2, ``obsim synthetic --views V``): the same
state, actions and outcomes, observed by V cameras on a ring instead of one
full view. Camera b at angle ``theta_b = 2 pi b / V`` sees state coordinate j
(at angle ``phi_j = 2 pi j / 6``) with the visibility
``w_bj = exp(RING_KAPPA (cos(theta_b - phi_j) - 1))`` (1 facing it, 0.14 at a
right angle, 0.02 behind) and records ``o_b = C_b x + RING_SIGMA eps_b`` with
``C_b = C diag(w_b)`` (:func:`ring_matrices`). The views are linear and
Gaussian, so the Bayes posterior of x given any set of views is Gaussian in
closed form (:func:`ring_posterior`, precision
``I + sum_b C_b^T C_b / sigma^2``), and so are the posterior ambiguity of a view
set and the true value of adding a view (:func:`bayes_ambiguities`): the
reference E6 compares the learned encoder's reductions with. One view
pins the coordinates it faces and leaves those behind it at their prior, so a
second view from the far side is worth more than one beside the first. Draw
order per point: x, then the V views' noise (view 0 first), in one
``standard_normal`` call, then the action and outcome draws as above; for
``views = 1`` the single full view of the oracle above is written, unchanged.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from obsim.config import FOLD_NAMES

FloatArray = npt.NDArray[np.float64]
STATE_DIM = 6
OBS_DIM = 24
OUTPUTS_PER_PROBE = 3
P_HALF_WIDTH = 1.0
"""rho's grasp-point box: ``p ~ U[-P_HALF_WIDTH, P_HALF_WIDTH]^3``."""
RING_SIGMA = 0.5
"""Observation noise sd of a ring camera (``views`` >= 2)."""
RING_KAPPA = 2.0
"""Sharpness of a ring camera's visibility of the state coordinates."""
DEFAULT_FOLDS = {"train": 8000, "val": 1000, "cal": 2000, "test": 64000}
"""Default fold sizes: the 64,000-point test fold of the paper's coverage estimates."""


def feature(x: FloatArray) -> FloatArray:
    """g(x) (..., 3)."""
    x = np.asarray(x, dtype=np.float64)
    s, u = x[..., :3], x[..., 3:6]
    h = np.stack(
        [
            0.5 * np.sin(u[..., 0]) + 0.2 * u[..., 1] * u[..., 2],
            0.4 * np.tanh(u[..., 1]) + 0.15 * u[..., 0] ** 2,
            0.3 * np.sin(u[..., 2]) * np.cos(u[..., 0]),
        ],
        axis=-1,
    )
    out: FloatArray = s + h
    return out


def feature_jacobian(x: FloatArray) -> FloatArray:
    """Dg(x) = [I_3 | B(u)] (3 x 6) at one state."""
    u = np.asarray(x, dtype=np.float64)[3:6]
    b = np.array(
        [
            [0.5 * math.cos(u[0]), 0.2 * u[2], 0.2 * u[1]],
            [0.3 * u[0], 0.4 * (1 - math.tanh(u[1]) ** 2), 0.0],
            [-0.3 * math.sin(u[2]) * math.sin(u[0]), 0.0, 0.3 * math.cos(u[2]) * math.cos(u[0])],
        ]
    )
    return np.concatenate([np.eye(3), b], axis=1)


def kernel_basis(x: FloatArray) -> FloatArray:
    """Orthonormal basis (6 x 3) of the analytic ker J_N(x) = span [-B(u); I_3]."""
    b = feature_jacobian(x)[:, 3:]
    k = np.concatenate([-b, np.eye(3)], axis=0)
    q, _ = np.linalg.qr(k)
    out: FloatArray = q
    return out


def kernel_bases(x: FloatArray) -> FloatArray:
    """:func:`kernel_basis` over a stack of states (S, 6) -> (S, 6, 3), one batched QR."""
    u = np.asarray(x, dtype=np.float64)[:, 3:6]
    u0, u1, u2 = u[:, 0], u[:, 1], u[:, 2]
    zero = np.zeros_like(u0)
    b = np.stack(
        [
            np.stack([0.5 * np.cos(u0), 0.2 * u2, 0.2 * u1], axis=-1),
            np.stack([0.3 * u0, 0.4 * (1 - np.tanh(u1) ** 2), zero], axis=-1),
            np.stack([-0.3 * np.sin(u2) * np.sin(u0), zero, 0.3 * np.cos(u2) * np.cos(u0)], axis=-1),
        ],
        axis=1,
    )
    eye = np.broadcast_to(np.eye(3), b.shape)
    q, _ = np.linalg.qr(np.concatenate([-b, eye], axis=1))
    out: FloatArray = q
    return out


def outcome_parameters(x: FloatArray, actions: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(success logit, margin mean, slip log-mean), each broadcast over x (..., 6) and actions (..., 7)."""
    g = feature(x)
    actions = np.asarray(actions, dtype=np.float64)
    p, d, k = actions[..., :3], actions[..., 3:6], actions[..., 6]
    dg = np.sum(d * g, axis=-1)
    logit = 2.0 - 1.5 * np.sum((g - p) ** 2, axis=-1) + dg
    mu = np.tanh(0.5 * dg + 0.8 * k * g[..., 0] - 0.3 * g[..., 2])
    lam = -2.0 + 0.5 * np.sin(dg) + 0.3 * k * g[..., 1]
    return logit, mu, lam


def probe_outputs(x: FloatArray, probes: FloatArray) -> FloatArray:
    """Phi_N(x): the stacked outcome parameters of the probe actions (N * 3,)."""
    logit, mu, lam = outcome_parameters(np.asarray(x)[None, :], probes)
    out: FloatArray = np.stack([logit, mu, lam], axis=-1).ravel()
    return out


def sample_actions(rng: np.random.Generator, n: int) -> FloatArray:
    """n actions from rho (see the module docstring)."""
    p = rng.uniform(-P_HALF_WIDTH, P_HALF_WIDTH, (n, 3))
    d = rng.uniform(-1.0, 1.0, (n, 3))
    k = rng.uniform(0.0, 1.0, (n, 1))
    return np.concatenate([p, d, k], axis=1)


def default_probes(n: int = 16, seed: int = 1) -> FloatArray:
    """A fixed probe set of n actions from rho (``default_rng(seed)``)."""
    return sample_actions(np.random.default_rng(seed), n)


def probe_map(probes: FloatArray) -> Any:
    """A callable x -> Phi_N(x) for ``outcome_bottleneck.wrench.identifiability``."""
    fixed = np.array(probes, dtype=np.float64)

    def phi(x: FloatArray) -> FloatArray:
        return probe_outputs(np.asarray(x, dtype=np.float64), fixed)

    return phi


def observation_matrix(seed_obs: int = 0) -> FloatArray:
    """The fixed observation matrix C (24 x 6)."""
    out: FloatArray = np.random.default_rng(seed_obs).normal(0.0, 0.8, (OBS_DIM, STATE_DIM))
    return out


def ring_visibility(views: int) -> FloatArray:
    """w (V, 6): how well ring camera b sees state coordinate j (module docstring)."""
    if views < 2:
        raise ValueError(f"a ring needs at least 2 views, got {views}")
    theta = 2.0 * np.pi * np.arange(views) / views
    phi = 2.0 * np.pi * np.arange(STATE_DIM) / STATE_DIM
    out: FloatArray = np.exp(RING_KAPPA * (np.cos(theta[:, None] - phi[None, :]) - 1.0))
    return out


def ring_matrices(views: int, seed_obs: int = 0) -> FloatArray:
    """C_b = C diag(w_b) for the V ring cameras: (V, 24, 6)."""
    out: FloatArray = observation_matrix(seed_obs)[None, :, :] * ring_visibility(views)[:, None, :]
    return out


def observe(x: FloatArray, noise: FloatArray, c: FloatArray, views: int) -> FloatArray:
    """The observation of states x (S, 6) from their noise draws (S, 24 V): the full view
    ``tanh(C x) + 0.05 eps`` (S, 24) for ``views = 1`` (``c`` = C), else the ring views (S, V, 24)
    (``c`` = :func:`ring_matrices`)."""
    if views == 1:
        full: FloatArray = np.tanh(x @ c.T) + 0.05 * noise
        return full
    ring: FloatArray = np.einsum("vij,sj->svi", c, x) + RING_SIGMA * noise.reshape(-1, views, OBS_DIM)
    return ring


def ring_posterior(
    obs: FloatArray, view_sets: npt.NDArray[np.bool_], mats: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The Bayes posterior N(m, P) of x given the views ``view_sets`` (S, V) of ``obs`` (S, V, 24):
    precision ``I + sum_b C_b^T C_b / sigma^2`` over the views in the set, ``m = P sum_b C_b^T o_b /
    sigma^2``. Returns (m (S, 6), P (S, 6, 6))."""
    info = np.einsum("vij,vik->vjk", mats, mats) / RING_SIGMA**2  # (V, 6, 6)
    sel = view_sets.astype(np.float64)
    prec = np.eye(STATE_DIM)[None] + np.einsum("sv,vjk->sjk", sel, info)
    rhs = np.einsum("sv,vij,svi->sj", sel, mats, np.asarray(obs, dtype=np.float64)) / RING_SIGMA**2
    cov = np.linalg.inv(prec)
    mean: FloatArray = np.einsum("sjk,sk->sj", cov, rhs)
    return mean, cov


def bayes_ambiguities(mean: FloatArray, cov: FloatArray, actions: FloatArray, eps: FloatArray) -> FloatArray:
    """The posterior ambiguity of each scene: ``mean_a Var_{x ~ N(m, P)} sigmoid(l(x, a))``
    over its candidates (the oracle's analogue of Eq. ambiguity, divisor M), estimated with the
    common standard normals ``eps`` (M, 6) for every scene and view set. Returns (S,)."""
    chol = np.linalg.cholesky(cov)  # (S, 6, 6)
    xs = mean[:, None, :] + np.einsum("sjk,mk->smj", chol, eps)  # (S, M, 6)
    logit, _, _ = outcome_parameters(xs[:, :, None, :], np.asarray(actions, np.float64)[:, None, :, :])
    p = 1.0 / (1.0 + np.exp(-logit))  # (S, M, N)
    out: FloatArray = p.var(axis=1).mean(axis=1)
    return out


def sample_point(
    rng: np.random.Generator, n_actions: int, c: FloatArray, views: int = 1
) -> dict[str, npt.NDArray[Any]]:
    """One datum of Eq. gen on the oracle (in order: x, o, actions, outcomes); ``c`` is C for one
    full view, or :func:`ring_matrices` for ``views`` >= 2."""
    x = rng.standard_normal(STATE_DIM)
    o = observe(x[None], rng.standard_normal(OBS_DIM * views)[None], c, views)[0]
    a = sample_actions(rng, n_actions)
    logit, mu, lam = outcome_parameters(x[None, :], a)
    success = rng.random(n_actions) < 1 / (1 + np.exp(-logit))
    margin = mu + 0.05 * rng.standard_normal(n_actions)
    zero = rng.random(n_actions) < 1 / (1 + np.exp(-(logit + 1)))
    slip = np.where(zero, 0.0, np.exp(lam + 0.3 * rng.standard_normal(n_actions)))
    return {
        "obs": o.astype(np.float32),
        "state": x.astype(np.float32),
        "actions": a.astype(np.float32),
        "success": success.astype(np.uint8),
        "slip": slip.astype(np.float32),
        "margin": margin.astype(np.float32),
        "executable": np.ones(n_actions, dtype=bool),
        "weight": np.ones(n_actions, dtype=np.float32),
        "success_logit": logit.astype(np.float32),
        "margin_mean": mu.astype(np.float32),
        "slip_log_mean": lam.astype(np.float32),
        "kernel": kernel_basis(x).astype(np.float32),
    }


def _draw_point(rng: np.random.Generator, n_actions: int, views: int = 1) -> tuple[FloatArray, ...]:
    """The random numbers of one point, in :func:`sample_point`'s draw order.

    ``uniform(lo, hi)`` is ``lo + (hi - lo) * random()`` on the same doubles, so
    the three action blocks and the success uniforms are one ``random`` call
    and x with the observation noise one ``standard_normal`` call."""
    normal = rng.standard_normal(STATE_DIM + OBS_DIM * views)
    uniform = rng.random(8 * n_actions)
    margin_noise = rng.standard_normal(n_actions)
    zero_u = rng.random(n_actions)
    slip_noise = rng.standard_normal(n_actions)
    return normal, uniform, margin_noise, zero_u, slip_noise


def sample_points(
    fold: int, start: int, stop: int, seed: int, n_actions: int, c: FloatArray, views: int = 1
) -> dict[str, npt.NDArray[Any]]:
    """Points ``start .. stop - 1`` of fold ``fold``, stacked (S, ...): the same values as
    :func:`sample_point` on ``default_rng(SeedSequence([seed, fold, i]))`` for each i.

    Only the draws are made per point; the observation, outcome parameters,
    labels and the kernel basis are computed over the whole block at once."""
    if not 0 <= start < stop:
        raise ValueError(f"need 0 <= start < stop, got {start}, {stop}")
    n = n_actions
    draws = [
        _draw_point(np.random.default_rng(np.random.SeedSequence([seed, fold, i])), n, views)
        for i in range(start, stop)
    ]
    normal, uniform, margin_noise, zero_u, slip_noise = (np.stack(d) for d in zip(*draws, strict=True))
    s = stop - start
    x = normal[:, :STATE_DIM]
    o = observe(x, normal[:, STATE_DIM:], c, views)
    lo, hi = -P_HALF_WIDTH, P_HALF_WIDTH
    p = lo + (hi - lo) * uniform[:, : 3 * n].reshape(s, n, 3)
    d = -1.0 + 2.0 * uniform[:, 3 * n : 6 * n].reshape(s, n, 3)
    k = uniform[:, 6 * n : 7 * n].reshape(s, n, 1)
    a = np.concatenate([p, d, k], axis=2)
    logit, mu, lam = outcome_parameters(x[:, None, :], a)
    success = uniform[:, 7 * n :] < 1 / (1 + np.exp(-logit))
    margin = mu + 0.05 * margin_noise
    zero = zero_u < 1 / (1 + np.exp(-(logit + 1)))
    slip = np.where(zero, 0.0, np.exp(lam + 0.3 * slip_noise))
    return {
        "obs": o.astype(np.float32),
        "state": x.astype(np.float32),
        "actions": a.astype(np.float32),
        "success": success.astype(np.uint8),
        "slip": slip.astype(np.float32),
        "margin": margin.astype(np.float32),
        "executable": np.ones((s, n), dtype=bool),
        "weight": np.ones((s, n), dtype=np.float32),
        "success_logit": logit.astype(np.float32),
        "margin_mean": mu.astype(np.float32),
        "slip_log_mean": lam.astype(np.float32),
        "kernel": kernel_bases(x).astype(np.float32),
    }


def generate_synthetic(
    out: str | Path,
    folds: dict[str, int] | None = None,
    seed: int = 0,
    n_actions: int = 8,
    shard_size: int = 8000,
    seed_obs: int = 0,
    views: int = 1,
) -> Path:
    """Writes the oracle's folds as npz shards plus ``manifest.json`` (same layout as ``obsim generate``);
    ``views`` >= 2 writes the ring variant (module docstring)."""
    from obdata.dataset import sha256_file, write_manifest, write_npz

    folds = dict(DEFAULT_FOLDS if folds is None else folds)
    for name in folds:
        if name not in FOLD_NAMES:
            raise ValueError(f"unknown fold '{name}' (folds: {', '.join(FOLD_NAMES)})")
    if shard_size < 1 or n_actions < 1 or views < 1:
        raise ValueError("shard_size, n_actions and views must be >= 1")
    d = Path(out)
    c = observation_matrix(seed_obs) if views == 1 else ring_matrices(views, seed_obs)
    manifest: dict[str, Any] = {
        "schema_version": 1,
        "corpus": "synthetic",
        "seeds": {
            "base": seed,
            "observation_matrix": seed_obs,
            "rule": "default_rng(SeedSequence([base, f, i]))",
        },
        "state_dim": STATE_DIM,
        "obs_dim": OBS_DIM,
        "candidates": n_actions,
        "rank_J_N": 3,
        **(
            {}
            if views == 1
            else {
                "views": views,
                "observation": {"model": "ring", "sigma": RING_SIGMA, "kappa": RING_KAPPA},
            }
        ),
        "kernel_dim": STATE_DIM - 3,
        "folds": {},
    }
    for f, name in enumerate(FOLD_NAMES):
        n = folds.get(name, 0)
        shards = []
        for k in range(math.ceil(n / shard_size)):
            start, stop = k * shard_size, min(n, (k + 1) * shard_size)
            arrays = sample_points(f, start, stop, seed, n_actions, c, views)
            path = d / name / f"shard-{k:05d}.npz"
            write_npz(path, arrays, compress=False)
            shards.append(
                {"file": f"{name}/{path.name}", "scenes": stop - start, "sha256": sha256_file(path)}
            )
        manifest["folds"][name] = {"scenes": n, "shards": shards}
    return write_manifest(d, manifest)
