"""E5: the rate-distortion frontier over the beta sweep (Table frontier, Fig. frontier).

One model per ``beta_succ`` in ``beta_sweep`` (variant runs ``beta-<B>``, trained
by ``obtrain study`` with ``--set train.beta_succ=B``). Per model: the rate R
(nats) and the distortions D_succ, D_margin, D_slip of its last validation epoch
(``metrics.jsonl``; the paper reports test points, the validation fold is what the
run folder records), the test-fold D_succ of the mixture, and the all-pairs filter
at alpha = 0.1 (coverage, abstention, singleton precision), with intervals.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from obtrain.experiments.common import (
    EvalConfig,
    corpus_info,
    figure_path,
    model_summary,
    pyplot,
    variant_run,
    write_results,
)

EXPERIMENT = "E5"


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    rows = []
    for beta in cfg.beta_sweep:
        name = f"beta-{beta:g}"
        summ = model_summary(variant_run(cfg, name), data, out, cfg, f"{EXPERIMENT}/{name}")
        val = summ["val"]
        parts = [val.get(k) for k in ("val_D_succ", "val_D_margin", "val_D_slip")]
        rows.append(
            {
                "beta": beta,
                "R_nats": val.get("val_R_nats"),
                "D_succ": val.get("val_D_succ"),
                "D_sum": float(sum(parts)) if all(p is not None for p in parts) else None,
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
    axes[0].plot(r, d, "o-", label="val D_succ")
    axes[0].plot(r, td, "s--", label="test D_succ (mixture)")
    for x, y, row in zip(r, d, rows, strict=True):
        axes[0].annotate(f"beta={row['beta']:g}", (x, y), fontsize=7)
    axes[0].set_xlabel("rate R [nats] (KL surrogate)")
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
