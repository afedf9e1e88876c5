"""E4: identifiability, predicted against measured (Table ident, Fig. ident).

- Synthetic verification (``synthetic_data``): for the first ``ident_states``
  (50) test states of the oracle, the wrench crate's finite-difference
  ``J_N`` of the probe map Phi_N (``obsim.synthetic.probe_map`` over the fixed
  probe set ``default_probes(16, seed=1)``; central differences, relative step
  1e-6, rank tolerance 1e-6 relative) gives the measured rank and kernel; the
  prediction is the closed-form ``ker J_N`` stored in the shard (``kernel``).
  Reported: rank and null dimension against the truth (3, 3) and the principal
  angles (degrees) between the two subspaces (crate ``principal_angles``).
- Corpus (``data``, MuJoCo): per object, the analytic tier's ``J_N`` at the
  settled state of its first test scene, with that scene's candidate actions as
  the probes (``AnalyticProbeMap``): rank and ``dim ker J_N`` (Table ident's first
  two columns). The simulator's outcome-invariant subspace is measured with real
  rollouts (:mod:`obtrain.experiments.e4_sim`): on the first
  ``ident_sim_scenes_per_object`` test scenes of each object that have an
  executable candidate, the scene is rebuilt from the corpus seed, the state is
  moved by +-``ident_sim_step`` along each of the 11 perturbable coordinates
  (all but the extents), the first ``ident_sim_probes`` executable candidates are
  rolled out again, and the null space of the central-difference Jacobian of
  their ``(height_m, slip_m)`` (relative tolerance ``ident_sim_rel_tol``) is
  compared by principal angles with the analytic ``ker J_N[:, S]`` of the same
  probes. The object's angle column is the largest principal angle over its
  measured scenes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import outcome_bottleneck.wrench as wrench
from obtrain.experiments import e4_sim
from obtrain.experiments.common import (
    EvalConfig,
    corpus_info,
    dataset,
    figure_path,
    objects_table,
    pyplot,
    write_results,
)

EXPERIMENT = "E4"
N_PROBES = 16
PROBE_SEED = 1


def _synthetic(cfg: EvalConfig) -> dict[str, Any] | None:
    if cfg.synthetic_data is None:
        return None
    from obdata.dataset import load_fold
    from obsim import synthetic

    n = int(cfg.extra.get("ident_states", 50))
    fold = load_fold(cfg.synthetic_data, "test", keys=("state", "kernel"))
    states = np.asarray(fold["state"][:n], dtype=np.float64)
    kernels = np.asarray(fold["kernel"][:n], dtype=np.float64)
    phi = synthetic.probe_map(synthetic.default_probes(N_PROBES, PROBE_SEED))
    rows = []
    for x, k_true in zip(states, kernels, strict=True):
        res = wrench.identifiability(phi, x)
        kern = np.asarray(res["kernel"])
        angles = (
            np.degrees(wrench.principal_angles(kern, k_true)) if kern.shape[1] == k_true.shape[1] else None
        )
        rows.append(
            {
                "rank": int(res["rank"]),
                "kernel_dim": int(kern.shape[1]),
                "max_angle_deg": None if angles is None else float(np.max(angles)),
            }
        )
    angles_all = [r["max_angle_deg"] for r in rows if r["max_angle_deg"] is not None]
    return {
        "corpus": corpus_info(cfg.synthetic_data),
        "n_states": len(rows),
        "n_probes": N_PROBES,
        "probe_seed": PROBE_SEED,
        "true_rank": 3,
        "true_kernel_dim": 3,
        "rank_recovered": sum(r["rank"] == 3 for r in rows),
        "kernel_dim_recovered": sum(r["kernel_dim"] == 3 for r in rows),
        "mean_max_angle_deg": float(np.mean(angles_all)) if angles_all else None,
        "max_angle_deg": float(np.max(angles_all)) if angles_all else None,
        "states": rows,
    }


def _corpus(data: Path) -> list[dict[str, Any]]:
    ds = dataset(data)
    fold = ds.folds["test"]
    if fold.state.shape[1] != 14:
        return []
    grip = wrench.Gripper.load(wrench.Gripper.repository_default_path())
    rows = []
    for obj in objects_table(ds):
        idx = np.flatnonzero(fold.object_id == int(obj["id"]))
        if idx.size == 0:
            continue
        i = int(idx[0])
        pm = wrench.AnalyticProbeMap(grip, fold.actions[i].astype(np.float64))
        try:
            res = wrench.identifiability(pm, fold.state[i].astype(np.float64))
        except wrench.WrenchError as exc:
            rows.append({"id": int(obj["id"]), "name": str(obj["name"]), "scene": i, "error": str(exc)})
            continue
        rows.append(
            {
                "id": int(obj["id"]),
                "name": str(obj["name"]),
                "single_box": bool(obj.get("single_box", False)),
                "scene": i,
                "n_probes": int(fold.n_cand),
                "rank": int(res["rank"]),
                "kernel_dim": int(np.asarray(res["kernel"]).shape[1]),
                "max_angle_deg": None,
            }
        )
    return rows


def _simulator(data: Path, cfg: EvalConfig, corpus: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The measured subspace (:mod:`e4_sim`) per scene; fills each object's ``max_angle_deg``."""
    ds = dataset(data)
    if ds.folds["test"].state.shape[1] != 14 or "config" not in ds.manifest:
        return None
    sc = e4_sim.SimIdentConfig.from_extra(cfg.extra)
    got = e4_sim.corpus_measurement(data, ds, sc)
    rows = got["rows"]
    for r in rows:  # the kernels follow from the stored Jacobians (crate rank_kernel); keep the JSON small
        r.pop("measured_kernel")
        r.pop("analytic_kernel")
    for obj in corpus:
        mine = [r for r in rows if r["object_id"] == obj["id"]]
        # scenes with a rollout MuJoCo flagged unstable are reported but left out of the angle
        angles = [
            r["max_angle_deg"] for r in mine if r["max_angle_deg"] is not None and not r["unstable_rollouts"]
        ]
        obj["max_angle_deg"] = max(angles) if angles else None
        obj["sim_scenes"] = len(mine)
        obj["sim_unstable_scenes"] = sum(1 for r in mine if r["unstable_rollouts"])
        obj["sim_kernel_dim"] = [r["measured_kernel_dim"] for r in mine]
        obj["sim_analytic_kernel_dim"] = [r["analytic_kernel_dim"] for r in mine]
    return {
        "scenes_per_object": sc.scenes_per_object,
        "probes": sc.probes,
        "probe_set": "the scene's first `probes` executable candidates in dataset order",
        "step": sc.step,
        "differences": "central, +-step along each coordinate (state units: m, rad, log)",
        "rel_tol": sc.rel_tol,
        "analytic_rel_tol": e4_sim.ANALYTIC_REL_TOL,
        "outcomes": list(e4_sim.OUTCOMES),
        "coordinates": [e4_sim.STATE_NAMES[j] for j in e4_sim.PERTURBABLE],
        "not_perturbed": [e4_sim.STATE_NAMES[j] for j in range(14) if j not in e4_sim.PERTURBABLE],
        "rollouts": int(sum(r["rollouts"] for r in rows)),
        "unstable_rollouts": int(sum(r["unstable_rollouts"] for r in rows)),
        "seconds": got["seconds"],
        "rows": rows,
    }


def run(run_dir: Path, data: Path, out: Path, cfg_dict: dict[str, Any]) -> dict[str, Any]:
    cfg = EvalConfig.from_dict(cfg_dict)
    syn = _synthetic(cfg)
    corpus = _corpus(data)
    sim = _simulator(data, cfg, corpus)
    _figure(out, syn, corpus)
    result = {
        "title": "Finite-probe identifiability: analytic ker J_N against the measured invariant subspace",
        "paper": {"tables": ["tab:ident"], "figures": ["fig:ident"]},
        "corpus": corpus_info(data),
        "run": str(run_dir),
        "config": cfg.to_dict(),
        "synthetic": syn,
        "objects": corpus,
        "simulator": sim,
        "figures": ["ident.png"],
    }
    return write_results(out, EXPERIMENT, result)


def _figure(out: Path, syn: dict[str, Any] | None, corpus: list[dict[str, Any]]) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    if syn is not None:
        angles = [r["max_angle_deg"] for r in syn["states"] if r["max_angle_deg"] is not None]
        axes[0].hist(angles, bins=20)
        axes[0].set_title(f"synthetic: max principal angle over {syn['n_states']} states", fontsize=9)
        axes[0].set_xlabel("degrees")
    else:
        axes[0].text(0.5, 0.5, "no synthetic corpus", ha="center")
    ok = [r for r in corpus if "rank" in r]
    axes[1].bar(np.arange(len(ok)), [r["kernel_dim"] for r in ok])
    axes[1].set_xticks(np.arange(len(ok)), [r["name"] for r in ok], rotation=60, ha="right", fontsize=7)
    axes[1].set_ylabel("dim ker J_N (analytic tier)")
    ang = [np.nan if r.get("max_angle_deg") is None else r["max_angle_deg"] for r in ok]
    axes[2].bar(np.arange(len(ok)), ang)
    axes[2].set_xticks(np.arange(len(ok)), [r["name"] for r in ok], rotation=60, ha="right", fontsize=7)
    axes[2].set_ylim(0, 90)
    axes[2].set_ylabel("max angle [deg]")
    axes[2].set_title("analytic ker J_N vs simulator null space (rollouts)", fontsize=9)
    fig.tight_layout()
    fig.savefig(figure_path(out, "ident"), dpi=120)
    plt.close(fig)
