"""Split-conformal calibration of a bundle (paper, "Pairwise Conformal Filtering").

All conformal logic is the Rust crate's (``outcome_bottleneck.conformal``); this
module scores the calibration fold through the deployed path
(:func:`obtrain.score.score_fold`) and hands the scores to the crate:

- ``one-per-scene`` (default): the crate's seeded outcome-independent choice of
  one candidate per scene (:func:`obtrain.score.chosen_pairs`, scenes whose
  choice is not executable are left out); the coverage theorem applies.
- ``all-pairs``: every executable pair; descriptive only (clustered scores).
- ``selected-action``: the crate's selected-action calibrator over whole scenes;
  non-executable candidates enter as s = 0 failures (conservative: they can
  only lower the per-scene maximum over failures when no other failure exists).

``calibration.json`` records the bundle hash (head + encoder files), and the
manifest is refreshed to include it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

import outcome_bottleneck as ob
import outcome_bottleneck.conformal
from obdata.bundle import bundle_hash, refresh_manifest
from obtrain.data import Fold, load_dataset
from obtrain.encoder import load_encoder
from obtrain.score import chosen_pairs, encode_fold, score_fold

PROTOCOLS = ("one-per-scene", "all-pairs", "selected-action")


def calibration_from_scores(
    s: npt.NDArray[np.floating], fold: Fold, alpha: float, protocol: str, seed: int = 0
) -> ob.conformal.Calibration:
    """The crate's calibration of the scores ``s`` (S, N_a) of a fold under a protocol
    (module docstring); ``seed`` is the one-per-scene choice seed."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    s = np.asarray(s, dtype=np.float64)
    conf = ob.conformal
    if protocol == "one-per-scene":
        scenes, cand = chosen_pairs(fold, seed)
        unit = conf.scores(s[scenes, cand], fold.success[scenes, cand])
        return conf.Calibration.from_scores("one-per-scene", unit, alpha)
    if protocol == "all-pairs":
        m = fold.executable
        return conf.Calibration.from_scores("all-pairs", conf.scores(s[m], fold.success[m]), alpha)
    s_sel = np.where(fold.executable, s, 0.0)
    y_sel = np.where(fold.executable, fold.success, 0).astype(np.uint8)
    return conf.Calibration.selected_action(s_sel, y_sel, alpha)


def calibrate_bundle(
    bundle: Path,
    data: Path,
    fold_name: str = "cal",
    alpha: float = 0.1,
    protocol: str = "one-per-scene",
    seed: int = 0,
    k: int = 8,
    views: str = "encoder",
) -> ob.conformal.Calibration:
    """Calibrates ``bundle`` on a fold of ``data``. ``views`` is the view set each calibration
    scene is encoded from: ``"encoder"`` (the encoder's training view set, all ring views for
    ``[model] views = 0``), an integer N (the first N ring views: the closed loop's ``--views``
    without sensing), or ``"policy"`` (:func:`obtrain.sensing.deployed_latents`: the first view,
    plus alpha_omega's viewpoint where U > tau_u, as the node with one sense step decides)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    ds = load_dataset(data, (fold_name,))
    fold = ds.folds[fold_name]
    latents = None
    if views == "policy":
        from obtrain.sensing import deployed_latents

        dep = deployed_latents(bundle, fold)
        latents = (dep.mu, dep.logvar)
    elif views != "encoder":
        try:
            n_views = int(views)
        except ValueError:
            raise ValueError(f"views must be 'encoder', 'policy' or a view count, got {views!r}") from None
        if not 1 <= n_views <= fold.n_views:
            raise ValueError(f"views must be in [1, {fold.n_views}], got {n_views}")
        latents = encode_fold(load_encoder(bundle), fold, views=n_views)
    s = score_fold(bundle, fold, k, seed, latents)["s"]
    cal = calibration_from_scores(s, fold, alpha, protocol, seed)
    cal = cal.with_bundle_hash(bundle_hash(bundle))
    cal.write(bundle / "calibration.json")
    refresh_manifest(bundle)
    return cal
