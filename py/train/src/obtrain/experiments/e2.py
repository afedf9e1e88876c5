"""E2: selective execution (Table selective, Fig. riskcov).

Each method ranks a test scene's executable candidates, executes its favourite
and commits only on its most confident scenes. For ours (and the privileged-state
MLP) both the choice and the scene confidence are ``s - lambda v`` of the chosen
candidate (Eq. selection, lambda = ``risk_lambda``, the decision node's 0.5); for
the analytic baseline both are the Ferrari-Canny epsilon; for random both are the
seeded uniform score. The act rate sweeps 1/20 .. 1; the operating point is
``act_rate`` (0.25). Executed success at the operating point and when always
acting carry scene-clustered intervals.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from obtrain.experiments.common import (
    F64,
    EvalConfig,
    corpus_info,
    dataset,
    figure_path,
    pyplot,
    resolve_bundle,
    risk_coverage,
    scores,
    selective_estimate,
    variant_run,
    write_results,
)
from obtrain.experiments.e1 import method_scores

EXPERIMENT = "E2"
RATES = np.round(np.linspace(0.05, 1.0, 20), 10)


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    fold = dataset(data).folds["test"]
    base = method_scores(run_dir, data, out, cfg)
    lam = cfg.risk_lambda
    bundle = resolve_bundle(run_dir, out / "_cache")
    _, s, v = scores(bundle, data, "test", cfg)
    choice: dict[str, F64] = {
        "ours": s - lam * v,
        "ferrari_canny": base["ferrari_canny"],
        "random": base["random"],
    }
    if "privileged_state" in base:
        _, sp, vp = scores(
            resolve_bundle(variant_run(cfg, "privileged-state"), out / "_cache"), data, "test", cfg
        )
        choice["privileged_state"] = sp - lam * vp

    methods: dict[str, Any] = {}
    for name, c in choice.items():
        curve, _ = risk_coverage(c, c, fold.executable, fold.success, RATES)
        methods[name] = {
            "curve": {"act_rate": RATES, "success": curve},
            "operating_point": selective_estimate(c, c, fold, cfg.act_rate, cfg, f"{EXPERIMENT}/{name}/op"),
            "always_act": selective_estimate(c, c, fold, 1.0, cfg, f"{EXPERIMENT}/{name}/always"),
        }
    _riskcov(out, methods, cfg.act_rate)
    result = {
        "title": "Selective execution: executed-grasp success against act rate",
        "paper": {"tables": ["tab:selective"], "figures": ["fig:riskcov"]},
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "fold": "test",
        "config": cfg.to_dict(),
        "n_scenes": fold.n_scenes,
        "n_scenes_can_act": int(fold.executable.any(axis=1).sum()),
        "act_rate": cfg.act_rate,
        "risk_lambda": lam,
        "methods": methods,
        "figures": ["riskcov.png"],
    }
    return write_results(out, EXPERIMENT, result)


def _riskcov(out: Path, methods: dict[str, Any], rate: float) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for name, m in methods.items():
        ax.plot(m["curve"]["act_rate"], m["curve"]["success"], marker=".", label=name.replace("_", " "))
    ax.axvline(rate, color="k", lw=0.8, ls=":")
    ax.set_xlabel("act rate (fraction of scenes executed)")
    ax.set_ylabel("success of executed grasps")
    ax.set_ylim(0, 1.02)
    ax.invert_xaxis()
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(figure_path(out, "riskcov"), dpi=120)
    plt.close(fig)
