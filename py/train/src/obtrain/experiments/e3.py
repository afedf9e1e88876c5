"""E3: pairwise filtering and coverage diagnostics (Table coverage, Fig. coverage,
Table drift), every conformal step through ``outcome_bottleneck.conformal``.

- Synthetic oracle (``synthetic_data`` + ``synthetic_run``): for each alpha of
  ``synthetic_alphas`` (targets 0.98/0.95/0.90/0.80/0.70), one-per-scene
  calibration on the cal fold (crate choice, seed ``cal_choice_seed``) and
  coverage of one seeded candidate per test scene (``test_choice_seed``): the
  setting of Theorem "Marginal pairwise coverage". Beside it, the selected-action
  calibrator: the rate of test scenes in which the system acts (some candidate
  accepted) and the executed candidate (argmax of ``s - lambda v`` over the
  accepted set) fails, against alpha.
- Corpus (``data``): at each alpha of ``alphas`` the all-pairs calibration (the
  paper's descriptive table: pairwise coverage, singleton precision, abstention,
  retained fraction over all test pairs), the one-per-scene calibration
  (theorem setting; coverage on one seeded candidate per test scene) and the
  selected-action calibrator.
- Drift (Table drift): the corpus test pairs streamed sorted by object id, the
  fixed all-pairs ``q_hat`` at ``drift_alpha`` against anchored ACI
  (``gamma``); marginal coverage, worst ``W``-decision window
  (``W = min(drift_window, n // 4)``, stated), worst object segment and
  per-object dispersion (population std). Full feedback: every decision is
  labelled.

Intervals: scene-clustered bootstrap over test scenes with the calibration held
fixed (see :mod:`obtrain.experiments.common`).

Calibration size: the crate needs ``n >= ceil(1/alpha - 1)`` calibration scores. Before
anything is scored, :func:`check_calibration_size` counts the executable pairs of the
corpus cal fold (all-pairs, at the smallest of ``alphas`` and ``drift_alpha``) and the
executable one-per-scene choices of the synthetic cal fold (at the smallest
``synthetic_alphas``) and raises :class:`CalibrationFoldTooSmallError` naming the
dataset, fold, count and level when one is too small (a toy corpus). The corpus
one-per-scene and selected-action rows, which use fewer pairs, are reported as
``unavailable`` with the crate's message instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

import outcome_bottleneck.conformal as conf
from obtrain.calibrate import calibration_from_scores
from obtrain.data import Fold
from obtrain.experiments.common import (
    F64,
    EvalConfig,
    ExperimentInputError,
    corpus_info,
    dataset,
    figure_path,
    filter_report,
    pyplot,
    resolve_bundle,
    scene_mean_estimate,
    scores,
    write_results,
)
from obtrain.score import chosen_pairs, covered_pairs

EXPERIMENT = "E3"


class CalibrationFoldTooSmallError(ExperimentInputError):
    """A calibration fold holds fewer calibration pairs than the crate needs at a level."""

    def __init__(self, data: Path, fold: str, protocol: str, count: int, alpha: float) -> None:
        self.data, self.fold, self.protocol, self.count, self.alpha = data, fold, protocol, count, alpha
        self.needed = min_calibration(alpha)
        super().__init__(
            f"E3: the {fold!r} fold of {data} holds {count} {protocol} calibration pairs (executable); "
            f"conformal calibration at alpha = {alpha:g} needs at least ceil(1/alpha - 1) = {self.needed} "
            f"(generate a larger {fold} fold or drop alpha = {alpha:g} from the [eval] levels)"
        )


def min_calibration(alpha: float) -> int:
    """The crate's smallest calibration set at level ``alpha`` (``conformal::min_calibration_size``)."""
    return int(conf.min_calibration_size(alpha))


def check_calibration_size(data: Path, cfg: EvalConfig) -> None:
    """Raises :class:`CalibrationFoldTooSmallError` when a cal fold is too small (module docstring)."""
    cal = dataset(data).folds["cal"]
    n = int(cal.executable.sum())
    alpha = min((*cfg.alphas, cfg.drift_alpha))
    if n < min_calibration(alpha):
        raise CalibrationFoldTooSmallError(data, "cal", "all-pairs", n, alpha)
    if cfg.synthetic_data is not None and cfg.synthetic_run is not None and cfg.synthetic_alphas:
        syn = dataset(cfg.synthetic_data).folds["cal"]
        m = int(chosen_pairs(syn, cfg.cal_choice_seed)[0].size)
        a = min(cfg.synthetic_alphas)
        if m < min_calibration(a):
            raise CalibrationFoldTooSmallError(cfg.synthetic_data, "cal", "one-per-scene", m, a)


def _one_per_scene_coverage(
    cal: conf.Calibration, s: F64, fold: Fold, cfg: EvalConfig, label: str
) -> dict[str, Any]:
    scenes, covered = covered_pairs(cal.filter(), s, fold, cfg.test_choice_seed)
    per = np.full(fold.n_scenes, np.nan)
    per[scenes] = covered.astype(np.float64)
    est = scene_mean_estimate(per, cfg, label)
    est["value"] = conf.marginal_coverage(covered) if covered.size else None
    return est


def _selected_action(
    s: F64, v: F64, cal_fold: Fold, s_cal: F64, fold: Fold, alpha: float, cfg: EvalConfig, label: str
) -> dict[str, Any]:
    cal = calibration_from_scores(s_cal, cal_fold, alpha, "selected-action")
    filt = cal.filter()
    ex = fold.executable
    accept = np.stack([filt.accept_mask(np.where(ex[i], s[i], 0.0)) for i in range(fold.n_scenes)]) & ex
    acts: npt.NDArray[np.bool_] = np.asarray(accept.any(axis=1), dtype=bool)
    pick = np.argmax(np.where(accept, s - cfg.risk_lambda * v, -np.inf), axis=1)
    executed_fail: npt.NDArray[np.bool_] = acts & (fold.success[np.arange(fold.n_scenes), pick] == 0)
    some_fail: npt.NDArray[np.bool_] = (accept & (fold.success == 0)).any(axis=1)
    return {
        "q_hat": cal.q_hat,
        "n_calibration": cal.n,
        "act_rate": scene_mean_estimate(acts.astype(np.float64), cfg, f"{label}/act"),
        "executed_failure_rate": scene_mean_estimate(
            executed_fail.astype(np.float64), cfg, f"{label}/execfail"
        ),
        "accepted_failure_rate": scene_mean_estimate(some_fail.astype(np.float64), cfg, f"{label}/accfail"),
    }


def _synthetic(out: Path, cfg: EvalConfig) -> dict[str, Any] | None:
    if cfg.synthetic_data is None or cfg.synthetic_run is None:
        return None
    data = cfg.synthetic_data
    bundle = resolve_bundle(cfg.synthetic_run, out / "_cache")
    cal_fold, s_cal, _ = scores(bundle, data, "cal", cfg)
    fold, s, v = scores(bundle, data, "test", cfg)
    rows = []
    for alpha in cfg.synthetic_alphas:
        cal = calibration_from_scores(s_cal, cal_fold, alpha, "one-per-scene", cfg.cal_choice_seed)
        label = f"{EXPERIMENT}/synthetic/{alpha}"
        rows.append(
            {
                "alpha": alpha,
                "target": 1.0 - alpha,
                "n_calibration": cal.n,
                "q_hat": cal.q_hat,
                "coverage": _one_per_scene_coverage(cal, s, fold, cfg, label),
                "exact_k_over_n_plus_1": cal.rank / (cal.n + 1),
                "selected_action": _selected_action(s, v, cal_fold, s_cal, fold, alpha, cfg, f"{label}/sel"),
            }
        )
    return {"corpus": corpus_info(data), "run": str(cfg.synthetic_run), "levels": rows}


def _corpus(s: F64, v: F64, cal_fold: Fold, s_cal: F64, fold: Fold, cfg: EvalConfig) -> list[dict[str, Any]]:
    rows = []
    for alpha in cfg.alphas:
        label = f"{EXPERIMENT}/corpus/{alpha}"
        allp = calibration_from_scores(s_cal, cal_fold, alpha, "all-pairs")
        row: dict[str, Any] = {
            "alpha": alpha,
            "target": 1.0 - alpha,
            "all_pairs": {
                "n_calibration": allp.n,
                "q_hat": allp.q_hat,
                **filter_report(allp.filter(), s, fold, cfg, f"{label}/all"),
            },
        }
        try:
            one = calibration_from_scores(s_cal, cal_fold, alpha, "one-per-scene", cfg.cal_choice_seed)
            row["one_per_scene"] = {
                "n_calibration": one.n,
                "q_hat": one.q_hat,
                "coverage": _one_per_scene_coverage(one, s, fold, cfg, f"{label}/one"),
            }
        except conf.CalibrationTooSmallError as exc:
            row["one_per_scene"] = {"unavailable": str(exc)}
        try:
            row["selected_action"] = _selected_action(s, v, cal_fold, s_cal, fold, alpha, cfg, f"{label}/sel")
        except conf.CalibrationTooSmallError as exc:
            row["selected_action"] = {"unavailable": str(exc)}
        rows.append(row)
    return rows


def _drift(s: F64, cal_fold: Fold, s_cal: F64, fold: Fold, cfg: EvalConfig) -> dict[str, Any]:
    ex = fold.executable
    scene_idx, cand_idx = np.nonzero(ex)
    obj = fold.object_id[scene_idx].astype(np.int64)
    order = np.argsort(obj, kind="stable")  # object-sorted, scene order kept within an object
    sc, ca, obj = scene_idx[order], cand_idx[order], obj[order]
    s_stream = s[sc, ca]
    y_stream = fold.success[sc, ca]
    unit = conf.scores(s_stream, y_stream)
    cal = calibration_from_scores(s_cal, cal_fold, cfg.drift_alpha, "all-pairs")
    filt = cal.filter()
    fixed = np.array([filt.covers(float(u)) for u in unit], dtype=bool)
    aci = conf.Aci(cal, cfg.gamma)
    aci_cov = np.empty_like(fixed)
    last: dict[str, Any] = {}
    for t in range(unit.size):
        step = aci.observe_pair(float(s_stream[t]), int(y_stream[t]))
        aci_cov[t] = not step["err"]
        last = dict(step)
    n = unit.size
    window = max(1, min(cfg.drift_window, n // 4))
    objects = np.unique(obj)

    def summary(covered: npt.NDArray[np.bool_]) -> dict[str, Any]:
        worst, start = conf.worst_window_coverage(covered, window)
        per_obj = {int(o): conf.marginal_coverage(covered[obj == o]) for o in objects}
        vals = np.array(list(per_obj.values()))
        return {
            "marginal": conf.marginal_coverage(covered),
            "worst_window": worst,
            "worst_window_start": start,
            "worst_object_segment": float(vals.min()),
            "worst_object": int(objects[int(np.argmin(vals))]),
            "per_object_std": float(vals.std()),
            "per_object": per_obj,
        }

    return {
        "n_decisions": int(n),
        "window": window,
        "alpha": cfg.drift_alpha,
        "gamma": cfg.gamma,
        "calibration": {"protocol": cal.protocol, "n": cal.n, "q_hat": cal.q_hat},
        "fixed": summary(fixed),
        "aci": {**summary(aci_cov), "final_alpha_t": aci.alpha_t, "final_anchor_gap": last.get("anchor_gap")},
        "trace": {"fixed": fixed, "aci": aci_cov, "object": obj},
    }


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    check_calibration_size(data, cfg)
    bundle = resolve_bundle(run_dir, out / "_cache")
    cal_fold, s_cal, _ = scores(bundle, data, "cal", cfg)
    fold, s, v = scores(bundle, data, "test", cfg)
    synthetic = _synthetic(out, cfg)
    corpus = _corpus(s, v, cal_fold, s_cal, fold, cfg)
    drift = _drift(s, cal_fold, s_cal, fold, cfg)
    _coverage_figure(out, synthetic, corpus)
    _drift_figure(out, drift)
    drift.pop("trace")
    result = {
        "title": "Pairwise filtering, coverage against target, and the object-sorted drift stream",
        "paper": {"tables": ["tab:coverage", "tab:drift"], "figures": ["fig:coverage"]},
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "config": cfg.to_dict(),
        "synthetic": synthetic,
        "synthetic_unavailable": None if synthetic is not None else "no synthetic_data/synthetic_run given",
        "levels": corpus,
        "drift": drift,
        "figures": ["coverage.png", "drift.png"],
    }
    return write_results(out, EXPERIMENT, result)


def _value(est: dict[str, Any]) -> tuple[float, float, float]:
    v = est["value"] if est.get("value") is not None else np.nan
    ci = est.get("ci95")
    if ci is None or not np.isfinite(v):
        return v, 0.0, 0.0
    return v, max(v - ci[0], 0.0), max(ci[1] - v, 0.0)


def _coverage_figure(out: Path, synthetic: dict[str, Any] | None, corpus: list[dict[str, Any]]) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for ax, title in zip(axes, ("synthetic oracle (one per scene)", "corpus"), strict=True):
        ax.plot([0.6, 1.0], [0.6, 1.0], "k--", lw=0.8)
        ax.set_xlabel("target coverage 1 - alpha")
        ax.set_title(title, fontsize=9)
    axes[0].set_ylabel("empirical coverage (95% bootstrap)")
    if synthetic is not None:
        vals = [_value(r["coverage"]) for r in synthetic["levels"]]
        axes[0].errorbar(
            [r["target"] for r in synthetic["levels"]],
            [x[0] for x in vals],
            yerr=np.array([[x[1] for x in vals], [x[2] for x in vals]]),
            fmt="o",
            capsize=3,
        )
    else:
        axes[0].text(0.8, 0.8, "no synthetic run", ha="center")
    t = [r["target"] for r in corpus]
    allp = [_value(r["all_pairs"]["pair_coverage"]) for r in corpus]
    axes[1].errorbar(
        t,
        [x[0] for x in allp],
        yerr=np.array([[x[1] for x in allp], [x[2] for x in allp]]),
        fmt="o",
        capsize=3,
        label="all pairs (descriptive)",
    )
    one = [
        _value(r["one_per_scene"]["coverage"]) if "coverage" in r["one_per_scene"] else (np.nan, 0.0, 0.0)
        for r in corpus
    ]
    axes[1].errorbar(
        np.array(t) + 0.005,
        [x[0] for x in one],
        yerr=np.array([[x[1] for x in one], [x[2] for x in one]]),
        fmt="s",
        capsize=3,
        label="one per scene",
    )
    axes[1].legend(fontsize=7)
    for ax in axes:
        ax.set_xlim(0.6, 1.0)
        ax.set_ylim(0.4, 1.02)
    fig.tight_layout()
    fig.savefig(figure_path(out, "coverage"), dpi=120)
    plt.close(fig)


def _drift_figure(out: Path, drift: dict[str, Any]) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    w = drift["window"]
    kernel = np.ones(w) / w
    for key in ("fixed", "aci"):
        cov = np.convolve(drift["trace"][key].astype(np.float64), kernel, mode="valid")
        ax.plot(np.arange(cov.size) + w, cov, lw=1, label=f"{key} (window {w})")
    ax.axhline(1 - drift["alpha"], color="k", lw=0.8, ls="--")
    obj = drift["trace"]["object"]
    for b in np.flatnonzero(np.diff(obj)) + 1:
        ax.axvline(b, color="0.85", lw=0.6)
    ax.set_xlabel("decision (sorted by object)")
    ax.set_ylabel("window coverage")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(figure_path(out, "drift"), dpi=120)
    plt.close(fig)
