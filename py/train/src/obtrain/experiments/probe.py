"""The probe update on the synthetic oracle (paper "Test-time adaptation", Eqs. bayes and tta;
Algorithm 2's last lines; issue 8's evaluation; docs/sensing.md, E6 protocol).

Episodes: the first ``probe_episodes`` (400) points of the oracle's test fold.
Episode i (true state x_i, observation o_i, the bundle's encoder gives the prior
(mu, logvar)) draws from ``numpy.random.default_rng(SeedSequence([probe_seed,
7, i]))``, in order: the probe candidates (``n_a`` from rho,
:func:`obsim.synthetic.sample_actions`), the final candidates (``n_a``), the
probe outcome's uniforms and normals, and one uniform per final candidate.

1. probe: the mixture on the prior (Rust head, K = ``probe_k``, ChaCha seed
   ``latent_seed``, stream 2 i) picks ``a_p = argmax_a s - lambda v`` over the
   probe candidates (the first grasp of a continuing task); its outcome is
   drawn from the oracle at x_i as :func:`obsim.synthetic.sample_point` draws
   labels (success ~ Bernoulli(sigmoid l), margin = mu + 0.05 eps, slip 0 with
   probability sigmoid(l + 1) else LogNormal(lam, 0.3^2));
2. assimilation (Eq. tta, lambda = 1): ``Head.assimilate_probe`` from the prior
   with the probe's action and outcome, the [probe] parameters of
   configs/node.toml (5 steps, 16 samples, step 0.05, trust radius 0.5),
   ChaCha seed ``latent_seed``, stream i;
3. the final decision on the final candidates, from the prior ("without probe
   assimilation") and from the posterior ("with"), both on stream 2 i + 1:
   without abstention ``argmax s - lambda v``; with abstention the singleton
   filter of Eq. certset, ``{a : 1 - s <= q_hat and s > q_hat}`` with the
   bundle's calibrated q_hat (``calibration.json``, or one-per-scene at
   ``probe_alpha`` = 0.1 on the oracle's calibration fold), argmax over it,
   abstain when it is empty; also at the levels ``probe_alphas`` (0.05, 0.2,
   0.3; the crate's one-per-scene calibration, choice seed ``cal_choice_seed``);
4. success of the executed final grasp: its uniform below sigmoid(l(x_i, a))
   (the same uniforms in every condition, so the comparison is paired), and
   the expected success sigmoid(l) as a noise-free companion.

Intervals: scene-clustered (episode) bootstrap of :mod:`obtrain.experiments.common`.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

import outcome_bottleneck as ob
import outcome_bottleneck.conformal
from obdata import jsonfloat
from obtrain.calibrate import calibration_from_scores
from obtrain.encoder import load_encoder
from obtrain.experiments.common import EvalConfig, ExperimentInputError, corpus_info, dataset, estimate
from obtrain.score import encode_fold, score_fold

F64 = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
PROBE_STREAM = 7
#: The [probe] defaults of configs/node.toml (lambda of Eq. tta is fixed at 1).
PROBE_DEFAULTS = {"steps": 5, "samples": 16, "step_size": 0.05, "trust_radius": 0.5}


def _sigmoid(x: F64) -> F64:
    out: F64 = 1.0 / (1.0 + np.exp(-x))
    return out


def calibrated_bundle(bundle: Path, data: Path, out: Path, alpha: float) -> Path:
    """The bundle when it holds ``calibration.json``; else a copy under ``out/_cache`` calibrated
    one-per-scene at ``alpha`` on the oracle's calibration fold."""
    if (bundle / "calibration.json").is_file():
        return bundle
    from obtrain.calibrate import calibrate_bundle

    copy = out / "_cache" / f"probe-{bundle.name}-alpha{alpha}"
    if not (copy / "calibration.json").is_file():
        if copy.exists():
            shutil.rmtree(copy)
        shutil.copytree(bundle, copy)
        calibrate_bundle(copy, data, "cal", alpha, "one-per-scene")
    return copy


def probe_update(bundle: Path, data: Path, out: Path, cfg: EvalConfig) -> dict[str, Any]:
    """Success when acting with/without probe assimilation and with/without abstention (400 episodes)."""
    from obsim.synthetic import outcome_parameters, sample_actions

    ex = cfg.extra
    n_ep = int(ex.get("probe_episodes", 400))
    n_a = int(ex.get("probe_candidates", 8))
    k = int(ex.get("probe_k", 32))
    lam = float(ex.get("probe_lambda", cfg.risk_lambda))
    seed = int(ex.get("probe_seed", 0))
    params = {key: ex.get(f"probe_{key}", v) for key, v in PROBE_DEFAULTS.items()}
    bundle = calibrated_bundle(bundle, data, out, float(ex.get("probe_alpha", 0.1)))
    fold = dataset(data).folds["test"]
    if fold.obs is None or fold.state.shape[1] != 6:
        raise ExperimentInputError(f"{data}: the probe update runs on the synthetic oracle (obsim synthetic)")
    if fold.n_scenes < n_ep:
        raise ExperimentInputError(f"{data}: test fold has {fold.n_scenes} points, {n_ep} episodes asked")
    cal = ob.conformal.Calibration.read(bundle / "calibration.json")
    q_hat = float(cal.q_hat)
    head = ob.Head.load(bundle)
    # Other abstention levels: the same one-per-scene calibration (the crate's), of the
    # oracle's calibration fold scored through the bundle (K = cfg.k, stream = point index).
    levels = [float(a) for a in ex.get("probe_alphas", (0.05, 0.2, 0.3))]
    level_q: dict[float, float] = {}
    if levels:
        cal_fold = dataset(data).folds["cal"]
        s_cal = score_fold(bundle, cal_fold, cfg.k, cfg.latent_seed)["s"]
        for a in levels:
            level_q[a] = float(
                calibration_from_scores(s_cal, cal_fold, a, "one-per-scene", cfg.cal_choice_seed).q_hat
            )
    mu, logvar = encode_fold(load_encoder(bundle), fold.select(np.arange(n_ep)))
    conditions = ("prior", "posterior")
    s_final = {c: np.zeros((n_ep, n_a)) for c in conditions}
    v_final = {c: np.zeros((n_ep, n_a)) for c in conditions}
    p_final = np.zeros((n_ep, n_a))
    u_final = np.zeros((n_ep, n_a))
    probe_success = np.zeros(n_ep)
    moved = np.zeros(n_ep)
    diverged = 0
    for i in range(n_ep):
        rng = np.random.default_rng(np.random.SeedSequence([seed, PROBE_STREAM, i]))
        a_probe_set = sample_actions(rng, n_a).astype(np.float32)
        a_final = sample_actions(rng, n_a).astype(np.float32)
        u_succ, n_margin, u_zero, n_slip = (
            rng.random(),
            rng.standard_normal(),
            rng.random(),
            rng.standard_normal(),
        )
        u_final[i] = rng.random(n_a)
        x = fold.state[i].astype(np.float64)

        m = head.mixture(mu[i], logvar[i], a_probe_set, k, cfg.latent_seed, 2 * i)
        a_p = a_probe_set[int(np.argmax(np.asarray(m.s) - lam * np.asarray(m.v)))]
        logit_p, mean_m, lam_s = (float(np.asarray(t).ravel()[0]) for t in outcome_parameters(x, a_p[None]))
        y_succ = bool(u_succ < _sigmoid(np.array(logit_p)))
        y_margin = mean_m + 0.05 * n_margin
        y_slip = 0.0 if u_zero < _sigmoid(np.array(logit_p + 1.0)) else float(np.exp(lam_s + 0.3 * n_slip))
        probe_success[i] = y_succ
        try:
            mu_post, lv_post, _ = head.assimilate_probe(
                mu[i],
                logvar[i],
                a_p,
                y_succ,
                y_margin,
                y_slip,
                steps=int(params["steps"]),
                samples=int(params["samples"]),
                step_size=float(params["step_size"]),
                trust_radius=float(params["trust_radius"]),
                lambda_=1.0,
                seed=cfg.latent_seed,
                stream=i,
            )
        except ob.ProbeDivergedError:
            # As the node does: a diverged update leaves the belief at the prior; counted.
            mu_post, lv_post = mu[i], logvar[i]
            diverged += 1
        moved[i] = float(np.linalg.norm(np.asarray(mu_post, dtype=np.float64) - mu[i]))
        p_final[i] = _sigmoid(
            np.asarray(outcome_parameters(x, a_final.astype(np.float64))[0], dtype=np.float64)
        )
        for c, (mu_c, lv_c) in zip(conditions, ((mu[i], logvar[i]), (mu_post, lv_post)), strict=True):
            mix = head.mixture(mu_c, lv_c, a_final, k, cfg.latent_seed, 2 * i + 1)
            s_final[c][i], v_final[c][i] = np.asarray(mix.s), np.asarray(mix.v)
    rows = np.arange(n_ep)

    def act(c: str, q: float | None) -> tuple[F64, F64]:
        """(sampled success, expected success) per episode; NaN where the filter abstains."""
        score = s_final[c] - lam * v_final[c]
        if q is not None:
            keep = (1.0 - s_final[c] <= q) & (s_final[c] > q)
            score = np.where(keep, score, -np.inf)
        j = np.argmax(score, axis=1)
        ok = np.isfinite(score[rows, j])
        succ = np.where(ok, (u_final[rows, j] < p_final[rows, j]).astype(np.float64), np.nan)
        return succ, np.where(ok, p_final[rows, j], np.nan)

    def rate(x: F64, label: str) -> dict[str, Any]:
        def stat(idx: IntArray) -> float:
            v = x[idx]
            f = np.isfinite(v)
            return float(v[f].mean()) if f.any() else float("nan")

        fin = np.isfinite(x)
        return estimate(stat(np.arange(x.size)), stat, x.size, cfg, label, int(fin.sum()))

    def summary(c: str, q: float | None) -> dict[str, Any]:
        succ, exp = act(c, q)
        tag = f"E6/probe/{c}/" + ("act" if q is None else f"q{q:.6f}")
        return {
            "acted": int(np.isfinite(succ).sum()),
            "abstained": int((~np.isfinite(succ)).sum()),
            "success_when_acting": rate(succ, tag),
            "expected_success_when_acting": rate(exp, tag + "/expected"),
        }

    report: dict[str, Any] = {}
    for c in conditions:
        name = "with_probe_assimilation" if c == "posterior" else "without_probe_assimilation"
        report[name] = {"without_abstention": summary(c, None), "with_abstention": summary(c, q_hat)}
    by_alpha = {f"{a:g}": {"q_hat": q, **{c: summary(c, q) for c in conditions}} for a, q in level_q.items()}
    succ_prior, exp_prior = act("prior", None)
    succ_post, exp_post = act("posterior", None)
    return {
        "corpus": corpus_info(data),
        "bundle": str(bundle),
        "episodes": n_ep,
        "candidates": n_a,
        "k": k,
        "lambda": lam,
        "probe_seed": seed,
        "latent_seed": cfg.latent_seed,
        "assimilation": {**params, "lambda": 1.0},
        "calibration": {"protocol": cal.protocol, "alpha": cal.alpha, "n": cal.n, "q_hat": q_hat},
        "probe_success_rate": float(probe_success.mean()),
        "posterior_mean_shift": {"mean": float(moved.mean()), "max": float(moved.max())},
        "updates_diverged": diverged,
        "conditions": report,
        "paired_success_difference": {
            "without_abstention": rate(succ_post - succ_prior, "E6/probe/diff/act"),
            "expected_without_abstention": rate(exp_post - exp_prior, "E6/probe/diff/act/expected"),
        },
        "with_abstention_by_alpha": by_alpha,
        "paper": {"success_without_abstention": 0.935, "success_with_abstention": 0.949, "abstained": 9},
    }


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    """The probe update alone (``run_dir``: a synthetic-oracle run or bundle, ``data``: its corpus);
    writes ``out/E6-probe.json``."""
    from obdata.jsonfloat import clean
    from obtrain.experiments.common import portable_paths, resolve_bundle

    cfg = EvalConfig.from_dict(cfg_dict)
    res = portable_paths(
        clean(probe_update(resolve_bundle(run_dir, out / "_cache"), data, out, cfg)), Path.cwd()
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "E6-probe.json").write_text(jsonfloat.dumps(res, indent=2) + "\n")
    return dict(res)
