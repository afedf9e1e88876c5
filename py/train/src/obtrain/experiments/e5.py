"""E5: the rate-distortion frontier over the beta sweep (Table frontier, Fig. frontier).

One model per ``beta_succ`` in ``beta_sweep`` (variant runs ``beta-<B>``, trained
by ``obtrain study`` with ``--set train.beta_succ=B``). Per model: the rate R
(nats) and the distortions D_succ, D_margin, D_slip on the *test fold*, computed by
the training code's own scorer (:func:`obtrain.fit.validation_metrics` on the run's
checkpoint, :func:`obtrain.fit.load_run`): the KL rate of q(z|o) against N(0, I)
averaged over scenes and the proposal-weighted outcome losses over executable pairs,
with ``train.samples`` latent samples from the generator seeded by
``train.val_samples_seed`` (the same estimator as the run's validation epochs, on
another fold). Beside them: the last validation epoch's values (``val``, from
``metrics.jsonl``), the unweighted test-fold D_succ of the deployed mixture
(``test_D_succ``, Rust head) and the all-pairs filter at alpha = 0.1 (coverage,
abstention, singleton precision), with intervals.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from obtrain.experiments.common import (
    EvalConfig,
    corpus_info,
    dataset,
    figure_path,
    model_summary,
    pyplot,
    variant_run,
    write_results,
)

EXPERIMENT = "E5"


def test_distortions(run: Path, data: Path) -> dict[str, float | None]:
    """R and D_succ / D_margin / D_slip of a run's checkpoint on the test fold (training scorer)."""
    import torch

    from obtrain.fit import load_run, validation_metrics

    model, config, _ = load_run(run)
    got = validation_metrics(model, dataset(data).folds["test"], config, torch.device("cpu"))
    return {
        "R_nats": got["val_R_nats"],
        "D_succ": got["val_D_succ"],
        "D_margin": got["val_D_margin"],
        "D_slip": got["val_D_slip"],
    }


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    rows = []
    for beta in cfg.beta_sweep:
        name = f"beta-{beta:g}"
        path = variant_run(cfg, name)
        summ = model_summary(path, data, out, cfg, f"{EXPERIMENT}/{name}")
        test = test_distortions(path, data)
        parts = [test[k] for k in ("D_succ", "D_margin", "D_slip")]
        rows.append(
            {
                "beta": beta,
                "fold": "test",
                "R_nats": test["R_nats"],
                "D_succ": test["D_succ"],
                "D_margin": test["D_margin"],
                "D_slip": test["D_slip"],
                "D_sum": float(sum(p for p in parts if p is not None))
                if all(p is not None for p in parts)
                else None,
                **summ,
            }
        )
    _frontier(out, rows)
    result = {
        "title": "Rate-distortion frontier over the success budget beta",
        "paper": {"tables": ["tab:frontier"], "figures": ["fig:frontier"]},
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "config": cfg.to_dict(),
        "rows": rows,
        "figures": ["frontier.png"],
    }
    return write_results(out, EXPERIMENT, result)


def _frontier(out: Path, rows: list[dict[str, Any]]) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4))
    r = np.array([np.nan if x["R_nats"] is None else x["R_nats"] for x in rows], dtype=float)
    d = np.array([np.nan if x["D_succ"] is None else x["D_succ"] for x in rows], dtype=float)
    td = np.array([x["test_D_succ"] for x in rows], dtype=float)
    axes[0].plot(r, d, "o-", label="test D_succ (weighted, training scorer)")
    axes[0].plot(r, td, "s--", label="test D_succ (mixture, unweighted)")
    for x, y, row in zip(r, d, rows, strict=True):
        axes[0].annotate(f"beta={row['beta']:g}", (x, y), fontsize=7)
    axes[0].set_xlabel("test rate R [nats] (KL surrogate)")
    axes[0].set_ylabel("D_succ [nats]")
    axes[0].legend(fontsize=7)
    ab = [row["filter_alpha_0.1"]["abstention_rate"]["value"] for row in rows]
    axes[1].plot([row["beta"] for row in rows], [np.nan if a is None else a for a in ab], "o-")
    axes[1].set_xscale("log")
    axes[1].set_xlabel("beta_succ")
    axes[1].set_ylabel("abstention at alpha = 0.1 (all pairs)")
    axes[1].set_ylim(0, 1.02)
    fig.tight_layout()
    fig.savefig(figure_path(out, "frontier"), dpi=120)
    plt.close(fig)
