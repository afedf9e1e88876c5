"""E9: leave-one-object-out (Table loo).

For each held-out object o in ``loo_objects``: the variant run ``loo-<o>``
(``train.exclude_objects = [o]``) scores the test scenes of object o only: base
rate, within-scene AUC (NaN when no scene has both labels), top-1 success. The
all-pairs filter at ``drift_alpha`` is calibrated on the cal scenes of the other
objects and deployed on the held-out object's test pairs: fixed ``q_hat``
coverage and anchored ACI (``gamma``) coverage over the held-out stream (scene
order), full feedback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import outcome_bottleneck.conformal as conf
from obtrain.calibrate import calibration_from_scores
from obtrain.experiments.common import (
    EvalConfig,
    corpus_info,
    dataset,
    method_report,
    objects_table,
    resolve_bundle,
    scores,
    variant_run,
    write_results,
)

EXPERIMENT = "E9"


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    names = {int(o["id"]): str(o["name"]) for o in objects_table(dataset(data))}
    rows = []
    for obj in cfg.loo_objects:
        bundle = resolve_bundle(variant_run(cfg, f"loo-{obj}"), out / "_cache")
        fold, s, _ = scores(bundle, data, "test", cfg)
        cal_fold, s_cal, _ = scores(bundle, data, "cal", cfg)
        test_idx = np.flatnonzero(fold.object_id == obj)
        cal_idx = np.flatnonzero(cal_fold.object_id != obj)
        f, fc = fold.select(test_idx), cal_fold.select(cal_idx)
        st, sc = s[test_idx], s_cal[cal_idx]
        cal = calibration_from_scores(sc, fc, cfg.drift_alpha, "all-pairs")
        sc_idx, ca_idx = np.nonzero(f.executable)
        unit = conf.scores(st[sc_idx, ca_idx], f.success[sc_idx, ca_idx])
        filt = cal.filter()
        fixed = [filt.covers(float(u)) for u in unit]
        aci = conf.Aci(cal, cfg.gamma)
        aci_cov = [
            not aci.observe_pair(float(st[i, j]), int(f.success[i, j]))["err"]
            for i, j in zip(sc_idx, ca_idx, strict=True)
        ]
        rep = method_report(st, f, cfg, f"{EXPERIMENT}/loo-{obj}")
        rows.append(
            {
                "object": obj,
                "name": names.get(obj, str(obj)),
                "n_test_scenes": int(test_idx.size),
                "n_test_pairs": int(unit.size),
                "base_rate": float(f.success[f.executable].mean()) if f.executable.any() else None,
                "within_auc": rep["within_auc"],
                "top1_success": rep["top1_success"],
                "coverage_fixed": conf.marginal_coverage(fixed) if fixed else None,
                "coverage_aci": conf.marginal_coverage(aci_cov) if aci_cov else None,
                "calibration": {"n": cal.n, "q_hat": cal.q_hat, "alpha": cal.alpha},
            }
        )
    result = {
        "title": "Leave-one-object-out transfer with fixed and ACI coverage",
        "paper": {"tables": ["tab:loo"], "figures": []},
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "config": cfg.to_dict(),
        "rows": rows,
        "figures": [],
    }
    return write_results(out, EXPERIMENT, result)
