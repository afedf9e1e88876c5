"""E1: does reconstructed-geometry quality predict the lift? (Table proxy, Figs.
geosplit and perobject.)

On the test fold, every method scores the same candidates: ours (the bundle's
mixture s through the Rust head), the analytic Ferrari-Canny epsilon on the
fitted box in three columns: the paper's support-function epsilon on the true
state (recomputed by the wrench crate from the fold's state and actions; a miss
scores 0, as the dataset's ``margin``), the same on the *reconstructed* state
(nominal friction, the box centre as centre of mass: what a perception
pipeline knows), and the exact L1 inradius of the wrench hull (qhull, offline,
on a seeded subsample of :data:`EXACT_SCENES` test scenes); random and majority
(:func:`obtrain.score.baseline_scores`) and, when the study trained it, the
privileged-state MLP (variant run ``privileged-state``). Each gets pooled and
within-scene AUC, best-threshold accuracy and top-1 success with
scene-clustered intervals, overall and split into single-box and curved objects,
and again restricted to the candidates whose pads touch the fitted box (the
analytic tier's miss code 0), which separates the proxy's error from missing the
box; per-object base rates and AUCs feed Fig. perobject.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from obtrain.experiments.common import (
    F64,
    EvalConfig,
    ExperimentInputError,
    corpus_info,
    dataset,
    exact_l1_inradius,
    ferrari_canny,
    figure_path,
    method_report,
    objects_table,
    pyplot,
    resolve_bundle,
    scores,
    single_box_mask,
    touches_box,
    variant_run,
    write_results,
)
from obtrain.metrics import pooled_auc, within_scene_auc
from obtrain.score import baseline_scores

EXPERIMENT = "E1"
FIGURES = ("geosplit", "perobject")
EXACT_SCENES = 40
"""Test scenes (drawn with ``random_seed``) on which the exact L1 inradius is computed."""


def method_scores(run: Path, data: Path, out: Path, cfg: EvalConfig) -> dict[str, F64]:
    """Test-fold scores of every E1 method, keyed by method name (shared with E2)."""
    ds = dataset(data)
    if ds.folds["test"].state.shape[1] != 14:
        raise ExperimentInputError(f"{data}: E1 needs a MuJoCo corpus (14-D state for the analytic tier)")
    bundle = resolve_bundle(run, out / "_cache")
    fold, s, _ = scores(bundle, data, "test", cfg)
    fc, _ = ferrari_canny(fold)
    fc_rec, _ = ferrari_canny(fold, reconstructed=True)
    got: dict[str, F64] = {
        "ours": s,
        "ferrari_canny": fc,
        "ferrari_canny_reconstructed": fc_rec,
        "random": baseline_scores("random", ds.folds["train"], fold, cfg.random_seed),
        "majority": baseline_scores("majority", ds.folds["train"], fold, cfg.random_seed),
    }
    if cfg.runs_dir is not None:
        priv = resolve_bundle(variant_run(cfg, "privileged-state"), out / "_cache")
        got["privileged_state"] = scores(priv, data, "test", cfg)[1]
    return got


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    ds = dataset(data)
    fold = ds.folds["test"]
    methods = method_scores(run_dir, data, out, cfg)
    _, fc_diff = ferrari_canny(fold)
    box = single_box_mask(fold, ds)
    groups = {
        "all": np.arange(fold.n_scenes),
        "single_box": np.flatnonzero(box),
        "curved": np.flatnonzero(~box),
    }
    sub = {g: fold.select(idx) for g, idx in groups.items()}
    touch = touches_box(fold)
    touching = replace(fold, executable=fold.executable & touch)
    sub_touch = {g: touching.select(idx) for g, idx in groups.items()}
    reports: dict[str, dict[str, Any]] = {}
    reports_touch: dict[str, dict[str, Any]] = {}
    for name, s in methods.items():
        reports[name] = {
            g: method_report(s[idx], sub[g], cfg, f"{EXPERIMENT}/{name}/{g}") for g, idx in groups.items()
        }
        reports_touch[name] = {
            g: method_report(s[idx], sub_touch[g], cfg, f"{EXPERIMENT}/{name}/{g}/touching")
            for g, idx in groups.items()
        }

    rng = np.random.default_rng(cfg.random_seed)
    exact_idx = np.sort(rng.choice(fold.n_scenes, size=min(EXACT_SCENES, fold.n_scenes), replace=False))
    exact_fold = fold.select(exact_idx)
    exact_scores = {
        name: methods[name][exact_idx] for name in ("ours", "ferrari_canny", "ferrari_canny_reconstructed")
    }
    exact_scores["exact_l1_inradius"] = exact_l1_inradius(fold, exact_idx)
    exact = {
        "n_scenes": int(exact_idx.size),
        "n_executable_pairs": int(exact_fold.executable.sum()),
        "scene_seed": cfg.random_seed,
        "methods": {
            name: method_report(sc, exact_fold, cfg, f"{EXPERIMENT}/{name}/exact-subsample")
            for name, sc in exact_scores.items()
        },
        "rank_correlation_support_vs_exact": _spearman(
            exact_scores["ferrari_canny"][exact_fold.executable],
            exact_scores["exact_l1_inradius"][exact_fold.executable],
        ),
    }

    per_object: list[dict[str, Any]] = []
    for obj in objects_table(ds):
        idx = np.flatnonzero(fold.object_id == int(obj["id"]))
        f = fold.select(idx)
        row: dict[str, Any] = {
            "id": int(obj["id"]),
            "name": str(obj["name"]),
            "single_box": bool(obj.get("single_box", False)),
            "n_scenes": int(idx.size),
            "n_executable_pairs": int(f.executable.sum()),
            "base_rate": float(f.success[f.executable].mean()) if f.executable.any() else None,
        }
        for name in ("ours", "ferrari_canny"):
            s = methods[name][idx]
            row[f"{name}_pooled_auc"] = pooled_auc(s, f.success, f.executable) if idx.size else None
            row[f"{name}_within_auc"], row[f"{name}_within_scenes"] = (
                within_scene_auc(s, f.success, f.executable) if idx.size else (None, 0)
            )
        per_object.append(row)

    _geosplit(out, reports)
    _perobject(out, per_object)
    result = {
        "title": "Predictive validity against the realized lift (proxy vs outcome-trained)",
        "paper": {"tables": ["tab:proxy"], "figures": ["fig:geosplit", "fig:perobject"]},
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "fold": "test",
        "config": cfg.to_dict(),
        "n_scenes": fold.n_scenes,
        "n_executable_pairs": int(fold.executable.sum()),
        "base_success_rate": float(fold.success[fold.executable].mean()),
        "ferrari_canny_vs_dataset_margin_max_abs_diff": fc_diff,
        "methods": reports,
        "touching_pairs": int((fold.executable & touch).sum()),
        "methods_touching": reports_touch,
        "exact_subsample": exact,
        "per_object": per_object,
        "figures": [f"{name}.png" for name in FIGURES],
    }
    return write_results(out, EXPERIMENT, result)


def _spearman(a: F64, b: F64) -> float | None:
    from scipy.stats import spearmanr

    if a.size < 3 or np.std(a) == 0 or np.std(b) == 0:
        return None
    return float(spearmanr(a, b).statistic)


def _err(est: dict[str, Any]) -> tuple[float, float, float]:
    v = est["value"] if est["value"] is not None else np.nan
    ci = est["ci95"]
    if ci is None or not np.isfinite(v):
        return v, 0.0, 0.0
    return v, max(v - ci[0], 0.0), max(ci[1] - v, 0.0)


def _geosplit(out: Path, reports: dict[str, dict[str, Any]]) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4), sharey=True)
    names = [n for n in ("ferrari_canny", "ours", "privileged_state") if n in reports]
    for ax, metric in zip(axes, ("pooled_auc", "within_auc"), strict=True):
        width = 0.8 / len(names)
        for j, name in enumerate(names):
            vals = [_err(reports[name][g][metric]) for g in ("single_box", "curved")]
            x = np.arange(2) + (j - (len(names) - 1) / 2) * width
            ax.bar(
                x,
                [v[0] for v in vals],
                width,
                yerr=np.array([[v[1] for v in vals], [v[2] for v in vals]]),
                capsize=3,
                label=name.replace("_", " "),
            )
        ax.axhline(0.5, color="k", lw=0.8, ls="--")
        ax.set_xticks(np.arange(2), ["single box", "curved"])
        ax.set_title(metric.replace("_", " ").replace("auc", "AUC"))
        ax.set_ylim(0, 1)
    axes[0].set_ylabel("AUC (95% scene bootstrap)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(figure_path(out, "geosplit"), dpi=120)
    plt.close(fig)


def _perobject(out: Path, rows: list[dict[str, Any]]) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.6))
    x = np.arange(len(rows))
    base = [r["base_rate"] if r["base_rate"] is not None else np.nan for r in rows]
    ax.bar(x, base, color="0.8", label="base success rate")
    for key, marker in (
        ("ours_pooled_auc", "o"),
        ("ours_within_auc", "s"),
        ("ferrari_canny_within_auc", "x"),
    ):
        vals = [r[key] if r[key] is not None else np.nan for r in rows]
        ax.plot(x, vals, marker, label=key.replace("_", " "))
    ax.axhline(0.5, color="k", lw=0.8, ls="--")
    ax.set_xticks(x, [r["name"] for r in rows], rotation=60, ha="right", fontsize=7)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(figure_path(out, "perobject"), dpi=120)
    plt.close(fig)
