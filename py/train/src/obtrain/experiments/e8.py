"""E8: ablations (Table ablations).

The full model and the variant runs ``uniform-budget``, ``constant-z``, ``k1``,
``d16``, ``d32`` (``configs/train/variants``; those the study trained, the others
listed under ``not_trained``), each with
within-scene AUC (the referee), pooled AUC and action response on the test fold,
with scene-clustered intervals.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from obdata import runs
from obtrain.experiments.common import EvalConfig, corpus_info, model_summary, variant_run, write_results

EXPERIMENT = "E8"
VARIANTS = ("uniform-budget", "constant-z", "k1", "d16", "d32")


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    rows = [{"variant": "full", **model_summary(run_dir, data, out, cfg, f"{EXPERIMENT}/full")}]
    trained = [n for n in VARIANTS if cfg.runs_dir is not None and runs.is_run(cfg.runs_dir / n)]
    if not trained:
        variant_run(cfg, VARIANTS[0])  # the error names what is missing
    for name in trained:
        rows.append(
            {"variant": name, **model_summary(variant_run(cfg, name), data, out, cfg, f"{EXPERIMENT}/{name}")}
        )
    result = {
        "title": "Ablations of the budget, the representation, marginalisation and the latent width",
        "paper": {"tables": ["tab:ablations"], "figures": []},
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "config": cfg.to_dict(),
        "rows": rows,
        "not_trained": [n for n in VARIANTS if n not in trained],
        "figures": [],
    }
    return write_results(out, EXPERIMENT, result)
