"""E10 (beyond the paper): transfer of the outcome head to a held-out gripper (issue 19).

Paper, "Learning Problem": a gripper descriptor g conditions the outcome head so that sufficiency is
defined with respect to a gripper family rather than one embodiment. On a corpus over a family of K
parallel-jaw grippers (``obsim generate`` with ``[gripper_family]``, configs/sim/gripper-family.toml;
the shards' ``gripper``/``gripper_id``), leave one gripper out: for each member h,

(a) ``family-<h>``: the head conditioned on g (``model.gripper = "on"``), trained on the scenes of
    the other K - 1 members, as many training scenes as (b) has;
(b) ``only-<h>``: a head of one gripper (``model.gripper = "off"``) trained on member h alone;
(c) ``only-<h+1 mod K>``: the head of one other gripper, used on h as it is.

Each is scored on member h's test scenes (torch encoder, Rust head; (a) with h's descriptor):
within-scene AUC, top-1 success, executed success at ``act_rate`` (selective), and the all-pairs
filter at ``drift_alpha`` calibrated on the cal scenes of the model's own training grippers
(pair coverage, singleton precision, abstention). The paired differences (a) - (c) and (a) - (b) of
the per-scene AUC and the ratio (a) / (b) carry scene-clustered bootstrap intervals, per held-out
gripper and pooled over all of them (each test scene scored by the models of its own fold).

With ``[eval] e10_family_data`` naming a second corpus over the same family (the same descriptor
ranges; e.g. configs/sim/gripper-family-many.toml: hundreds of members drawn per scene), (a) is
``family-many-<h>`` instead: the family head trained on that corpus's scenes of every member whose
descriptor is not h's (as many training scenes as (b) has) and calibrated on its cal scenes of those
members, so that the held-out gripper is one more point inside a family the head has seen densely
rather than a fifth point beside four. (b), (c) and the test scenes stay the first corpus's.

The runs are trained by this experiment when absent (``runs_dir/<name>``, ``obtrain fit`` in
process with the fit config ``e10_fit_config``, default ``configs/train/e10.toml``); a run whose
``done.json`` records the same config hash is reused.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from obdata import jsonfloat, runs
from obtrain.calibrate import calibration_from_scores
from obtrain.config import load_fit_config
from obtrain.experiments.common import (
    EvalConfig,
    ExperimentInputError,
    corpus_info,
    dataset,
    estimate,
    filter_report,
    method_report,
    resolve_bundle,
    scene_mean_estimate,
    scores,
    selective_estimate,
    write_results,
)
from obtrain.metrics import per_scene_auc

EXPERIMENT = "E10"
DEFAULT_FIT_CONFIG = Path("configs/train/e10.toml")
F64 = npt.NDArray[np.float64]


def _members(data: Path) -> tuple[list[list[float]], list[str]]:
    fam = dataset(data).manifest.get("gripper_family")
    if not isinstance(fam, dict) or "members" not in fam:
        raise ExperimentInputError(
            f"{data}: E10 needs a corpus over a gripper family (manifest gripper_family; "
            "obsim generate --config configs/sim/gripper-family.toml)"
        )
    members = [list(map(float, m)) for m in fam["members"]]
    if len(members) < 2:
        raise ExperimentInputError(f"{data}: E10 needs at least 2 family members, found {len(members)}")
    return members, [str(n) for n in fam["names"]]


def _family_corpus(data: Path, family_data: Path) -> list[list[float]]:
    """The members of ``family_data``, a corpus over the same family (names and ranges) as ``data``."""
    members, _ = _members(family_data)
    fam = dataset(data).manifest["gripper_family"]
    many = dataset(family_data).manifest["gripper_family"]
    assert isinstance(fam, dict) and isinstance(many, dict)  # checked by _members
    for key in ("names", "min", "max"):
        if list(fam[key]) != list(many[key]):
            raise ExperimentInputError(
                f"{family_data}: e10_family_data must describe the family of {data}: gripper_family.{key} "
                f"is {list(many[key])}, there {list(fam[key])}"
            )
    return members


def _same_gripper(a: list[float], b: list[float]) -> bool:
    return bool(np.allclose(a, b, rtol=0.0, atol=1e-9))


def _ensure_run(data: Path, run: Path, fit_config: Path, overrides: list[str], threads: int) -> Path:
    """``run`` trained with ``fit_config`` and ``overrides`` (reused when its done.json matches)."""
    from obtrain.fit import fit

    cfg = load_fit_config(fit_config, overrides)
    stamp = {"config_hash": cfg.hash(), "overrides": overrides, "data": str(data)}
    done = run / runs.DONE
    if runs.is_run(run) and done.is_file() and json.loads(done.read_text()) == stamp:
        return run
    fit(data, cfg, run, threads=threads, progress=False)
    done.write_text(jsonfloat.dumps(stamp) + "\n")
    return run


def _n_train(data: Path, member: int) -> int:
    gid = dataset(data).folds["train"].gripper_id
    assert gid is not None
    return int((gid == member).sum())


def _model_report(
    name: str,
    bundle: Path,
    data: Path,
    h: int,
    train_members: list[int],
    cfg: EvalConfig,
    cal_data: Path | None = None,
) -> tuple[dict[str, Any], F64]:
    """Metrics of one model on member h's test scenes, and its per-scene AUC there; the filter
    calibrated on the cal scenes of ``train_members`` in ``cal_data`` (default ``data``)."""
    fold, s, _ = scores(bundle, data, "test", cfg)
    cal_fold, s_cal, _ = scores(bundle, cal_data or data, "cal", cfg)
    assert fold.gripper_id is not None and cal_fold.gripper_id is not None
    idx = np.flatnonzero(fold.gripper_id == h)
    cal_idx = np.flatnonzero(np.isin(cal_fold.gripper_id, train_members))
    f, st = fold.select(idx), s[idx]
    label = f"{EXPERIMENT}/{h}/{name}"
    rep = method_report(st, f, cfg, label)
    cal = calibration_from_scores(s_cal[cal_idx], cal_fold.select(cal_idx), cfg.drift_alpha, "all-pairs")
    rep["selective_success"] = selective_estimate(st, st, f, cfg.act_rate, cfg, f"{label}/selective")
    rep["filter"] = filter_report(cal.filter(), st, f, cfg, f"{label}/filter")
    rep["calibration"] = {"n": cal.n, "q_hat": cal.q_hat, "alpha": cal.alpha, "members": train_members}
    return rep, per_scene_auc(st, f.success, f.executable)


def _differences(fam: F64, own: F64, other: F64, cfg: EvalConfig, label: str) -> dict[str, Any]:
    """Paired per-scene AUC differences and the ratio family / own, scene-clustered intervals."""
    both = np.isfinite(fam) & np.isfinite(own) & np.isfinite(other)

    def ratio(idx: npt.NDArray[np.int64]) -> float:
        m = both[idx]
        den = float(own[idx][m].mean()) if m.any() else float("nan")
        return float(fam[idx][m].mean()) / den if m.any() and den > 0 else float("nan")

    all_idx = np.arange(fam.size)
    return {
        "family_minus_other": scene_mean_estimate(
            np.where(both, fam - other, np.nan), cfg, f"{label}/d_other"
        ),
        "family_minus_own": scene_mean_estimate(np.where(both, fam - own, np.nan), cfg, f"{label}/d_own"),
        "family_over_own": estimate(ratio(all_idx), ratio, fam.size, cfg, f"{label}/ratio", int(both.sum())),
    }


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    members, names = _members(data)
    k = len(members)
    runs_dir = cfg.runs_dir or run_dir
    fit_config = Path(cfg.extra.get("e10_fit_config", DEFAULT_FIT_CONFIG))
    threads = int(cfg.extra.get("e10_threads", 2))
    holdout = [int(h) for h in cfg.extra.get("e10_holdout", range(k))]
    cache = out / "_cache"
    family_data = Path(cfg.extra["e10_family_data"]) if cfg.extra.get("e10_family_data") else None
    many = _family_corpus(data, family_data) if family_data is not None else []

    def only(m: int) -> Path:
        run = _ensure_run(
            data,
            runs_dir / f"only-{m}",
            fit_config,
            ['model.gripper="off"', f"train.grippers=[{m}]"],
            threads,
        )
        return resolve_bundle(run, cache)

    rows: list[dict[str, Any]] = []
    pooled: dict[str, list[F64]] = {"family": [], "own": [], "other": []}
    for h in holdout:
        others = [m for m in range(k) if m != h]
        n = _n_train(data, h)
        fam_data, fam_name, fam_members = data, f"family-{h}", others
        if family_data is not None:
            fam_data, fam_name = family_data, f"family-many-{h}"
            fam_members = [m for m, g in enumerate(many) if not _same_gripper(g, members[h])]
        fam_run = _ensure_run(
            fam_data,
            runs_dir / fam_name,
            fit_config,
            ['model.gripper="on"', f"train.grippers={fam_members}", f"train.max_train_scenes={n}"],
            threads,
        )
        other = (h + 1) % k
        models = {
            "family": (resolve_bundle(fam_run, cache), fam_members, fam_data),
            "own": (only(h), [h], data),
            "other": (only(other), [other], data),
        }
        reports, per = {}, {}
        for name, (bundle, train_members, cal_data) in models.items():
            reports[name], per[name] = _model_report(name, bundle, data, h, train_members, cfg, cal_data)
            pooled[name].append(per[name])
        rows.append(
            {
                "held_out": h,
                "gripper": dict(zip(names, members[h], strict=True)),
                "other": other,
                "n_train_scenes": n,
                "family_train_members": len(fam_members),
                "models": reports,
                "differences": _differences(
                    per["family"], per["own"], per["other"], cfg, f"{EXPERIMENT}/{h}"
                ),
            }
        )
    cat = {name: np.concatenate(v) for name, v in pooled.items()}
    pooled_report = {
        "within_auc": {
            name: scene_mean_estimate(v, cfg, f"{EXPERIMENT}/pooled/{name}") for name, v in cat.items()
        },
        "differences": _differences(cat["family"], cat["own"], cat["other"], cfg, f"{EXPERIMENT}/pooled"),
    }
    d = pooled_report["differences"]
    ratio, diff = d["family_over_own"], d["family_minus_other"]
    result: dict[str, Any] = {
        "title": "Leave-one-gripper-out: the family head against the gripper's own and another gripper's",
        "paper": {"tables": [], "figures": []},
        "corpus": corpus_info(data),
        "family_corpus": None if family_data is None else corpus_info(family_data),
        "run": str(runs_dir),
        "config": cfg.to_dict(),
        "fit_config": str(fit_config),
        "members": [dict(zip(names, m, strict=True)) for m in members],
        "rows": rows,
        "pooled": pooled_report,
        "goals": {
            "family_at_least_0.9_of_own": None if ratio["value"] is None else bool(ratio["value"] >= 0.9),
            "family_above_other_interval": None
            if diff["ci95"] is None
            else bool(diff["value"] is not None and diff["ci95"][0] > 0),
        },
        "figures": [],
    }
    return write_results(out, EXPERIMENT, result)
