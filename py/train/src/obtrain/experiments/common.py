"""Shared pieces of the study (paper, "Evaluation Protocol"): the evaluation
configuration, bundle resolution and scoring through the deployed path
(:mod:`obtrain.score`, Rust head), the baselines on the same candidates,
scene-clustered bootstrap intervals, per-method metric reports, risk-coverage,
and the results-file writer.

Randomness (every draw is seeded; nothing depends on call order):

- latent noise: scene i of a fold uses the head's ChaCha20 stream ``(latent_seed, i)``
  (:func:`obtrain.score.score_fold`);
- one-per-scene candidate choice: the conformal crate's ChaCha8 choice with
  ``cal_choice_seed`` on the calibration fold and ``test_choice_seed`` on the test fold;
- the random baseline: ``numpy.random.default_rng(random_seed)`` (:func:`obtrain.score.baseline_scores`);
- bootstrap: ``numpy.random.default_rng(SeedSequence([bootstrap_seed, crc32(label)]))``
  where ``label`` names the statistic (e.g. ``"E1/ours/within_auc"``), so each
  interval is reproducible on its own.

Bootstrap intervals resample *test scenes* with replacement (the cluster: a
scene's candidates share the object, pose and physics) and recompute the
statistic on the resampled scenes; intervals are 2.5/97.5 percentiles. For
coverage figures the calibration set is held fixed (the interval is over test
scenes given the calibration).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

import outcome_bottleneck.conformal as ob_conf
import outcome_bottleneck.wrench
from obdata import jsonfloat, runs
from obdata.jsonfloat import clean
from obtrain.data import Dataset, Fold, load_dataset
from obtrain.metrics import action_response, best_accuracy, per_scene_auc, pooled_auc

F64 = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SCHEMA_VERSION = 1
RESULTS_SCHEMA = Path(__file__).with_name("results.schema.json")


class ExperimentInputError(ValueError):
    """An experiment lacks an input (a variant run, the synthetic corpus); the message names it."""


EXTRA_KEYS = {
    "acquisition_config": "E6: the acquisition TOML used when the bundle has no alpha_omega",
    "e6_k": "E6: latent samples K of U and IG_true (default 32, the node's K)",
    "e6_replicates": "E6: replicated Monte-Carlo draws (default 8)",
    "first_view": "E6: the ring camera of the first view (default 0)",
    "extra_seeds": "E7: run names of the main model's other seeds (written by the study)",
    "ident_states": "E4: synthetic states of the identifiability check (default 50)",
    "ident_sim_probes": "E4 (simulator): probes per scene (default 4)",
    "ident_sim_rel_tol": "E4 (simulator): relative tolerance of the finite differences (default 1e-2)",
    "ident_sim_scenes_per_object": "E4 (simulator): scenes per object (default 2)",
    "ident_sim_step": "E4 (simulator): finite-difference step (default 1e-3)",
    "e10_fit_config": "E10: the fit config of its runs (default configs/train/e10.toml)",
    "e10_threads": "E10: torch threads of each fit (default 2)",
    "e10_holdout": "E10: the family members held out in turn (default all)",
    "e10_family_data": "E10: a denser corpus over the same family for the family heads (default: the corpus)",
}
"""Experiment-specific ``[eval]`` keys (kept in :attr:`EvalConfig.extra`), with what each sets."""


@dataclass(frozen=True)
class EvalConfig:
    """Settings of ``obtrain eval`` (the ``[eval]`` table of ``configs/study/*.toml``)."""

    bootstrap: int = 1000
    bootstrap_seed: int = 0
    latent_seed: int = 0
    k: int = 8
    cal_choice_seed: int = 0
    test_choice_seed: int = 1
    random_seed: int = 0
    alphas: tuple[float, ...] = (0.05, 0.1, 0.2)
    synthetic_alphas: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2, 0.3)
    risk_lambda: float = 0.5
    act_rate: float = 0.25
    gamma: float = 0.01
    drift_alpha: float = 0.1
    drift_window: int = 500
    runs_dir: Path | None = None
    synthetic_data: Path | None = None
    synthetic_run: Path | None = None
    corpus_label: str = ""
    beta_sweep: tuple[float, ...] = (1.0, 3.0, 10.0, 30.0, 100.0)
    loo_objects: tuple[int, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def from_dict(cfg: dict[str, Any]) -> EvalConfig:
        """Reads an ``[eval]`` table; an unknown key raises :class:`ExperimentInputError` naming it
        (the experiment-specific keys of :data:`EXTRA_KEYS` go to ``extra``)."""
        known = {f for f in EvalConfig.__dataclass_fields__ if f != "extra"}
        kwargs: dict[str, Any] = {}
        extra: dict[str, Any] = {}
        items = [(k, v) for k, v in cfg.items() if k != "extra"]
        items += list(dict(cfg.get("extra") or {}).items())  # the form to_dict writes
        for key, value in items:
            if key in EXTRA_KEYS:
                extra[key] = value
                continue
            if key not in known:
                allowed = ", ".join(sorted(known | set(EXTRA_KEYS)))
                raise ExperimentInputError(f"[eval]: unknown key {key!r} (known: {allowed})")
            if key in ("runs_dir", "synthetic_data", "synthetic_run"):
                kwargs[key] = None if value in (None, "") else Path(value)
            elif key in ("alphas", "synthetic_alphas", "beta_sweep"):
                kwargs[key] = tuple(float(v) for v in value)
            elif key == "loo_objects":
                kwargs[key] = tuple(int(v) for v in value)
            else:
                kwargs[key] = value
        return EvalConfig(**kwargs, extra=extra)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            out[name] = str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v
        return out


# ---------------------------------------------------------------------------
# Bundles, datasets and scores (memoised within one process)
# ---------------------------------------------------------------------------

_DATASETS: dict[Path, Dataset] = {}
_SCORES: dict[tuple[Path, Path, str, int, int], dict[str, npt.NDArray[np.float32]]] = {}


def dataset(data: Path) -> Dataset:
    key = data.resolve()
    if key not in _DATASETS:
        _DATASETS[key] = load_dataset(data)
    return _DATASETS[key]


def resolve_bundle(run: Path, cache: Path) -> Path:
    """``run`` itself when it is a bundle (``head.safetensors``), else the run folder's
    checkpoint exported (:func:`obtrain.export.export_bundle`) under ``cache``."""
    if (run / "head.safetensors").is_file():
        return run
    ckpt = run / runs.CHECKPOINT
    if not ckpt.is_file():
        raise ExperimentInputError(f"{run}: neither a bundle (head.safetensors) nor a run (checkpoint.pt)")
    from obtrain.export import export_bundle

    out = cache / "bundles" / f"{run.resolve().name}-{zlib.crc32(str(run.resolve()).encode()):08x}"
    stamp = out / "head.safetensors"
    if not stamp.is_file() or stamp.stat().st_mtime < ckpt.stat().st_mtime:
        export_bundle(run, out)
    return out


def scores(bundle: Path, data: Path, fold_name: str, cfg: EvalConfig) -> tuple[Fold, F64, F64]:
    """(fold, s, v) of a fold through the bundle (torch encoder, Rust head mixture)."""
    from obtrain.score import score_fold

    fold = dataset(data).folds[fold_name]
    key = (bundle.resolve(), data.resolve(), fold_name, cfg.k, cfg.latent_seed)
    if key not in _SCORES:
        _SCORES[key] = score_fold(bundle, fold, cfg.k, cfg.latent_seed)
    got = _SCORES[key]
    return fold, got["s"].astype(np.float64), got["v"].astype(np.float64)


def variant_run(cfg: EvalConfig, name: str) -> Path:
    """The run folder of a trained variant (``runs_dir/<name>``), or a clear error."""
    if cfg.runs_dir is None:
        raise ExperimentInputError(
            f"variant run {name!r} needed but no runs_dir given (obtrain eval --runs-dir DIR, "
            f"DIR/{name}/checkpoint.pt; `obtrain study` trains them)"
        )
    path = cfg.runs_dir / name
    if not runs.is_run(path) and not (path / "head.safetensors").is_file():
        raise ExperimentInputError(f"variant run {name!r}: {path} holds no checkpoint.pt or bundle")
    return path


def objects_table(ds: Dataset) -> list[dict[str, Any]]:
    objs = ds.manifest.get("objects")
    if not isinstance(objs, list) or not objs:
        return [{"id": 0, "name": "all", "single_box": False}]
    return [dict(o) for o in objs]


def single_box_mask(fold: Fold, ds: Dataset) -> npt.NDArray[np.bool_]:
    box_ids = {int(o["id"]) for o in objects_table(ds) if o.get("single_box")}
    return np.isin(fold.object_id.astype(np.int64), sorted(box_ids))


# ---------------------------------------------------------------------------
# Baselines on the same candidates
# ---------------------------------------------------------------------------


NOMINAL_LOG_FRICTION = math.log(0.8)
"""The friction a perception pipeline would assume: the scene prior's median (docs/sim.md)."""


def reconstructed_state(state: F64) -> F64:
    """The state a reconstruct-then-plan pipeline knows: the fitted box, nominal friction and the
    box centre as centre of mass (the true mass is kept: the Ferrari-Canny epsilon ignores it)."""
    out = np.array(state, dtype=np.float64, copy=True)
    out[..., 9] = NOMINAL_LOG_FRICTION
    out[..., 11:14] = 0.0
    return out


def _gripper(gripper: Path | None) -> Any:
    wr = outcome_bottleneck.wrench
    return wr.Gripper.load(gripper if gripper is not None else wr.Gripper.repository_default_path())


def ferrari_canny(fold: Fold, gripper: Path | None = None, reconstructed: bool = False) -> tuple[F64, float]:
    """The analytic Ferrari-Canny score of every candidate on the fitted box, computed by
    the wrench crate from the fold's state and actions (a miss scores 0, as in the
    dataset), and the largest absolute difference to the dataset's ``margin`` column.
    ``reconstructed``: on :func:`reconstructed_state` (the difference is then to the true-state
    margin, a measure of what friction and centre of mass change)."""
    state = fold.state.astype(np.float64)
    if reconstructed:
        state = reconstructed_state(state)
    got = outcome_bottleneck.wrench.evaluate(state, fold.actions.astype(np.float64), _gripper(gripper))
    margin = np.nan_to_num(np.asarray(got["margin"], dtype=np.float64), nan=0.0)
    diff = float(np.max(np.abs(margin - fold.margin.astype(np.float64)))) if margin.size else 0.0
    return margin, diff


def touches_box(fold: Fold, gripper: Path | None = None) -> npt.NDArray[np.bool_]:
    """(S, N_a): the analytic tier finds pad contacts on the fitted box (miss code 0)."""
    got = outcome_bottleneck.wrench.evaluate(
        fold.state.astype(np.float64), fold.actions.astype(np.float64), _gripper(gripper)
    )
    out: npt.NDArray[np.bool_] = np.asarray(got["miss"]) == 0
    return out


def exact_l1_inradius(fold: Fold, scene_idx: IntArray, gripper: Path | None = None) -> F64:
    """(len(scene_idx), N_a): the exact Ferrari-Canny L1 epsilon (the distance from the origin
    to the nearest facet of the convex hull of the primitive wrenches, by qhull; 0 when the
    origin is outside or the set is degenerate, and on a miss) on the fitted box and the true
    state. Offline only (milliseconds per grasp): the study runs it on a subsample."""
    from scipy.spatial import ConvexHull, QhullError

    wr = outcome_bottleneck.wrench
    grip = _gripper(gripper)
    out = np.zeros((len(scene_idx), fold.n_cand))
    for r, i in enumerate(scene_idx):
        x = fold.state[i].astype(np.float64)
        for j in range(fold.n_cand):
            w, miss = wr.wrenches(x, fold.actions[i, j].astype(np.float64), grip)
            w = np.asarray(w, dtype=np.float64)
            if miss != 0 or w.shape[0] < 7:
                continue
            try:
                eq = ConvexHull(w).equations  # n . x + b <= 0 inside, |n| = 1
            except QhullError:
                continue
            out[r, j] = max(0.0, float(-eq[:, 6].max()))
    return out


# ---------------------------------------------------------------------------
# Scene-clustered bootstrap
# ---------------------------------------------------------------------------


def bootstrap_rng(cfg: EvalConfig, label: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([cfg.bootstrap_seed, zlib.crc32(label.encode())]))


def estimate(
    value: float, stat: Callable[[IntArray], float], n_scenes: int, cfg: EvalConfig, label: str, n: int
) -> dict[str, Any]:
    """``{"value", "ci95", "n", "bootstrap"}``: ``stat(idx)`` recomputed on ``cfg.bootstrap``
    resamples of the scene indices; ``ci95`` is None when fewer than half the
    resamples give a finite statistic (or no bootstrap was asked for)."""
    ci: list[float] | None = None
    if cfg.bootstrap > 0 and n_scenes > 0 and np.isfinite(value):
        rng = bootstrap_rng(cfg, label)
        vals = np.array([stat(rng.integers(0, n_scenes, n_scenes)) for _ in range(cfg.bootstrap)])
        fin = vals[np.isfinite(vals)]
        if fin.size >= cfg.bootstrap / 2:
            ci = [float(np.percentile(fin, 2.5)), float(np.percentile(fin, 97.5))]
    return {"value": float(value) if np.isfinite(value) else None, "ci95": ci, "n": int(n)}


def scene_mean_estimate(per_scene: F64, cfg: EvalConfig, label: str) -> dict[str, Any]:
    """Mean of a per-scene statistic over the scenes where it is defined (finite)."""
    fin = np.isfinite(per_scene)
    value = float(per_scene[fin].mean()) if fin.any() else float("nan")

    def stat(idx: IntArray) -> float:
        v = per_scene[idx]
        f = np.isfinite(v)
        return float(v[f].mean()) if f.any() else float("nan")

    return estimate(value, stat, per_scene.size, cfg, label, int(fin.sum()))


def top1_per_scene(score: F64, fold: Fold) -> F64:
    """Success of each scene's top-ranked executable candidate (NaN without one)."""
    masked = np.where(fold.executable, score, -np.inf)
    best = np.argmax(masked, axis=1)
    out: F64 = np.asarray(fold.success[np.arange(fold.n_scenes), best], dtype=np.float64)
    out[~fold.executable.any(axis=1)] = np.nan
    return out


def method_report(score: F64, fold: Fold, cfg: EvalConfig, label: str) -> dict[str, Any]:
    """Pooled / within-scene AUC, best-threshold accuracy, top-1 success (each with a
    scene-clustered interval) and action response of one method's scores on a fold."""
    y, ex = fold.success, fold.executable
    per = per_scene_auc(score, y, ex)

    def pooled(idx: IntArray) -> float:
        return pooled_auc(score[idx], y[idx], ex[idx])

    def acc(idx: IntArray) -> float:
        return best_accuracy(score[idx][ex[idx]], y[idx][ex[idx]])

    n_pairs = int(ex.sum())
    return {
        "pooled_auc": estimate(
            pooled_auc(score, y, ex), pooled, fold.n_scenes, cfg, f"{label}/pooled", n_pairs
        ),
        "within_auc": scene_mean_estimate(per, cfg, f"{label}/within"),
        "best_accuracy": estimate(
            best_accuracy(score[ex], y[ex]), acc, fold.n_scenes, cfg, f"{label}/acc", n_pairs
        ),
        "top1_success": scene_mean_estimate(top1_per_scene(score, fold), cfg, f"{label}/top1"),
        "action_response": action_response(score, ex),
    }


# ---------------------------------------------------------------------------
# Selective execution (risk-coverage)
# ---------------------------------------------------------------------------


def risk_coverage(
    choice_score: F64,
    confidence: F64,
    executable: npt.NDArray[np.bool_],
    success: npt.NDArray[np.integer],
    rates: F64,
) -> tuple[F64, F64]:
    """Executed-grasp success against act rate: each scene executes its top executable
    candidate by ``choice_score``, scenes are ranked by the ``confidence`` of that
    candidate (descending; ties kept in scene order, stable sort), and at act rate r the
    top ceil(r n) of the n scenes that can act do. Returns (success per rate, executed
    success per scene in rank order)."""
    can_act = executable.any(axis=1)
    masked = np.where(executable, choice_score, -np.inf)
    best = np.argmax(masked, axis=1)
    rows = np.arange(executable.shape[0])
    conf = confidence[rows, best]
    idx = rows[can_act]
    order = idx[np.argsort(-conf[can_act], kind="stable")]
    executed = success[order, best[order]].astype(np.float64)
    n = executed.size
    out = np.array([executed[: max(1, int(np.ceil(r * n)))].mean() if n else np.nan for r in rates])
    return out, executed


def selective_estimate(
    choice_score: F64, confidence: F64, fold: Fold, rate: float, cfg: EvalConfig, label: str
) -> dict[str, Any]:
    """Executed success at act rate ``rate`` with a scene-clustered interval."""
    ex, y = fold.executable, fold.success
    r = np.array([rate])
    value = float(risk_coverage(choice_score, confidence, ex, y, r)[0][0])

    def stat(idx: IntArray) -> float:
        return float(risk_coverage(choice_score[idx], confidence[idx], ex[idx], y[idx], r)[0][0])

    return estimate(value, stat, fold.n_scenes, cfg, label, int(ex.any(axis=1).sum()))


# ---------------------------------------------------------------------------
# Results files and figures
# ---------------------------------------------------------------------------


def corpus_info(data: Path) -> dict[str, Any]:
    ds = dataset(data)
    folds = {name: f.n_scenes for name, f in ds.folds.items()}
    corpus = ds.manifest.get("corpus", "synthetic" if "rank_J_N" in ds.manifest else "unknown")
    return {"data": str(data), "corpus": str(corpus), "manifest_hash": ds.manifest_hash, "scenes": folds}


def portable_paths(obj: Any, root: Path) -> Any:
    """Every string that is an absolute path inside ``root`` made relative to it, recursively,
    so that results name ``runs/...`` and not the machine's checkout; other values as they are."""
    prefix = str(root.resolve()).rstrip("/") + "/"
    if isinstance(obj, dict):
        return {k: portable_paths(v, root) for k, v in obj.items()}
    if isinstance(obj, list):
        return [portable_paths(v, root) for v in obj]
    if isinstance(obj, str) and obj.startswith(prefix):
        return obj[len(prefix) :]
    return obj


def write_results(out: Path, experiment: str, result: dict[str, Any]) -> dict[str, Any]:
    """Adds the envelope, cleans to strict JSON, makes the paths under the working directory
    relative to it (:func:`portable_paths`) and writes ``out/<experiment>.json``."""
    out.mkdir(parents=True, exist_ok=True)
    full = {"schema_version": SCHEMA_VERSION, "experiment": experiment, **result}
    full = dict(portable_paths(clean(full), Path.cwd()))
    (out / f"{experiment}.json").write_text(jsonfloat.dumps(full, indent=2) + "\n")
    return full


def figure_path(out: Path, name: str) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    return out / f"{name}.png"


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ---------------------------------------------------------------------------
# One trained model, summarised (E5, E7, E8)
# ---------------------------------------------------------------------------


def last_epoch(run: Path) -> dict[str, Any]:
    """The last line of a run's ``metrics.jsonl`` (validation distortions and rate)."""
    epochs = runs.read_metrics(run)
    return epochs[-1] if epochs else {}


def success_log_loss(s: F64, fold: Fold) -> float:
    """Test-fold D_succ of the mixture: mean over executable pairs of -log p(y) with
    p(1) = s, the marginal estimator's success term (unweighted; s clipped to 1e-7)."""
    ex = fold.executable
    p = np.clip(s[ex], 1e-7, 1 - 1e-7)
    y = fold.success[ex].astype(bool)
    return float(-np.mean(np.where(y, np.log(p), np.log1p(-p)))) if p.size else float("nan")


def filter_report(filt: ob_conf.Filter, s: F64, fold: Fold, cfg: EvalConfig, label: str) -> dict[str, Any]:
    """The crate's ``evaluate`` over all test candidates (non-executable ones as s = 0
    failures, never accepted at q_hat >= 0), with intervals per field."""
    ex = fold.executable
    s0 = np.where(ex, s, 0.0)
    y0 = np.where(ex, fold.success, 0).astype(np.uint8)

    # pair coverage over executable pairs only
    def report(idx: IntArray) -> dict[str, Any]:
        return dict(ob_conf.evaluate(filt, s0[idx], y0[idx]))

    def pair_cov(idx: IntArray) -> float:
        m = ex[idx]
        if not m.any():
            return float("nan")
        unit = ob_conf.scores(s[idx][m], fold.success[idx][m])
        return ob_conf.marginal_coverage([filt.covers(float(u)) for u in unit])

    full = report(np.arange(fold.n_scenes))
    out: dict[str, Any] = {
        "pair_coverage": estimate(
            pair_cov(np.arange(fold.n_scenes)),
            pair_cov,
            fold.n_scenes,
            cfg,
            f"{label}/paircov",
            int(ex.sum()),
        ),
        "n_accepted": int(full["n_accepted"]),
    }
    for key in ("singleton_precision", "abstention_rate", "retained_fraction", "accepted_failure_rate"):
        raw = full[key]
        value = float("nan") if raw is None else float(raw)

        def stat(idx: IntArray, key: str = key) -> float:
            v = report(idx)[key]
            return float("nan") if v is None else float(v)

        out[key] = estimate(value, stat, fold.n_scenes, cfg, f"{label}/{key}", fold.n_scenes)
    # retained fraction over executable candidates (the crate's is over all candidates)
    n_exec = int(ex.sum())
    out["retained_fraction_of_executable"] = full["n_accepted"] / n_exec if n_exec else None
    return out


def model_summary(run: Path, data: Path, out: Path, cfg: EvalConfig, label: str) -> dict[str, Any]:
    """Test-fold metrics of one trained model: :func:`method_report`, selective success at
    ``act_rate`` (choice and confidence ``s - lambda v``), test D_succ, the run's last
    validation rate and distortions, and the all-pairs filter at alpha = 0.1 (the
    paper's descriptive coverage / abstention columns), calibrated on the cal fold."""
    from obtrain.calibrate import calibration_from_scores

    bundle = resolve_bundle(run, out / "_cache")
    fold, s, v = scores(bundle, data, "test", cfg)
    cal_fold, s_cal, _ = scores(bundle, data, "cal", cfg)
    c = s - cfg.risk_lambda * v
    cal = calibration_from_scores(s_cal, cal_fold, 0.1, "all-pairs")
    last = last_epoch(run)
    return {
        "run": str(run),
        **method_report(s, fold, cfg, label),
        "selective_success": selective_estimate(c, c, fold, cfg.act_rate, cfg, f"{label}/op"),
        "test_D_succ": success_log_loss(s, fold),
        "val": {k: last.get(k) for k in ("epoch", "val_R_nats", "val_D_succ", "val_D_margin", "val_D_slip")},
        "filter_alpha_0.1": {
            "q_hat": cal.q_hat,
            "n_calibration": cal.n,
            **filter_report(cal.filter(), s, fold, cfg, f"{label}/filter"),
        },
    }
