"""Scoring a fold through the deployed code path: the bundle's encoder (torch,
as in the sensor node) and the Rust head (``outcome_bottleneck.Head.mixture``),
then metrics, and coverage through the conformal crate (``outcome_bottleneck.conformal``).

Latent noise: scene i of a fold uses the Rust ChaCha20 stream ``(seed, i)``, so
a score is reproducible per scene whatever the batching.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

import outcome_bottleneck as ob
import outcome_bottleneck.conformal
from obdata import jsonfloat
from obdata.jsonfloat import clean
from obtrain.data import Fold, load_dataset
from obtrain.encoder import POINT_LOGVAR, Encoder, load_encoder
from obtrain.metrics import action_response, pooled_auc, within_scene_auc

F32 = npt.NDArray[np.float32]


@torch.no_grad()
def encode_fold(
    encoder: Encoder, fold: Fold, batch_size: int = 512, views: int | None = None
) -> tuple[F32, F32]:
    """(mu, logvar), each (S, d) f32, of every scene of the fold; ``views`` fuses the first that
    many ring views (default: the encoder's own view set)."""
    state_input = encoder.config.encoder == "state_mlp"
    n_views = encoder.config.views if views is None else views
    mus, lvs = [], []
    for start in range(0, fold.n_scenes, batch_size):
        idx = np.arange(start, min(start + batch_size, fold.n_scenes))
        mu, logvar = encoder(fold.observations(idx, n_views, state_input))
        mus.append(mu.float().numpy())
        lvs.append(logvar.float().numpy())
    mu_all = np.concatenate(mus).astype(np.float32)
    lv_all = np.concatenate(lvs).astype(np.float32)
    if encoder.point_estimate:
        lv_all = np.full_like(lv_all, POINT_LOGVAR)
    return mu_all, lv_all


def score_fold(
    bundle: Path, fold: Fold, k: int = 8, seed: int = 0, latents: tuple[F32, F32] | None = None
) -> dict[str, F32]:
    """Mixture s and v (S, N_a) from the Rust head, with the encoder's mu/logvar (or the given
    ``latents``, (mu, logvar) each (S, d)). A head conditioned on the gripper scores each scene
    with that scene's descriptor (the fold's ``gripper``; a fold without one is refused)."""
    head = ob.Head.load(bundle)
    if head.gripper_names is not None and fold.gripper is None:
        raise ValueError(f"{bundle}: the head is conditioned on the gripper, the fold stores no 'gripper'")
    if latents is None:
        mu, logvar = encode_fold(load_encoder(bundle), fold)
    else:
        mu, logvar = latents
    s = np.empty((fold.n_scenes, fold.n_cand), dtype=np.float32)
    v = np.empty_like(s)
    per_gripper: dict[bytes, ob.Head] = {}
    for i in range(fold.n_scenes):
        h = head
        if head.gripper_names is not None:
            assert fold.gripper is not None
            key = fold.gripper[i].tobytes()
            if key not in per_gripper:  # one head per distinct descriptor (a family has a few)
                per_gripper[key] = head.with_gripper(fold.gripper[i].tolist())
            h = per_gripper[key]
        m = h.mixture(mu[i], logvar[i], fold.actions[i], k, seed, i)
        s[i] = m.s
        v[i] = m.v
    return {"s": s, "v": v, "mu": mu, "logvar": logvar}


def chosen_pairs(fold: Fold, seed: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """One outcome-independent candidate per scene (the conformal crate's seeded choice),
    keeping the scenes whose chosen candidate is executable (a kinematic check made
    before execution, so the kept pairs stay exchangeable). Returns (scenes, candidates)."""
    choice = ob.conformal.one_per_scene_choices(fold.n_scenes, fold.n_cand, seed)
    scenes = np.arange(fold.n_scenes)
    keep = fold.executable[scenes, choice]
    return scenes[keep], choice[keep]


def fold_metrics(s: npt.NDArray[np.floating], fold: Fold) -> dict[str, Any]:
    within, n_within = within_scene_auc(s, fold.success, fold.executable)
    masked = np.where(fold.executable, s, -np.inf)
    has_exec = fold.executable.any(axis=1)
    best = np.argmax(masked, axis=1)
    top1 = fold.success[np.arange(fold.n_scenes), best][has_exec]
    return {
        "n_scenes": fold.n_scenes,
        "n_executable_pairs": int(fold.executable.sum()),
        "success_rate": float(fold.success[fold.executable].mean()),
        "pooled_auc": pooled_auc(s, fold.success, fold.executable),
        "within_auc": within,
        "within_scenes": n_within,
        "action_response": action_response(s, fold.executable),
        "top1_success": float(top1.mean()) if top1.size else float("nan"),
    }


def covered_pairs(
    filt: ob.conformal.Filter, s: npt.NDArray[np.floating], fold: Fold, seed: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """(scenes, covered): whether the filter's prediction set covers the label of the one
    seeded candidate of each scene kept by :func:`chosen_pairs`."""
    scenes, cand = chosen_pairs(fold, seed)
    unit = ob.conformal.scores(s[scenes, cand].astype(np.float64), fold.success[scenes, cand])
    return scenes, np.array([filt.covers(float(u)) for u in unit], dtype=bool)


def coverage_metrics(
    calibration: ob.conformal.Calibration, s: npt.NDArray[np.floating], fold: Fold, seed: int
) -> dict[str, Any]:
    """Pairwise coverage on one seeded candidate per test scene (Thm. coverage), and the
    crate's filter report over all candidates (descriptive)."""
    filt = calibration.filter()
    _, covered = covered_pairs(filt, s, fold, seed)
    cov = ob.conformal.marginal_coverage(covered)
    n = len(covered)
    report = ob.conformal.evaluate(
        filt,
        np.where(fold.executable, s, 0.0).astype(np.float64),
        np.where(fold.executable, fold.success, 0).astype(np.uint8),
    )
    alpha = calibration.alpha
    se = float(np.sqrt(alpha * (1 - alpha) / (calibration.n + 2) + alpha * (1 - alpha) / max(n, 1)))
    return {
        "alpha": alpha,
        "protocol": calibration.protocol,
        "n_calibration": calibration.n,
        "q_hat": calibration.q_hat,
        "n_test_pairs": n,
        "coverage": cov,
        "coverage_se": se,
        "filter_report_all_pairs": dict(report),
    }


def score_command(
    bundle: Path, data: Path, fold_name: str, k: int, seed: int, out: Path | None, scores_out: Path | None
) -> dict[str, Any]:
    ds = load_dataset(data, (fold_name,))
    fold = ds.folds[fold_name]
    scored = score_fold(bundle, fold, k, seed)
    result: dict[str, Any] = {"bundle": str(bundle), "fold": fold_name, "k": k, "seed": seed}
    result.update(fold_metrics(scored["s"], fold))
    cal_path = bundle / "calibration.json"
    if cal_path.is_file():
        cal = ob.conformal.Calibration.read(cal_path)
        result["conformal"] = coverage_metrics(cal, scored["s"], fold, seed + 1)
    if scores_out is not None:
        np.savez(scores_out, s=scored["s"], v=scored["v"], mu=scored["mu"], logvar=scored["logvar"])
    cleaned: dict[str, Any] = clean(result)
    if out is not None:
        out.write_text(jsonfloat.dumps(cleaned, indent=2) + "\n")
    return cleaned


def baseline_scores(kind: str, train: Fold, fold: Fold, seed: int) -> npt.NDArray[np.float64]:
    """The floor baselines of the paper: ``random`` (s ~ U(0, 1), seeded) and ``majority``
    (the training fold's weighted success rate for every pair)."""
    if kind == "random":
        return np.random.default_rng(seed).random((fold.n_scenes, fold.n_cand))
    if kind == "majority":
        w = np.where(train.executable, train.weight, 0.0)
        rate = float((w * train.success).sum() / w.sum())
        return np.full((fold.n_scenes, fold.n_cand), rate)
    raise ValueError(f"baseline must be 'random' or 'majority', got {kind!r}")
