"""Outcome-space ambiguity U(o) and the true information gain IG_true(b) (docs/sensing.md).

Paper, "One Outcome Model for Sensing and Adaptation":

- Eq. ambiguity: ``U(o) = mean_a v(o, a)`` over the scene's candidates, one
  scalar per scene (never reduced over a batch); ``v`` is the mixture
  variance of Eq. svar (divisor K) computed by the Rust head
  (``outcome_bottleneck.Head.mixture``): this module never re-implements the
  mixture.
- Eq. ig, in simulation: ``IG_true(b) = U(o_0) - U(o_0 ∪ o_b)`` with ``o_b``
  the stored ring view ``b`` (rendered from the true state) and ``o_0 ∪ o_b``
  re-encoded by the bundle's encoder, whose fusion (mean of per-view
  features) is inside the encoder. Negative gains are kept (named regression
  ``ig_not_clipped``, docs/contracts.md).

Monte-Carlo draws: U of scene ``i`` uses the ChaCha20 stream ``2 i + draw`` of
the given seed, ``draw = SELECTION_DRAW`` (0) to select a viewpoint and
``SCORING_DRAW`` (1) to score it (named regression ``independent_scoring``).
Within one draw every view set of the scene shares the same stream (common random
numbers: the same standard normals eps_k scale each latent), so a view set that
leaves the latent unchanged gains exactly 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

import outcome_bottleneck as ob
from obdata import jsonfloat
from obtrain.data import Fold
from obtrain.encoder import POINT_LOGVAR, Encoder, view_set_mask

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

#: The draw that selects a viewpoint (stream 2 i) and the independent one that scores it (stream 2 i + 1).
SELECTION_DRAW, SCORING_DRAW = 0, 1


def mc_stream(scene_index: int, draw: int) -> int:
    """The ChaCha20 stream of scene ``scene_index`` for ``draw`` (docs/sensing.md)."""
    if draw not in (SELECTION_DRAW, SCORING_DRAW):
        raise ValueError(f"draw must be {SELECTION_DRAW} (selection) or {SCORING_DRAW} (scoring), got {draw}")
    if scene_index < 0:
        raise ValueError(f"scene_index must be >= 0, got {scene_index}")
    return 2 * scene_index + draw


def ambiguity(head: ob.Head, mu: F32, logvar: F32, actions: F32, k: int, seed: int, stream: int) -> float:
    """U(o) of one scene (Eq. ambiguity): the mean over ``actions`` of the Rust mixture variance."""
    mix = head.mixture(mu, logvar, actions, k, seed, stream)
    return float(np.mean(np.asarray(mix.v, dtype=np.float64)))


@dataclass(frozen=True)
class Lookahead:
    """Encoded view sets of S scenes with V ring views: ``o_0`` alone and ``o_0 ∪ o_b`` for every b."""

    first: int
    mu0: F32  # (S, d)
    logvar0: F32  # (S, d)
    mu: F32  # (S, V, d): view set {first, b}
    logvar: F32  # (S, V, d)

    @property
    def n_scenes(self) -> int:
        return int(self.mu0.shape[0])

    @property
    def n_viewpoints(self) -> int:
        return int(self.mu.shape[1])


@torch.no_grad()
def encode_lookahead(encoder: Encoder, views: torch.Tensor, first: int = 0) -> Lookahead:
    """Look-ahead latents of a batch of scenes: ``views`` (B, V, *view_shape), raw encoder input.

    The view set ``{first, b}`` is passed to the encoder as the stacked views
    ``(first, b)`` with :func:`obtrain.encoder.view_set_mask` (the encoder
    fuses inside, a masked mean over distinct views, as in the closed loop);
    for ``b == first`` only the first view is fused, so ``o_0 ∪ o_0 = o_0``.
    """
    if views.dim() < 3:
        raise ValueError(f"views must be (B, V, *view_shape), got shape {tuple(views.shape)}")
    b, v = int(views.shape[0]), int(views.shape[1])
    if not 0 <= first < v:
        raise ValueError(f"first view {first} is not one of the {v} views")
    mu0, lv0 = encoder(views[:, first : first + 1])
    pairs = torch.stack([views[:, first : first + 1].expand_as(views), views], dim=2)  # (B, V, 2, ...)
    mask = view_set_mask([[first, j] for _ in range(b) for j in range(v)])
    mu, lv = encoder(pairs.reshape(b * v, 2, *views.shape[2:]), mask)
    if encoder.point_estimate:
        lv0, lv = torch.full_like(lv0, POINT_LOGVAR), torch.full_like(lv, POINT_LOGVAR)
    d = int(mu0.shape[-1])
    return Lookahead(
        first=first,
        mu0=mu0.float().numpy().astype(np.float32),
        logvar0=lv0.float().numpy().astype(np.float32),
        mu=mu.float().numpy().astype(np.float32).reshape(b, v, d),
        logvar=lv.float().numpy().astype(np.float32).reshape(b, v, d),
    )


def lookahead_fold(encoder: Encoder, fold: Fold, first: int = 0, batch_size: int = 16) -> Lookahead:
    """:func:`encode_lookahead` over every scene of an image fold (its stored ring views)."""
    if encoder.config.encoder == "state_mlp":
        raise ValueError("the privileged-state encoder has no views to acquire")
    parts: list[Lookahead] = []
    for start in range(0, fold.n_scenes, batch_size):
        idx = np.arange(start, min(start + batch_size, fold.n_scenes))
        parts.append(encode_lookahead(encoder, fold.observations(idx), first))
    return Lookahead(
        first=first,
        mu0=np.concatenate([p.mu0 for p in parts]),
        logvar0=np.concatenate([p.logvar0 for p in parts]),
        mu=np.concatenate([p.mu for p in parts]),
        logvar=np.concatenate([p.logvar for p in parts]),
    )


def scene_ambiguities(
    head: ob.Head,
    mu0: F32,
    logvar0: F32,
    mu: F32,
    logvar: F32,
    actions: F32,
    k: int,
    seed: int,
    stream: int,
) -> tuple[float, F64]:
    """(U(o_0), U(o_0 ∪ o_b) for every b) of one scene, all on the same ChaCha stream."""
    u0 = ambiguity(head, mu0, logvar0, actions, k, seed, stream)
    u = np.array([ambiguity(head, mu[b], logvar[b], actions, k, seed, stream) for b in range(mu.shape[0])])
    return u0, u


def ig_true(u0: float | F64, u_fused: F64) -> F64:
    """IG_true(b) = U(o_0) - U(o_0 ∪ o_b) (Eq. ig). Not clipped: a view can worsen the spread."""
    u0_arr = np.asarray(u0, dtype=np.float64)
    if u0_arr.ndim == 1:
        u0_arr = u0_arr[:, None]
    out: F64 = u0_arr - np.asarray(u_fused, dtype=np.float64)
    return out


def fold_ambiguities(
    head: ob.Head, la: Lookahead, actions: F32, k: int, seed: int, draw: int
) -> tuple[F64, F64]:
    """(U_0 (S,), U_fused (S, V)) of every scene; scene i on stream ``mc_stream(i, draw)``."""
    if actions.shape[0] != la.n_scenes:
        raise ValueError(f"{actions.shape[0]} candidate sets for {la.n_scenes} scenes")
    u0 = np.empty(la.n_scenes)
    u = np.empty((la.n_scenes, la.n_viewpoints))
    for i in range(la.n_scenes):
        u0[i], u[i] = scene_ambiguities(
            head,
            la.mu0[i],
            la.logvar0[i],
            la.mu[i],
            la.logvar[i],
            actions[i],
            k,
            seed,
            mc_stream(i, draw),
        )
    return u0, u


__all__ = [
    "SCORING_DRAW",
    "SELECTION_DRAW",
    "DeployedLatents",
    "Lookahead",
    "ambiguity",
    "deployed_latents",
    "encode_lookahead",
    "fold_ambiguities",
    "ig_true",
    "lookahead_fold",
    "mc_stream",
    "scene_ambiguities",
]


def sense_threshold(
    bundle: Path,
    data: Path,
    fold: str = "cal",
    quantile: float = 0.75,
    k: int = 32,
    seed: int = 0,
    views: int = 1,
) -> dict[str, Any]:
    """A node ``tau_u`` that the deployed ambiguity reaches: the ``quantile`` of U over the fold's
    scenes, each encoded from its first ``views`` ring views (the closed loop's first view set,
    ``obtrain closed-loop --views``), with the node's ``k`` and ``seed`` (stream = scene index).
    With sense_budget 1, about ``1 - quantile`` of the scenes then sense once."""
    from obtrain.data import load_dataset
    from obtrain.encoder import load_encoder

    if not 0.0 < quantile < 1.0:
        raise ValueError(f"quantile must be in (0, 1), got {quantile}")
    from obtrain.score import encode_fold

    encoder = load_encoder(bundle)
    head = ob.Head.load(bundle)
    ds = load_dataset(data, (fold,))
    f = ds.folds[fold]
    with torch.inference_mode():
        mu, lv = encode_fold(encoder, f, views=views)
    us = np.array(
        [
            ambiguity(head, mu[i], lv[i], f.actions[i].astype(np.float32), k, seed, i)
            for i in range(f.n_scenes)
        ]
    )
    qs = (0.1, 0.25, 0.5, 0.75, 0.9)
    return {
        "dataset_manifest_hash": ds.manifest_hash,
        "fold": fold,
        "scenes": int(f.n_scenes),
        "quantile": quantile,
        "k": k,
        "seed": seed,
        "views": views,
        "tau_u": float(np.quantile(us, quantile)),
        "u_quantiles": {str(q): float(np.quantile(us, q)) for q in qs},
    }


@dataclass(frozen=True)
class DeployedLatents:
    """The latents a node with one sense step decides on, per scene of a fold (:func:`deployed_latents`)."""

    mu: F32  # (S, d)
    logvar: F32  # (S, d)
    u_first: F64  # (S,) U of the first view set, the quantity compared with tau_u
    sensed: npt.NDArray[np.bool_]  # (S,) whether the scene sensed
    viewpoint: npt.NDArray[np.int64]  # (S,) the chosen viewpoint (-1 where the scene did not sense)


@torch.no_grad()
def deployed_latents(bundle: Path, fold: Fold, views: int = 1, batch_size: int = 64) -> DeployedLatents:
    """Algorithm 2's sense branch replayed on a stored fold: each scene is encoded from its first
    ``views`` ring views (the closed loop's ``--views``); where ``U > tau_u`` (the bundle's
    ``sensing.json``: its tau_u, K and seed, stream = scene index, as :func:`sense_threshold`)
    the viewpoint ``argmax_b alpha_omega`` (Rust ``Acquisition``, never the current one) is
    added and the view set re-encoded, once (the node's default ``sense_budget = 1``). The
    latents are those the node decides on, so a calibration computed from them sees the
    deployed mix of one- and two-view latents (docs/sensing.md, "Calibrating on the deployed
    view sets")."""
    import json

    from obtrain.encoder import load_encoder

    rec_path = bundle / SENSING_JSON
    if not rec_path.is_file():
        raise ValueError(f"{bundle}: no {SENSING_JSON} (run `obtrain sense-threshold` first)")
    rec = json.loads(rec_path.read_text())
    tau_u, k, seed = float(rec["tau_u"]), int(rec["k"]), int(rec["seed"])
    encoder, head, acq = load_encoder(bundle), ob.Head.load(bundle), ob.Acquisition.load(bundle)
    if acq.n_viewpoints != fold.n_views:
        raise ValueError(f"{bundle}: alpha_omega has {acq.n_viewpoints} viewpoints, the fold {fold.n_views}")
    if not 1 <= views < fold.n_views:
        raise ValueError(f"views must be in [1, {fold.n_views - 1}], got {views}")
    n = fold.n_scenes
    mus, lvs, u0 = [], [], np.empty(n)
    sensed = np.zeros(n, dtype=bool)
    chosen = np.full(n, -1, dtype=np.int64)
    for start in range(0, n, batch_size):
        idx = np.arange(start, min(n, start + batch_size))
        obs = fold.observations(idx)
        mu, lv = encoder(obs[:, :views])
        mu_np, lv_np = mu.float().numpy().astype(np.float32), lv.float().numpy().astype(np.float32)
        if encoder.point_estimate:
            lv_np[:] = POINT_LOGVAR
        for j, i in enumerate(idx):
            u0[i] = ambiguity(head, mu_np[j], lv_np[j], fold.actions[i].astype(np.float32), k, seed, int(i))
            if u0[i] > tau_u:
                b = int(acq.best_viewpoint(mu_np[j], lv_np[j]))
                mu2, lv2 = encoder(obs[j : j + 1, [*range(views), b]])
                mu_np[j] = mu2.float().numpy()[0]
                if not encoder.point_estimate:
                    lv_np[j] = lv2.float().numpy()[0]
                sensed[i], chosen[i] = True, b
        mus.append(mu_np)
        lvs.append(lv_np)
    return DeployedLatents(np.concatenate(mus), np.concatenate(lvs), u0, sensed, chosen)


#: The bundle file that records the sense threshold (``decision.tau_u = "bundle"`` in the node config).
SENSING_JSON = "sensing.json"

#: Its format tag.
SENSING_FORMAT = "ob.sensing.v1"


def write_sensing_record(bundle: Path, result: dict[str, Any]) -> dict[str, Any]:
    """Records a :func:`sense_threshold` result in ``bundle/sensing.json`` (tau_u, quantile, fold,
    scenes, K, seed, views, the dataset's manifest hash, the U quantiles and the bundle hash of the
    head and encoder it was computed with) and refreshes ``manifest.json`` (its dataset hash kept, as
    ``obtrain calibrate`` and ``obtrain acquisition`` do). A node whose config says
    ``tau_u = "bundle"`` takes ``decision.tau_u`` from this file. Returns the record."""
    from obdata.bundle import bundle_hash, refresh_manifest

    tau_u = float(result["tau_u"])
    if not (np.isfinite(tau_u) and tau_u >= 0.0):
        raise ValueError(f"tau_u must be finite and >= 0, got {tau_u}")
    record = {
        "format": SENSING_FORMAT,
        "tau_u": tau_u,
        "quantile": float(result["quantile"]),
        "fold": str(result["fold"]),
        "scenes": int(result["scenes"]),
        "k": int(result["k"]),
        "seed": int(result["seed"]),
        "views": int(result["views"]),
        "dataset_manifest_hash": result.get("dataset_manifest_hash"),
        "u_quantiles": {str(q): float(u) for q, u in dict(result.get("u_quantiles", {})).items()},
        "bundle_hash": bundle_hash(bundle),
    }
    (bundle / SENSING_JSON).write_text(jsonfloat.dumps(record, indent=2, sort_keys=True) + "\n")
    refresh_manifest(bundle)
    return record


def node_config_with_tau_u(node_config: Path, tau_u: float) -> str:
    """``node_config``'s text with its one ``tau_u = ...`` line set to ``tau_u`` (comments and every
    other key kept); a file without exactly one such line is refused naming it."""
    import re

    text = node_config.read_text()
    pattern = re.compile(r"^tau_u\s*=.*$", re.M)
    if len(pattern.findall(text)) != 1:
        raise ValueError(f"{node_config}: expected exactly one 'tau_u = ...' line")
    return pattern.sub(f"tau_u = {tau_u!r}", text)
