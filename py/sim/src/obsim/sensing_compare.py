"""``obsim compare-sensing ON OFF``: the closed loop with sensing on against sensing off on the
same scenes (docs/sensing.md, "Sensing on and off in the closed loop").

Both inputs are ``obtrain closed-loop --out`` results of the same scenes (same ``--seed``,
``--scenes`` and sim config), one against a node with ``sense_budget >= 1`` and one against the
same node config with ``sense_budget = 0``. Scene i is then the same MuJoCo scene in both (its
stream ``SeedSequence([seed, 4, i])``), so the comparison is paired:

- each run's act rate, success when acting and successes per scene;
- the differences on - off, with a scene-paired bootstrap interval (``bootstrap`` resamples of
  the scene indices, ``numpy.random.default_rng(bootstrap_seed)``);
- the scenes that sensed in the ON run, split by the two runs' verdicts (act/abstain in each),
  with the success of the scenes that only the ON run acted on: what sensing added;
- the scenes that did not sense but whose verdict still differs between the runs: the adaptive
  level alpha_t follows the feedback, which differs once one run acts where the other does not,
  so these scenes measure the part of the difference that is not the second view.

A pair of results that are not the same scenes is refused naming the first scene that differs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from obdata.jsonfloat import decode


class CompareError(ValueError):
    """Two closed-loop results that cannot be compared (not the same scenes, a malformed file)."""


def _load(path: Path) -> dict[str, Any]:
    try:
        res = decode(json.loads(Path(path).read_text()))
    except (OSError, json.JSONDecodeError) as e:
        raise CompareError(f"{path}: not a closed-loop result ({e})") from None
    if not isinstance(res, dict) or not isinstance(res.get("scenes"), list) or not res["scenes"]:
        raise CompareError(f"{path}: not a closed-loop result (no 'scenes' list)")
    return res


def _arrays(scenes: list[dict[str, Any]]) -> dict[str, npt.NDArray[Any]]:
    acted = np.array([s["verdict"] == "act" for s in scenes])
    success = np.array([bool(s.get("success")) for s in scenes]) & acted
    sensed = np.array([len(s.get("verdicts", [])) > 1 for s in scenes])
    return {"acted": acted, "success": success, "sensed": sensed}


def _stats(acted: npt.NDArray[np.bool_], success: npt.NDArray[np.bool_]) -> dict[str, float | None]:
    n_act = int(acted.sum())
    return {
        "act_rate": float(acted.mean()),
        "success_when_acting": float(success.sum() / n_act) if n_act else None,
        "successes_per_scene": float(success.mean()),
    }


def compare(on_path: Path, off_path: Path, bootstrap: int = 1000, bootstrap_seed: int = 0) -> dict[str, Any]:
    """The paired comparison of the module docstring."""
    on, off = _load(on_path), _load(off_path)
    s_on, s_off = on["scenes"], off["scenes"]
    if len(s_on) != len(s_off):
        raise CompareError(f"{on_path} has {len(s_on)} scenes, {off_path} {len(s_off)}: not the same scenes")
    for i, (a, b) in enumerate(zip(s_on, s_off, strict=True)):
        if (a.get("scene_id"), a.get("object_id")) != (b.get("scene_id"), b.get("object_id")):
            raise CompareError(
                f"scene {i}: {on_path} has scene {a.get('scene_id')} (object {a.get('object_id')}), "
                f"{off_path} scene {b.get('scene_id')} (object {b.get('object_id')}): not the same scenes"
            )
    x, y = _arrays(s_on), _arrays(s_off)
    if y["sensed"].any():
        raise CompareError(f"{off_path}: {int(y['sensed'].sum())} scenes sensed, expected a sensing-off run")
    n = len(s_on)
    st_on, st_off = _stats(x["acted"], x["success"]), _stats(y["acted"], y["success"])

    names = ("act_rate", "success_when_acting", "successes_per_scene")

    def diffs(idx: npt.NDArray[np.int64]) -> tuple[float, float, float]:
        a, b = _stats(x["acted"][idx], x["success"][idx]), _stats(y["acted"][idx], y["success"][idx])
        out = []
        for key in names:
            va, vb = a[key], b[key]
            out.append(np.nan if va is None or vb is None else float(va) - float(vb))
        return out[0], out[1], out[2]

    point = diffs(np.arange(n))
    difference: dict[str, Any] = {
        k: {"value": None if np.isnan(v) else v, "ci95": None} for k, v in zip(names, point, strict=True)
    }
    if bootstrap > 0 and n > 1:
        rng = np.random.default_rng(bootstrap_seed)
        reps = np.array([diffs(rng.integers(0, n, n)) for _ in range(bootstrap)])
        for j, k in enumerate(names):
            col = reps[:, j][np.isfinite(reps[:, j])]
            if col.size:
                difference[k]["ci95"] = [float(np.quantile(col, 0.025)), float(np.quantile(col, 0.975))]
    sensed = x["sensed"]
    only_on = sensed & x["acted"] & ~y["acted"]
    only_off = sensed & ~x["acted"] & y["acted"]
    differ = ~sensed & (x["acted"] != y["acted"])

    def count(mask: npt.NDArray[np.bool_]) -> int:
        return int(mask.sum())

    return {
        "on": str(on_path),
        "off": str(off_path),
        "scenes": n,
        "bootstrap": {"resamples": bootstrap, "seed": bootstrap_seed, "unit": "scene"},
        "sensing_on": {**st_on, "acted": count(x["acted"]), "scenes_sensed": count(sensed)},
        "sensing_off": {**st_off, "acted": count(y["acted"])},
        "difference_on_minus_off": difference,
        "sensed_scenes": {
            "n": count(sensed),
            "act_in_both": count(sensed & x["acted"] & y["acted"]),
            "abstain_in_both": count(sensed & ~x["acted"] & ~y["acted"]),
            "act_only_with_sensing": count(only_on),
            "act_only_without_sensing": count(only_off),
            "success_of_act_only_with_sensing": (
                float(x["success"][only_on].mean()) if only_on.any() else None
            ),
            "success_when_acting_on": (
                float(x["success"][sensed & x["acted"]].mean()) if (sensed & x["acted"]).any() else None
            ),
            "success_when_acting_off": (
                float(y["success"][sensed & y["acted"]].mean()) if (sensed & y["acted"]).any() else None
            ),
        },
        "unsensed_scenes_with_different_verdicts": count(differ),
    }


def format_comparison(res: dict[str, Any]) -> str:
    """The comparison as the lines ``obsim compare-sensing`` prints."""

    def f(v: float | None) -> str:
        return "  n/a" if v is None else f"{v:.3f}"

    def ci(d: dict[str, Any]) -> str:
        c = d["ci95"]
        return "" if c is None else f"  [{c[0]:+.3f}, {c[1]:+.3f}]"

    on, off, d, ss = (
        res["sensing_on"],
        res["sensing_off"],
        res["difference_on_minus_off"],
        res["sensed_scenes"],
    )
    lines = [
        f"sensing on vs off: {res['scenes']} scenes, {on['scenes_sensed']} sensed",
        "                       on      off     on - off (95% scene bootstrap)",
    ]
    for key, label in (
        ("act_rate", "act rate"),
        ("success_when_acting", "success when acting"),
        ("successes_per_scene", "successes per scene"),
    ):
        v = d[key]["value"]
        dv = "   n/a" if v is None else f"{v:+.3f}"
        lines.append(f"  {label:<20} {f(on[key])}   {f(off[key])}   {dv}{ci(d[key])}")
    lines.append(
        f"  sensed scenes: act in both {ss['act_in_both']}, abstain in both {ss['abstain_in_both']}, "
        f"act only with sensing {ss['act_only_with_sensing']} "
        f"(success {f(ss['success_of_act_only_with_sensing'])}), "
        f"act only without {ss['act_only_without_sensing']}"
    )
    lines.append(
        f"  unsensed scenes with different verdicts (alpha_t follows feedback): "
        f"{res['unsensed_scenes_with_different_verdicts']}"
    )
    return "\n".join(lines)


__all__ = ["CompareError", "compare", "format_comparison"]
