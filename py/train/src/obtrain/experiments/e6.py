"""E6: active perception with independent scoring (paper sec. E6; protocol in docs/sensing.md).

On the test fold of a MuJoCo corpus (its stored ring views, rendered from the
true state) or of the ring oracle (its V vector views) with a trained bundle:

- first view = ring camera ``first_view`` (0); ``U_1 = U(o_0)`` per scene; the
  look-ahead ``o_0 ∪ o_b`` for every b is re-encoded by the bundle's encoder
  (:func:`obtrain.sensing.lookahead_fold`: the stacked views with
  :func:`obtrain.encoder.view_set_mask`, the masked mean over distinct views
  that the closed loop uses too); U and IG_true through the Rust head
  with K = ``e6_k`` (32, the node's K) latent samples;
- two Monte-Carlo draws per scene i (evaluation seed ``latent_seed``): the
  selection draw on ChaCha stream 2 i and the independent scoring draw on
  stream 2 i + 1 (:mod:`obtrain.sensing`);
- a random second view ``b_r``, uniform over the ring views other than the
  first (``numpy.random.default_rng(SeedSequence([random_seed, 6]))``, one
  integer per scene in scene order), and the chosen view
  ``b* = argmax_b alpha_omega(mu, logvar, b)`` (Rust ``Acquisition``, ties to
  the smallest b) on the latent of ``o_0``;
- the reductions ``1 - sum_i U(o_0 ∪ o_b_i) / sum_i U_1`` (ratio of means),
  scored on the scoring draw, each with a scene-clustered bootstrap interval
  (:func:`obtrain.experiments.common.estimate`; ``bootstrap`` resamples, seed
  from ``bootstrap_seed`` and the statistic's label); also the expected
  reduction of a uniformly random other view (the mean over those views);
- re-fusing the current view with itself (``o_0 ∪ o_0``, which the view-set
  mask makes ``o_0``): its reduction must be 0 within its interval, and the
  share of scenes whose chosen view is the current one;
- the oracle ``argmax_b IG_true`` on the selection draw, scored on the scoring
  draw, and the inflation that reusing the selection draw gives (in reduction
  and in U units);
- on the ring oracle (``obsim synthetic --views V``, docs/sim.md), where the Bayes
  posterior of the state given any view set is closed form: the same view
  choices scored by the posterior ambiguity U* (:func:`bayes_reference`), the
  Bayes-best view, and the agreement of the model's IG_true with IG*;
- replicated Monte Carlo (``e6_replicates``, 8): the same selection/scoring
  pair of draws with the seeds ``latent_seed + r``, r = 0..R-1 (r = 0 is the
  primary draw above), the reductions and the per-scene IG inflation averaged
  over the replicates, with their spread (sd over replicates).

The encoder should be trained with ``[train] view_subsets = "random"``
(docs/training.md): only then are the 1- and 2-view sets E6 encodes inside
its training distribution. The results record the bundle's training rule
(``encoder.json`` ``training_view_subsets``; "fixed" for bundles written
before the option existed) under ``encoder_training_view_subsets``.

When the bundle lacks the acquisition files, E6 trains them
(:func:`obtrain.acquisition.train_and_export`, config ``acquisition_config`` or
the defaults) on the corpus's training fold into a copy of the bundle under
``out/_cache`` and says so in the results. With ``synthetic_data`` and
``synthetic_run`` the probe-update evaluation on the synthetic oracle
(:mod:`obtrain.experiments.probe`) is added under ``probe_update``.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

import outcome_bottleneck as ob
from obtrain.acquisition import ACQ_SPEC, load_acquisition_config, train_and_export
from obtrain.data import Fold
from obtrain.encoder import load_encoder
from obtrain.experiments.common import (
    EvalConfig,
    ExperimentInputError,
    corpus_info,
    dataset,
    estimate,
    figure_path,
    pyplot,
    resolve_bundle,
    write_results,
)
from obtrain.sensing import SCORING_DRAW, SELECTION_DRAW, Lookahead, fold_ambiguities, ig_true, lookahead_fold

EXPERIMENT = "E6"
F64 = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
#: SeedSequence entry of the random second view (after the evaluation's ``random_seed``).
RANDOM_VIEW_STREAM = 6
#: The Bayes reference on the ring oracle: common standard normals per view set, and their stream
#: (after the evaluation's ``latent_seed``).
BAYES_SAMPLES, BAYES_STREAM = 512, 66


def acquisition_bundle(bundle: Path, data: Path, out: Path, cfg: EvalConfig) -> tuple[Path, dict[str, Any]]:
    """The bundle itself when it holds the acquisition files, else a copy with alpha_omega trained
    on the corpus's training fold (``out/_cache/e6-bundle-<hash>``)."""
    if (bundle / ACQ_SPEC).is_file():
        return bundle, {"trained_by_e6": False}
    cfg_path = cfg.extra.get("acquisition_config")
    acq_cfg = load_acquisition_config(Path(cfg_path) if cfg_path else None)
    tag = hashlib.sha256(f"{bundle.resolve()}|{data.resolve()}|{acq_cfg.to_dict()}".encode()).hexdigest()[:12]
    copy = out / "_cache" / f"e6-bundle-{tag}"
    if not (copy / ACQ_SPEC).is_file():
        if copy.exists():
            shutil.rmtree(copy)
        shutil.copytree(bundle, copy)
        report = train_and_export(copy, data, acq_cfg).report
    else:
        report = {"config": acq_cfg.to_dict(), "reused": str(copy)}
    return copy, {"trained_by_e6": True, "bundle": str(copy), **report}


def encoder_training(bundle: Path) -> dict[str, Any]:
    """The bundle encoder's ``[train] view_subsets`` rule ("fixed" for bundles written before the
    option) and its fusion, from one read of ``encoder.json``."""
    spec = json.loads((bundle / "encoder.json").read_text())
    return {
        "encoder_training_view_subsets": str(spec.get("training_view_subsets", "fixed")),
        "encoder_fusion": spec.get("fusion"),
    }


def random_views(n_scenes: int, n_views: int, first: int, seed: int) -> IntArray:
    """One uniformly random ring view per scene, never the first view (seeded, scene order)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, RANDOM_VIEW_STREAM]))
    r = rng.integers(0, n_views - 1, size=n_scenes)
    out: IntArray = (r + (r >= first)).astype(np.int64)
    return out


def reduction(u_first: F64, u_fused: F64) -> float:
    """1 - sum U(o_0 ∪ o_b) / sum U(o_0): the ratio of means over scenes."""
    den = float(np.sum(u_first))
    return 1.0 - float(np.sum(u_fused)) / den if den > 0 else float("nan")


def reduction_estimate(u_first: F64, u_fused: F64, cfg: EvalConfig, label: str) -> dict[str, Any]:
    def stat(idx: IntArray) -> float:
        return reduction(u_first[idx], u_fused[idx])

    return estimate(reduction(u_first, u_fused), stat, u_first.size, cfg, label, u_first.size)


def mean_estimate(x: F64, cfg: EvalConfig, label: str) -> dict[str, Any]:
    def stat(idx: IntArray) -> float:
        return float(np.mean(x[idx]))

    return estimate(float(np.mean(x)), stat, x.size, cfg, label, x.size)


def active_perception(bundle: Path, data: Path, cfg: EvalConfig, fold_name: str = "test") -> dict[str, Any]:
    """The E6 statistics of one corpus fold (see the module docstring)."""
    k = int(cfg.extra.get("e6_k", 32))
    first = int(cfg.extra.get("first_view", 0))
    seed = cfg.latent_seed
    ds = dataset(data)
    fold = ds.folds[fold_name]
    if fold.n_views < 2:
        raise ExperimentInputError(
            f"{data}: E6 needs ring views (a MuJoCo corpus or the ring oracle), fold {fold_name!r} "
            "holds one view per scene"
        )
    encoder, head, acq = load_encoder(bundle), ob.Head.load(bundle), ob.Acquisition.load(bundle)
    n_v = fold.n_views
    if acq.n_viewpoints != n_v:
        raise ExperimentInputError(
            f"{bundle / ACQ_SPEC}: n_viewpoints {acq.n_viewpoints} but {data} has {n_v} ring views"
        )
    la = lookahead_fold(encoder, fold, first)
    u0_sel, u_sel = fold_ambiguities(head, la, fold.actions, k, seed, SELECTION_DRAW)
    u0_sc, u_sc = fold_ambiguities(head, la, fold.actions, k, seed, SCORING_DRAW)
    ig_sel, ig_sc = ig_true(u0_sel, u_sel), ig_true(u0_sc, u_sc)
    n = fold.n_scenes
    rows = np.arange(n)
    alpha = np.stack([np.asarray(acq.scores(la.mu0[i], la.logvar0[i]), dtype=np.float64) for i in rows])
    b_star = np.array([acq.best_viewpoint(la.mu0[i], la.logvar0[i]) for i in rows], dtype=np.int64)
    b_rand = random_views(n, n_v, first, cfg.random_seed)
    b_oracle = np.argmax(ig_sel, axis=1)
    others = [b for b in range(n_v) if b != first]
    label = f"{EXPERIMENT}/{fold_name}"

    def fused(u: F64, b: IntArray) -> F64:
        out: F64 = u[rows, b]
        return out

    reductions = {
        "random_view": reduction_estimate(u0_sc, fused(u_sc, b_rand), cfg, f"{label}/random"),
        "any_other_view_expected": reduction_estimate(
            u0_sc, u_sc[:, others].mean(axis=1), cfg, f"{label}/any_other"
        ),
        "chosen_view": reduction_estimate(u0_sc, fused(u_sc, b_star), cfg, f"{label}/chosen"),
        "oracle_view_independent": reduction_estimate(u0_sc, fused(u_sc, b_oracle), cfg, f"{label}/oracle"),
        "refuse_current_view": reduction_estimate(u0_sc, u_sc[:, first], cfg, f"{label}/refuse"),
        "oracle_view_reusing_selection_draw": reduction_estimate(
            u0_sel, fused(u_sel, b_oracle), cfg, f"{label}/oracle_reuse"
        ),
    }
    reuse, indep = (
        reductions[n]["value"] for n in ("oracle_view_reusing_selection_draw", "oracle_view_independent")
    )
    inflation_red = reuse - indep if reuse is not None and indep is not None else None
    inflation_ig = fused(ig_sel, b_oracle) - fused(ig_sc, b_oracle)
    chosen_minus_random = fused(ig_sc, b_star) - fused(ig_sc, b_rand)
    replicated = replicate_draws(
        head, la, fold.actions, k, seed, b_star, b_rand, first, int(cfg.extra.get("e6_replicates", 8))
    )
    bayes = bayes_reference(ds.manifest, fold, first, b_rand, b_star, b_oracle, ig_sc, cfg, label)
    # alpha_omega against the scoring draw's IG_true on this fold (held-out scenes).
    err = alpha - ig_sc
    var = float(np.var(ig_sc))
    corr = float(np.corrcoef(alpha.ravel(), ig_sc.ravel())[0, 1]) if np.std(alpha) > 0 and var > 0 else None
    return {
        "fold": fold_name,
        "n_scenes": n,
        "n_viewpoints": n_v,
        "first_view": first,
        "k": k,
        "latent_seed": seed,
        "u_first": {
            "mean_scoring_draw": float(u0_sc.mean()),
            "mean_selection_draw": float(u0_sel.mean()),
            "median_scoring_draw": float(np.median(u0_sc)),
        },
        "reductions": reductions,
        "inflation": {
            "reduction_units": inflation_red,
            "ig_u_units": mean_estimate(inflation_ig, cfg, f"{label}/inflation_ig"),
            "selection_draw_fused_u_bias": float(np.mean(fused(u_sc, b_oracle) - fused(u_sel, b_oracle))),
        },
        "replicated": replicated,
        "chosen_minus_random_ig": mean_estimate(chosen_minus_random, cfg, f"{label}/chosen_minus_random"),
        "ig_scoring_draw": {
            "mean_per_viewpoint": ig_sc.mean(axis=0).tolist(),
            "negative_fraction_other_views": float(np.mean(ig_sc[:, others] < 0)),
            "first_view_max_abs": float(np.max(np.abs(ig_sc[:, first]))),
        },
        "views_chosen": {
            "chosen_histogram": np.bincount(b_star, minlength=n_v).tolist(),
            "oracle_histogram": np.bincount(b_oracle, minlength=n_v).tolist(),
            "random_histogram": np.bincount(b_rand, minlength=n_v).tolist(),
            "chosen_equals_oracle": float(np.mean(b_star == b_oracle)),
            "chosen_is_current_view": float(np.mean(b_star == first)),
        },
        "bayes_reference": bayes,
        "alpha_omega_held_out": {
            "mse": float(np.mean(err**2)),
            "r2": 1.0 - float(np.mean(err**2)) / var if var > 0 else None,
            "pearson": corr,
        },
    }


def bayes_reference(
    manifest: dict[str, Any],
    fold: Fold,
    first: int,
    b_rand: IntArray,
    b_star: IntArray,
    b_model_oracle: IntArray,
    ig_model: F64,
    cfg: EvalConfig,
    label: str,
) -> dict[str, Any] | None:
    """On the ring oracle (``obsim synthetic --views V``, manifest ``observation.model = "ring"``):
    the same view choices scored by the Bayes posterior ambiguity U* (closed-form Gaussian
    posterior, :func:`obsim.synthetic.bayes_ambiguities` with ``BAYES_SAMPLES`` common normals
    from ``default_rng(SeedSequence([latent_seed, BAYES_STREAM]))``), the Bayes-best view
    ``argmax_b IG*`` (ties to the smallest b) and how the model's IG_true (scoring draw) agrees
    with IG*. None on any other corpus."""
    obs_model = manifest.get("observation")
    if not isinstance(obs_model, dict) or obs_model.get("model") != "ring" or fold.obs is None:
        return None
    from obsim.synthetic import bayes_ambiguities, ring_matrices, ring_posterior

    seeds = manifest.get("seeds")
    seed_obs = int(seeds.get("observation_matrix", 0)) if isinstance(seeds, dict) else 0
    n, n_v = fold.n_scenes, fold.n_views
    mats = ring_matrices(n_v, seed_obs)
    eps = np.random.default_rng(np.random.SeedSequence([cfg.latent_seed, BAYES_STREAM])).standard_normal(
        (BAYES_SAMPLES, mats.shape[2])
    )
    obs = fold.obs.astype(np.float64)

    def u_star(sets: npt.NDArray[np.bool_]) -> F64:
        out = np.empty(n)
        for start in range(0, n, 256):
            sl = slice(start, min(n, start + 256))
            mean, cov = ring_posterior(obs[sl], sets[sl], mats)
            out[sl] = bayes_ambiguities(mean, cov, fold.actions[sl].astype(np.float64), eps)
        return out

    base = np.zeros((n, n_v), dtype=bool)
    base[:, first] = True
    u0 = u_star(base)
    u = np.empty((n, n_v))
    for b in range(n_v):
        sets = base.copy()
        sets[:, b] = True
        u[:, b] = u_star(sets)
    u_all = u_star(np.ones((n, n_v), dtype=bool))
    ig = u0[:, None] - u
    b_bayes = np.argmax(ig, axis=1)
    rows = np.arange(n)
    others = [b for b in range(n_v) if b != first]
    lab = f"{label}/bayes"
    pick = {"random_view": b_rand, "chosen_view": b_star, "model_oracle_view": b_model_oracle}
    reductions = {name: reduction_estimate(u0, u[rows, b], cfg, f"{lab}/{name}") for name, b in pick.items()}
    reductions["bayes_best_view"] = reduction_estimate(u0, u[rows, b_bayes], cfg, f"{lab}/best")
    reductions["any_other_view_expected"] = reduction_estimate(
        u0, u[:, others].mean(axis=1), cfg, f"{lab}/any_other"
    )
    reductions["all_views"] = reduction_estimate(u0, u_all, cfg, f"{lab}/all")
    m, s = ig_model[:, others].ravel(), ig[:, others].ravel()
    best_gain = float(np.sum(ig[rows, b_bayes]))
    return {
        "samples": BAYES_SAMPLES,
        "observation": obs_model,
        "u_first_mean": float(u0.mean()),
        "reductions": reductions,
        "bayes_best_histogram": np.bincount(b_bayes, minlength=n_v).tolist(),
        "chosen_equals_bayes_best": float(np.mean(b_star == b_bayes)),
        "chosen_share_of_best_gain": float(np.sum(ig[rows, b_star])) / best_gain if best_gain > 0 else None,
        "model_vs_bayes_ig_pearson": float(np.corrcoef(m, s)[0, 1])
        if np.std(m) > 0 and np.std(s) > 0
        else None,
        "model_vs_bayes_ig_spearman": _spearman(m, s),
    }


def _spearman(x: F64, y: F64) -> float | None:
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1]) if np.std(rx) > 0 and np.std(ry) > 0 else None


def replicate_draws(
    head: ob.Head,
    la: Lookahead,
    actions: npt.NDArray[np.float32],
    k: int,
    seed: int,
    b_star: IntArray,
    b_rand: IntArray,
    first: int,
    replicates: int,
) -> dict[str, Any]:
    """Reductions and oracle inflation over ``replicates`` independent (selection, scoring) draw pairs
    (seeds ``seed + r``); mean and sd over the replicates."""
    if replicates < 1:
        return {"replicates": 0}
    rows = np.arange(la.n_scenes)
    others = [b for b in range(la.n_viewpoints) if b != first]
    stats: dict[str, list[float]] = {
        k_: [] for k_ in ("random_view", "any_other_view_expected", "chosen_view", "oracle_view_independent")
    }
    stats.update(oracle_view_reusing_selection_draw=[], inflation_ig_u_units=[], inflation_reduction_units=[])
    for r in range(replicates):
        u0_s, u_s = fold_ambiguities(head, la, actions, k, seed + r, SELECTION_DRAW)
        u0_c, u_c = fold_ambiguities(head, la, actions, k, seed + r, SCORING_DRAW)
        b_o = np.argmax(ig_true(u0_s, u_s), axis=1)
        stats["random_view"].append(reduction(u0_c, u_c[rows, b_rand]))
        stats["any_other_view_expected"].append(reduction(u0_c, u_c[:, others].mean(axis=1)))
        stats["chosen_view"].append(reduction(u0_c, u_c[rows, b_star]))
        stats["oracle_view_independent"].append(reduction(u0_c, u_c[rows, b_o]))
        stats["oracle_view_reusing_selection_draw"].append(reduction(u0_s, u_s[rows, b_o]))
        stats["inflation_reduction_units"].append(
            stats["oracle_view_reusing_selection_draw"][-1] - stats["oracle_view_independent"][-1]
        )
        ig_s, ig_c = ig_true(u0_s, u_s), ig_true(u0_c, u_c)
        stats["inflation_ig_u_units"].append(float(np.mean(ig_s[rows, b_o] - ig_c[rows, b_o])))
    out: dict[str, Any] = {"replicates": replicates, "seeds": [seed + r for r in range(replicates)]}
    for name, vals in stats.items():
        v = np.asarray(vals)
        out[name] = {
            "mean": float(v.mean()),
            "sd": float(v.std(ddof=1)) if v.size > 1 else None,
            "values": vals,
        }
    return out


def _figure(res: dict[str, Any], out: Path) -> str:
    plt = pyplot()
    names = ["random_view", "any_other_view_expected", "chosen_view", "oracle_view_independent"]
    labels = ["random", "any other\n(expected)", "chosen\n(alpha)", "oracle\n(indep.)"]
    vals = [res["reductions"][n]["value"] or 0.0 for n in names]
    cis = [res["reductions"][n]["ci95"] or [v, v] for n, v in zip(names, vals, strict=True)]
    lo = [v - c[0] for v, c in zip(vals, cis, strict=True)]
    hi = [c[1] - v for v, c in zip(vals, cis, strict=True)]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.bar(labels, [100 * v for v in vals], yerr=[[100 * x for x in lo], [100 * x for x in hi]], capsize=4)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_ylabel("reduction of U by a second view (%)")
    ax.set_title(f"E6, {res['n_scenes']} test scenes, scoring draw")
    fig.tight_layout()
    path = figure_path(out, "e6_reductions")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    bundle = resolve_bundle(run_dir, out / "_cache")
    bundle, acq_info = acquisition_bundle(bundle, data, out, cfg)
    res = active_perception(bundle, data, cfg)
    figures = [_figure(res, out)]
    probe: dict[str, Any] | None = None
    if cfg.synthetic_data is not None and cfg.synthetic_run is not None:
        from obtrain.experiments.probe import probe_update

        probe = probe_update(resolve_bundle(cfg.synthetic_run, out / "_cache"), cfg.synthetic_data, out, cfg)
    result = {
        "title": "Active perception with independent scoring, and the probe update on the synthetic oracle",
        "paper": {"tables": [], "figures": [], "section": "sec:active-results"},
        "protocol": __doc__,
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "bundle": str(bundle),
        "config": cfg.to_dict(),
        "acquisition": acq_info,
        **encoder_training(bundle),
        "active_perception": res,
        "probe_update": probe,
        "probe_unavailable": None if probe is not None else "no synthetic_data/synthetic_run given",
        "paper_values": {"random_view_reduction": 0.138, "chosen_view_reduction": 0.167},
        "figures": figures,
    }
    return write_results(out, EXPERIMENT, result)
