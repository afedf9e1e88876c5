"""``obsim report DIR``: per-object base rates, the two-tier table, a contact sheet.

Tables (printed, and written to ``DIR/report/report.json``):

* per object: scenes, candidates, executability rate, base success rate over
  all candidates and over the executable ones;
* the corpus summary: executability of nu's candidates, the base rate of the
  executable ones, the share with both jaws on the object, the effective
  sample size of w as a fraction of the pairs (``(sum w)^2 / (n sum w^2)``,
  over all pairs and per scene), instability-flagged rollouts and redrawn drops;
* analytic tier vs simulator over the executable grasps (the table of the
  paper's two-tier section, printed beside the paper's numbers
  :data:`PAPER_TWO_TIER`): analytic success rate (the wrench crate's success
  call on the fitted box), simulator success rate, agreement, analytic
  false-positive rate (the share of analytic successes that fail in the
  simulator), and the Pearson correlation of the quasi-static slip estimate
  with the dynamic slip (grasps where the analytic tier found contacts).

* per gripper (a corpus over a gripper family, manifest ``gripper_family``): per member its
  descriptor g, scenes, candidates, executability rate, base success rate over the executable
  candidates and the mean analytic margin over them.

``DIR/report/contact_sheet.png``: RGB and depth of every view of the first
scenes of the first fold.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from obdata import jsonfloat
from obdata.dataset import load_fold, load_manifest
from obsim.config import FOLD_NAMES

PAPER_TWO_TIER = {
    "analytic_success_rate": 0.68,
    "simulator_success_rate": 0.25,
    "agreement": 0.42,
    "analytic_false_positive_rate": 0.74,
    "slip_correlation": -0.02,
}
"""The paper's two-tier numbers (section "A Two-Tier Physics Stack", 320 matched grasps)."""

REPORT_KEYS = (
    "object_id",
    "success",
    "executable",
    "analytic_success",
    "analytic_slip",
    "analytic_miss",
    "slip",
    "weight",
    "unstable",
    "jaws_on_object",
    "pads_closed_on_object",
    "settle_redraws",
)


def ess_fraction(w: npt.NDArray[Any]) -> float | None:
    """Kish's effective sample size of weights as a fraction of their number."""
    w = np.asarray(w, dtype=np.float64).ravel()
    if w.size == 0 or not (w**2).sum() > 0:
        return None
    return float(w.sum() ** 2 / (w.size * (w**2).sum()))


def corpus_summary(data: dict[str, npt.NDArray[Any]]) -> dict[str, Any]:
    """Executability, base rate, jaws on the object, ESS of w, instability and redraws."""
    ex = data["executable"].astype(bool)
    succ = data["success"].astype(bool)
    w = data["weight"].astype(np.float64)
    per_scene = [ess_fraction(row) for row in w]
    n_ex = int(ex.sum())
    return {
        "scenes": int(ex.shape[0]),
        "candidates": int(ex.size),
        "executable_rate": float(ex.mean()) if ex.size else None,
        "success_rate_executable": float(succ[ex].mean()) if n_ex else None,
        "jaws_on_object_rate_executable": float(data["jaws_on_object"][ex].mean()) if n_ex else None,
        "pads_closed_on_object_rate_executable": float(data["pads_closed_on_object"][ex].mean())
        if n_ex
        else None,
        "analytic_miss_rate_executable": float(data["analytic_miss"][ex].astype(bool).mean())
        if n_ex
        else None,
        "ess_fraction": ess_fraction(w),
        "ess_fraction_per_scene_mean": float(np.mean([v for v in per_scene if v is not None]))
        if any(v is not None for v in per_scene)
        else None,
        "unstable_rollouts": int(data["unstable"][ex].sum()),
        "unstable_rate_executable": float(data["unstable"][ex].mean()) if n_ex else None,
        "redrawn_scenes": int((data["settle_redraws"] > 0).sum()),
        "redraws": int(data["settle_redraws"].sum()),
    }


def _pearson(a: npt.NDArray[Any], b: npt.NDArray[Any]) -> float | None:
    if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def two_tier_table(data: dict[str, npt.NDArray[Any]]) -> dict[str, Any]:
    """The analytic-vs-simulator comparison over executable grasps."""
    ex = data["executable"].astype(bool)
    sim = data["success"][ex].astype(bool)
    ana = data["analytic_success"][ex].astype(bool)
    n = int(ex.sum())
    q_slip = data["analytic_slip"][ex].astype(np.float64)
    d_slip = data["slip"][ex].astype(np.float64)
    finite = np.isfinite(q_slip)
    return {
        "grasps": n,
        "analytic_success_rate": float(ana.mean()) if n else None,
        "simulator_success_rate": float(sim.mean()) if n else None,
        "agreement": float((ana == sim).mean()) if n else None,
        "analytic_false_positive_rate": float((~sim[ana]).mean()) if ana.any() else None,
        "slip_correlation": _pearson(q_slip[finite], d_slip[finite]),
        "slip_pairs": int(finite.sum()),
    }


def per_object_table(data: dict[str, npt.NDArray[Any]], names: list[str]) -> list[dict[str, Any]]:
    """Scenes, candidates, executability and base success rate per object."""
    rows = []
    for oid, name in enumerate(names):
        sel = data["object_id"] == oid
        succ = data["success"][sel].astype(bool)
        ex = data["executable"][sel].astype(bool)
        rows.append(
            {
                "object_id": oid,
                "name": name,
                "scenes": int(sel.sum()),
                "candidates": int(succ.size),
                "executable_rate": float(ex.mean()) if ex.size else None,
                "success_rate": float(succ.mean()) if succ.size else None,
                "success_rate_executable": float(succ[ex].mean()) if ex.any() else None,
            }
        )
    return rows


def per_gripper_table(data: dict[str, npt.NDArray[Any]], members: list[list[float]]) -> list[dict[str, Any]]:
    """Per family member: its descriptor, scenes, candidates, executability, success and mean
    analytic margin of the executable candidates."""
    rows = []
    for k, g in enumerate(members):
        sel = data["gripper_id"] == k
        succ = data["success"][sel].astype(bool)
        ex = data["executable"][sel].astype(bool)
        margin = data["margin"][sel].astype(np.float64)
        rows.append(
            {
                "member": k,
                "gripper": [float(x) for x in g],
                "scenes": int(sel.sum()),
                "candidates": int(succ.size),
                "executable_rate": float(ex.mean()) if ex.size else None,
                "success_rate_executable": float(succ[ex].mean()) if ex.any() else None,
                "mean_margin_executable": float(margin[ex].mean()) if ex.any() else None,
            }
        )
    return rows


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def contact_sheet(
    rgb: npt.NDArray[np.uint8], depth: npt.NDArray[Any], path: Path, max_scenes: int = 4
) -> None:
    """Writes a PNG grid: for each scene a row of RGB views and a row of depth views."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = min(max_scenes, rgb.shape[0])
    v = rgb.shape[1]
    fig, axes = plt.subplots(2 * s, v, figsize=(1.3 * v, 2.6 * s), squeeze=False)
    for i in range(s):
        d = depth[i].astype(np.float32)
        hit = d < 3.9
        lo, hi = (float(d[hit].min()), float(d[hit].max())) if hit.any() else (0.0, 1.0)
        for j in range(v):
            axes[2 * i, j].imshow(rgb[i, j])
            axes[2 * i + 1, j].imshow(np.where(hit[j], d[j], hi), cmap="viridis", vmin=lo, vmax=hi)
            for ax in (axes[2 * i, j], axes[2 * i + 1, j]):
                ax.set_xticks([])
                ax.set_yticks([])
    fig.tight_layout(pad=0.2)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def report(directory: str | Path, out: Any = None) -> dict[str, Any]:
    """Computes the tables, prints them to ``out`` (default stdout), writes report.json and the PNG."""
    import sys

    stream = sys.stdout if out is None else out
    d = Path(directory)
    manifest = load_manifest(d)
    names = [o["name"] for o in manifest["objects"]]
    family = manifest.get("gripper_family")
    keys = REPORT_KEYS + (("gripper_id", "margin") if family is not None else ())
    parts = [load_fold(d, f, keys) for f, info in manifest["folds"].items() if info["scenes"] > 0]
    data = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    per_object = per_object_table(data, names)
    table = two_tier_table(data)
    summary = corpus_summary(data)
    print(f"dataset {d}: {len(data['object_id'])} scenes, corpus {manifest['corpus']}", file=stream)
    print("\ncorpus", file=stream)
    for k, v in summary.items():
        print(f"  {k:<34}{_fmt(v)}", file=stream)
    print("\nper-object base rates", file=stream)
    print(f"{'object':<22}{'scenes':>7}{'cands':>7}{'exec':>8}{'success':>9}{'succ|exec':>11}", file=stream)
    for r in per_object:
        print(
            f"{r['name']:<22}{r['scenes']:>7}{r['candidates']:>7}{_fmt(r['executable_rate']):>8}"
            f"{_fmt(r['success_rate']):>9}{_fmt(r['success_rate_executable']):>11}",
            file=stream,
        )
    per_gripper = per_gripper_table(data, family["members"]) if family is not None else None
    if per_gripper is not None and family is not None:
        print("\nper-gripper base rates (g: " + ", ".join(family["names"]) + ")", file=stream)
        print(
            f"{'member':<8}{'g':<44}{'scenes':>7}{'cands':>7}{'exec':>8}{'succ|exec':>11}{'margin':>8}",
            file=stream,
        )
        for r in per_gripper:
            g = " ".join(f"{x:.4g}" for x in r["gripper"])
            print(
                f"{r['member']:<8}{g:<44}{r['scenes']:>7}{r['candidates']:>7}{_fmt(r['executable_rate']):>8}"
                f"{_fmt(r['success_rate_executable']):>11}{_fmt(r['mean_margin_executable']):>8}",
                file=stream,
            )
    print("\nanalytic tier vs simulator (executable grasps)", file=stream)
    print(f"  {'':<30}{'here':>8}{'paper':>8}", file=stream)
    for k, v in table.items():
        print(f"  {k:<30}{_fmt(v):>8}{_fmt(PAPER_TWO_TIER.get(k)):>8}", file=stream)
    first = next(f for f in FOLD_NAMES if manifest["folds"].get(f, {}).get("scenes", 0) > 0)
    views = load_fold(d, first, ("rgb", "depth"))
    sheet = d / "report" / "contact_sheet.png"
    contact_sheet(views["rgb"], views["depth"], sheet)
    result = {
        "corpus": summary,
        "per_object": per_object,
        "two_tier": table,
        "two_tier_paper": PAPER_TWO_TIER,
        "contact_sheet": str(sheet.relative_to(d)),
    }
    if per_gripper is not None:
        result["per_gripper"] = per_gripper
    (d / "report" / "report.json").write_text(jsonfloat.dumps(result, indent=1) + "\n")
    print(f"\ncontact sheet: {sheet}", file=stream)
    return result
