"""E7: the combined deterministic, no-rate ablation (the point-estimate system).

The ``point-estimate`` variant run (z = mu, no KL; same backbone, head, optimiser
and schedule) against the full model: within-scene and pooled AUC, top-1 success,
selective success at ``act_rate``, action response, and the all-pairs filter at
alpha = 0.1, with scene-clustered intervals; plus the full model's extra seeds
(``main-seed<S>``) when the study trained them (the seed-noise floor).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from obtrain.experiments.common import EvalConfig, corpus_info, model_summary, variant_run, write_results

EXPERIMENT = "E7"


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    models = {
        "ours": model_summary(run_dir, data, out, cfg, f"{EXPERIMENT}/ours"),
        "point_estimate": model_summary(
            variant_run(cfg, "point-estimate"), data, out, cfg, f"{EXPERIMENT}/point_estimate"
        ),
    }
    seeds = {
        name: model_summary(variant_run(cfg, name), data, out, cfg, f"{EXPERIMENT}/{name}")
        for name in cfg.extra.get("extra_seeds", [])
    }
    result = {
        "title": "Deterministic point-estimate system against the full model",
        "paper": {"tables": [], "figures": [], "section": "sec:baseline"},
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "config": cfg.to_dict(),
        "models": models,
        "extra_seeds": seeds,
        "figures": [],
    }
    return write_results(out, EXPERIMENT, result)
