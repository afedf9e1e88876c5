"""The results page (``docs/results.md``) from a study folder's JSON: every paper table
with the paper's numbers beside ours, per corpus, the scale and seeds, and the
headline claims checked against our numbers (agree / disagree, as measured).

Paper numbers are transcribed from the paper (section
Results) into :data:`PAPER`; nothing here computes a metric.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from obdata.jsonfloat import decode

PAPER: dict[str, Any] = {
    "proxy": {
        "majority": {"pooled": 0.500, "within": 0.500, "acc": 0.597},
        "ferrari_canny": {"pooled": 0.542, "within": 0.548, "acc": 0.612},
        "ours": {"pooled": 0.876, "within": 0.639, "acc": 0.784},
        "privileged_state": {"pooled": None, "within": 0.685, "acc": None},
    },
    "geosplit": {
        "ferrari_canny": {"single_box": 0.574, "curved": 0.473},
        "ours": {"single_box": 0.797, "curved": 0.891},
    },
    "selective": {
        "ferrari_canny": {"op": 0.503, "always": 0.665},
        "ours": {"op": 0.984, "always": 0.692},
        "random": 0.623,
    },
    "coverage": {
        0.05: {"coverage": 0.946, "precision": 0.792, "abstention": 0.823, "retained": 0.169},
        0.1: {"coverage": 0.897, "precision": 0.744, "abstention": 0.743, "retained": 0.235},
        0.2: {"coverage": 0.800, "precision": 0.673, "abstention": 0.598, "retained": 0.373},
    },
    "synthetic": {0.02: 0.979, 0.05: 0.949, 0.1: 0.901, 0.2: 0.802, 0.3: 0.700},
    "drift": {
        "fixed": {
            "marginal": 0.899,
            "worst_window": 0.702,
            "worst_object_segment": 0.720,
            "per_object_std": 0.111,
        },
        "aci": {
            "marginal": 0.900,
            "worst_window": 0.744,
            "worst_object_segment": 0.834,
            "per_object_std": 0.035,
        },
    },
    "frontier": {
        1.0: (0.004, 0.656, 0.725, 0.896, 0.643),
        3.0: (0.088, 0.622, 0.767, 0.892, 0.674),
        10.0: (0.280, 0.598, 0.870, 0.904, 0.736),
        30.0: (0.534, 0.582, 0.993, 0.897, 0.743),
        100.0: (3.286, 0.412, 0.956, 0.905, 0.367),
    },
    "point_estimate": {
        "ours": {"within": 0.639, "pooled": 0.876, "top1": 0.692, "selective": 0.984, "response": 0.221},
        "point_estimate": {
            "within": 0.527,
            "pooled": 0.705,
            "top1": 0.633,
            "selective": 0.651,
            "response": 0.0008,
        },
    },
    "ablations": {
        "full": (0.639, 0.875, 0.221),
        "uniform-budget": (0.511, 0.710, 0.002),
        "constant-z": (0.506, 0.615, 0.031),
        "k1": (0.602, 0.844, 0.174),
        "d16": (0.634, 0.873, 0.219),
        "d32": (0.587, 0.846, 0.185),
    },
    "loo_all": {"within": 0.541, "top1": 0.667, "cov_fixed": 0.728, "cov_aci": 0.883},
}


def _f(x: Any, nd: int = 3) -> str:
    if x is None:
        return "--"
    if isinstance(x, dict):
        v, ci = x.get("value"), x.get("ci95")
        if v is None:
            return "--"
        return f"{v:.{nd}f}" + (f" [{ci[0]:.{nd}f}, {ci[1]:.{nd}f}]" if ci else "")
    return f"{float(x):.{nd}f}"


def _val(x: Any) -> float | None:
    if isinstance(x, dict):
        v = x.get("value")
        return None if v is None else float(v)
    return None if x is None else float(x)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return [*out, ""]


def _load(res: Path, exp: str) -> dict[str, Any] | None:
    path = res / f"{exp}.json"
    return decode(json.loads(path.read_text())) if path.is_file() else None


def _e1(d: dict[str, Any]) -> list[str]:
    p = PAPER["proxy"]
    m = d["methods"]
    rows = []
    for name in ("random", "majority", "ferrari_canny", "ours", "privileged_state"):
        if name not in m:
            continue
        a = m[name]["all"]
        pp = p.get(name, {})
        rows.append(
            [
                name,
                _f(a["pooled_auc"]),
                _f(pp.get("pooled")),
                _f(a["within_auc"]),
                _f(pp.get("within")),
                _f(a["best_accuracy"]),
                _f(pp.get("acc")),
                _f(a["top1_success"]),
            ]
        )
    lines = [
        f"**Table proxy** (E1; test fold, {d['n_executable_pairs']} executable pairs, "
        f"base success rate {d['base_success_rate']:.3f}; paper 11,979 pairs, 0.597)",
        "",
    ]
    lines += _table(
        [
            "predictor",
            "pooled (ours)",
            "pooled (paper)",
            "within (ours)",
            "within (paper)",
            "best acc. (ours)",
            "best acc. (paper)",
            "top-1",
        ],
        rows,
    )
    g = PAPER["geosplit"]
    rows = [
        [
            name,
            _f(m[name]["single_box"]["pooled_auc"]),
            _f(g[name]["single_box"]),
            _f(m[name]["curved"]["pooled_auc"]),
            _f(g[name]["curved"]),
            _f(m[name]["single_box"]["within_auc"]),
            _f(m[name]["curved"]["within_auc"]),
        ]
        for name in ("ferrari_canny", "ours")
    ]
    lines += ["**Fig. geosplit** (pooled AUC by hull type; within-scene beside it)", ""]
    lines += _table(
        [
            "predictor",
            "single-box (ours)",
            "single-box (paper)",
            "curved (ours)",
            "curved (paper)",
            "within single-box",
            "within curved",
        ],
        rows,
    )
    lines += ["![geosplit](RES/geosplit.png) ![perobject](RES/perobject.png)", ""]
    lines += _e1_epsilon(d)
    return lines


def _e1_epsilon(d: dict[str, Any]) -> list[str]:
    """Three epsilon columns (true state, reconstructed state, exact L1 inradius) and the rows
    restricted to candidates that touch the fitted box (results written before these existed
    have neither, and the page says so)."""
    if "methods_touching" not in d or "exact_subsample" not in d:
        return ["(E1 written before the three epsilon columns: rerun E1 for them)", ""]
    m, t = d["methods"], d["methods_touching"]
    names = [n for n in ("ferrari_canny", "ferrari_canny_reconstructed", "ours") if n in m]
    rows = [
        [
            name,
            _f(m[name]["all"]["pooled_auc"]),
            _f(m[name]["all"]["within_auc"]),
            _f(t[name]["all"]["pooled_auc"]),
            _f(t[name]["all"]["within_auc"]),
        ]
        for name in names
    ]
    lines = [
        f"**E1, epsilon columns** (all executable pairs; pairs whose pads touch the fitted box: "
        f"{d['touching_pairs']} of {d['n_executable_pairs']})",
        "",
    ]
    lines += _table(["predictor", "pooled", "within", "pooled (touching)", "within (touching)"], rows)
    e = d["exact_subsample"]
    rows = [[name, _f(r["pooled_auc"]), _f(r["within_auc"])] for name, r in e["methods"].items()]
    lines += [
        f"**E1, exact L1 inradius** (qhull, {e['n_scenes']} test scenes drawn with seed {e['scene_seed']}, "
        f"{e['n_executable_pairs']} executable pairs; Spearman rank correlation of the support-function "
        f"epsilon with the exact one {_f(e['rank_correlation_support_vs_exact'])})",
        "",
    ]
    lines += _table(["predictor", "pooled", "within"], rows)
    return lines


def _e2(d: dict[str, Any]) -> list[str]:
    p = PAPER["selective"]
    m = d["methods"]
    rows = [
        [
            f"{d['act_rate']:.2f} (selective)",
            _f(m["ferrari_canny"]["operating_point"]),
            _f(p["ferrari_canny"]["op"]),
            _f(m["ours"]["operating_point"]),
            _f(p["ours"]["op"]),
        ],
        [
            "1.00 (always act)",
            _f(m["ferrari_canny"]["always_act"]),
            _f(p["ferrari_canny"]["always"]),
            _f(m["ours"]["always_act"]),
            _f(p["ours"]["always"]),
        ],
        ["random grasp (always)", _f(m["random"]["always_act"]), _f(p["random"]), "", ""],
    ]
    lines = [f"**Table selective** (E2; {d['n_scenes_can_act']} test scenes that can act; paper 1,997)", ""]
    lines += _table(
        ["act rate", "Ferrari-Canny (ours)", "Ferrari-Canny (paper)", "ours", "ours (paper)"], rows
    )
    return [*lines, "![riskcov](RES/riskcov.png)", ""]


def _e3(d: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    syn = d.get("synthetic")
    if syn is not None:
        rows = [
            [
                f"{r['target']:.2f}",
                _f(r["coverage"]),
                _f(PAPER["synthetic"].get(r["alpha"])),
                _f(r["exact_k_over_n_plus_1"], 4),
                _f(r["selected_action"]["executed_failure_rate"]),
                _f(r["selected_action"]["act_rate"]),
            ]
            for r in syn["levels"]
        ]
        n_test = syn["corpus"]["scenes"].get("test")
        lines += [
            f"**Fig. coverage, synthetic oracle** (E3; one-per-scene, {n_test} test points, "
            "interval over test points given the calibration)",
            "",
        ]
        lines += _table(
            [
                "target",
                "coverage (ours)",
                "coverage (paper)",
                "k/(n+1)",
                "selected-action P(act and fail)",
                "selected-action act rate",
            ],
            rows,
        )
    rows = []
    for r in d["levels"]:
        a = r["all_pairs"]
        pc = PAPER["coverage"].get(r["alpha"], {})
        one = r["one_per_scene"].get("coverage")
        rows.append(
            [
                f"{r['alpha']:.2f}",
                _f(a["pair_coverage"]),
                _f(pc.get("coverage")),
                _f(one),
                _f(a["singleton_precision"]),
                _f(pc.get("precision")),
                _f(a["abstention_rate"]),
                _f(pc.get("abstention")),
                _f(a["retained_fraction"]),
                _f(pc.get("retained")),
            ]
        )
    lines += [
        "**Table coverage** (E3; all-pairs calibration: descriptive, as the paper's; one-per-scene "
        "beside it is the theorem's setting)",
        "",
    ]
    lines += _table(
        [
            "alpha",
            "pair cov. (ours)",
            "(paper)",
            "one-per-scene cov.",
            "singleton prec.",
            "(paper)",
            "abstention",
            "(paper)",
            "retained",
            "(paper)",
        ],
        rows,
    )
    dr = d["drift"]
    p = PAPER["drift"]
    rows = [
        [
            key.replace("_", " "),
            _f(dr["fixed"][key]),
            _f(p["fixed"][key]),
            _f(dr["aci"][key]),
            _f(p["aci"][key]),
        ]
        for key in ("marginal", "worst_window", "worst_object_segment", "per_object_std")
    ]
    lines += [
        f"**Table drift** (E3; {dr['n_decisions']} object-sorted test decisions, window {dr['window']} "
        f"(paper 16,000 and 500), alpha {dr['alpha']}, gamma {dr['gamma']})",
        "",
    ]
    lines += _table(["", "fixed (ours)", "fixed (paper)", "ACI (ours)", "ACI (paper)"], rows)
    return [*lines, "![coverage](RES/coverage.png) ![drift](RES/drift.png)", ""]


def _e4(d: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    syn = d.get("synthetic")
    if syn is not None:
        lines += [
            f"**Fig. ident** (E4, synthetic oracle, {syn['n_states']} test states, "
            f"{syn['n_probes']} probes): "
            f"rank recovered at {syn['rank_recovered']}/{syn['n_states']} states, null dimension at "
            f"{syn['kernel_dim_recovered']}/{syn['n_states']}; principal angle to the closed-form kernel: "
            f"mean {_f(syn['mean_max_angle_deg'], 6)} deg, max {_f(syn['max_angle_deg'], 6)} deg "
            "(paper: mean 0.013, max 0.056 deg, rank and null dimension exact).",
            "",
        ]
    sim = d.get("simulator")
    rows = []
    for r in d.get("objects", []):
        dims = "--"
        if sim is not None and r.get("sim_scenes"):
            dims = ", ".join(
                f"{m}/{a}" for m, a in zip(r["sim_kernel_dim"], r["sim_analytic_kernel_dim"], strict=True)
            )
        rows.append(
            [
                r["name"],
                str(r.get("rank", "--")),
                str(r.get("kernel_dim", "--")),
                dims,
                _f(r.get("max_angle_deg"), 1),
            ]
        )
    if rows:
        lines += [
            "**Table ident** (E4; analytic tier J_N at the first test scene of each object, that scene's "
            "candidates as probes; the paper's probe set is not in its artifact)",
            "",
        ]
        if sim is not None:
            lines += [
                f"Simulator columns: {sim['scenes_per_object']} test scene(s) per object, the first "
                f"{sim['probes']} executable candidates as probes, central differences of "
                f"({', '.join(sim['outcomes'])}) from MuJoCo rollouts with step {sim['step']:g} along "
                f"{len(sim['coordinates'])} state coordinates (not perturbed: "
                f"{', '.join(sim['not_perturbed'])}), null space at relative tolerance {sim['rel_tol']:g}; "
                "dim ker measured/analytic (same probes, same coordinates) per scene, and the largest "
                "principal angle between the two (min of the two dimensions many; 0 when the smaller "
                f"lies in the larger). {sim['rollouts']} rollouts, {sim['seconds']:.0f} s.",
                "",
            ]
        lines += _table(
            ["object", "rank J_N", "dim ker J_N", "dim ker sim/analytic", "max angle [deg]"], rows
        )
    return [*lines, "![ident](RES/ident.png)", ""]


def _e5(d: dict[str, Any]) -> list[str]:
    rows = []
    for r in d["rows"]:
        p = PAPER["frontier"].get(r["beta"], (None,) * 5)
        f = r["filter_alpha_0.1"]
        rows.append(
            [
                f"{r['beta']:g}",
                _f(r["R_nats"]),
                _f(p[0]),
                _f(r["D_succ"]),
                _f(p[1]),
                _f(r["D_sum"]),
                _f(p[2]),
                _f(f["pair_coverage"]),
                _f(p[3]),
                _f(f["abstention_rate"]),
                _f(p[4]),
            ]
        )
    lines = [
        "**Table frontier** (E5; R and D on the test fold by the training scorer, coverage/abstention "
        "on test, all-pairs filter at alpha = 0.1)",
        "",
    ]
    lines += _table(
        [
            "beta",
            "R (ours)",
            "R (paper)",
            "D_succ",
            "(paper)",
            "sum D",
            "(paper)",
            "coverage",
            "(paper)",
            "abstention",
            "(paper)",
        ],
        rows,
    )
    return [*lines, "![frontier](RES/frontier.png)", ""]


def _e6(d: dict[str, Any]) -> list[str]:
    ap = d["active_perception"]
    red = ap["reductions"]
    pv = d.get("paper_values", {})
    rows = [
        ["random second view", _f(red["random_view"]), _f(pv.get("random_view_reduction"))],
        [
            "chosen by alpha_omega (independent scoring)",
            _f(red["chosen_view"]),
            _f(pv.get("chosen_view_reduction")),
        ],
        ["oracle argmax IG (independent scoring)", _f(red["oracle_view_independent"]), "--"],
        ["oracle, reusing the selection draw", _f(red["oracle_view_reusing_selection_draw"]), "(discarded)"],
    ]
    lines = [
        f"**E6 active perception** (reduction of ambiguity U by a second view; {ap['n_scenes']} test scenes, "
        f"{ap['n_viewpoints']} ring views, K = {ap['k']})",
        "",
    ]
    lines += _table(["second view", "reduction (ours)", "(paper)"], rows)
    lines += _probe_update(d.get("probe_update"))
    return [*lines, *(f"![{f[:-4]}](RES/{f})" for f in d.get("figures", [])), ""]


def _probe_update(pu: Any) -> list[str]:
    """The probe-update table of E6 (synthetic oracle), when the JSON has one."""
    if not isinstance(pu, dict):
        return []
    paper = pu.get("paper", {})
    conds = pu["conditions"]
    rows = []
    for name, label in (
        ("without_probe_assimilation", "without assimilation"),
        ("with_probe_assimilation", "with assimilation"),
    ):
        for mode, how, ref in (
            ("without_abstention", "always act", _f(paper.get("success_without_abstention"))),
            (
                "with_abstention",
                "abstain (filter)",
                f"{_f(paper.get('success_with_abstention'))} ({paper.get('abstained', '?')} abstained)",
            ),
        ):
            c = conds[name][mode]
            paper_cell = ref if name == "with_probe_assimilation" else "--"
            rows.append(
                [
                    f"{label}, {how}",
                    str(c["acted"]),
                    str(c["abstained"]),
                    _f(c["success_when_acting"]),
                    paper_cell,
                ]
            )
    cal = pu.get("calibration", {})
    diff = pu.get("paired_success_difference", {}).get("without_abstention")
    shift = pu.get("posterior_mean_shift", {})
    return [
        "",
        f"**E6 probe update** (synthetic oracle, {pu.get('episodes')} episodes, {pu.get('candidates')} "
        f"candidates, K = {pu.get('k')}; filter {cal.get('protocol')} at alpha = {cal.get('alpha')}, "
        f"q_hat {_f(cal.get('q_hat'))}; posterior mean shift {_f(shift.get('mean'))} mean, "
        f"{_f(shift.get('max'))} max; {pu.get('updates_diverged', 0)} updates diverged)",
        "",
        *_table(["condition", "acted", "abstained", "success when acting (ours)", "(paper)"], rows),
        f"Paired difference with minus without assimilation, always acting: {_f(diff)}.",
        "",
    ]


def _e7(d: dict[str, Any]) -> list[str]:
    p = PAPER["point_estimate"]
    rows = []
    for name, m in d["models"].items():
        pp = p[name]
        rows.append(
            [
                name,
                _f(m["within_auc"]),
                _f(pp["within"]),
                _f(m["pooled_auc"]),
                _f(pp["pooled"]),
                _f(m["top1_success"]),
                _f(pp["top1"]),
                _f(m["selective_success"]),
                _f(pp["selective"]),
                _f(m["action_response"], 4),
                _f(pp["response"], 4),
            ]
        )
    lines = ["**E7 point estimate** (test fold)", ""]
    return lines + _table(
        [
            "model",
            "within",
            "(paper)",
            "pooled",
            "(paper)",
            "top-1",
            "(paper)",
            "selective@0.25",
            "(paper)",
            "response",
            "(paper)",
        ],
        rows,
    )


def _e8(d: dict[str, Any]) -> list[str]:
    rows = []
    for r in d["rows"]:
        p = PAPER["ablations"].get(r["variant"], (None, None, None))
        rows.append(
            [
                r["variant"],
                _f(r["within_auc"]),
                _f(p[0]),
                _f(r["pooled_auc"]),
                _f(p[1]),
                _f(r["action_response"], 4),
                _f(p[2]),
            ]
        )
    lines = ["**Table ablations** (E8; test fold)", ""]
    return lines + _table(["variant", "within", "(paper)", "pooled", "(paper)", "response", "(paper)"], rows)


def _e10(d: dict[str, Any]) -> list[str]:
    def g(row: dict[str, Any]) -> str:
        m = row["gripper"]
        pads = f"{1000 * m['pad_width_m']:.0f}x{1000 * m['pad_height_m']:.0f} mm"
        force, mu = m["max_grip_force_n"], m["pad_friction"]
        return f"{1000 * m['max_opening_m']:.0f} mm, {force:.0f} N, pads {pads}, mu {mu:.2f}"

    rows = []
    for r in d["rows"]:
        mo, df = r["models"], r["differences"]
        rows.append(
            [
                f"{r['held_out']} ({g(r)})",
                str(r["n_train_scenes"]),
                " / ".join(_f(mo[k]["within_auc"]["value"]) for k in ("family", "own", "other")),
                _f(df["family_minus_other"]),
                _f(df["family_over_own"]),
                " / ".join(_f(mo[k]["selective_success"]["value"]) for k in ("family", "own", "other")),
                " / ".join(_f(mo[k]["filter"]["pair_coverage"]["value"]) for k in ("family", "own", "other")),
            ]
        )
    p = d["pooled"]
    w, df = p["within_auc"], p["differences"]
    rows.append(
        [
            "pooled over the held-out grippers",
            "",
            " / ".join(_f(w[k]["value"]) for k in ("family", "own", "other")),
            _f(df["family_minus_other"]),
            _f(df["family_over_own"]),
            "",
            "",
        ]
    )
    goals = d.get("goals", {})
    fam = d.get("family_corpus")
    trained_on = (
        "the other grippers"
        if not fam
        else f"the dense family corpus `{fam.get('data', '')}` (every member whose descriptor is not the "
        "held-out gripper's)"
    )
    n_test = d["corpus"].get("scenes", {}).get("test")
    n_both = p["differences"]["family_minus_other"].get("n")
    lines = [
        "Beyond the paper (issue 19): leave-one-gripper-out on a corpus over a family of "
        f"{len(d.get('members', []))} parallel-jaw grippers (`{d['corpus'].get('data', '')}`, "
        f"{n_test} test scenes, {n_both} of them with both outcomes; fits `{d.get('fit_config', '')}`). "
        f"For each held-out gripper: the family head conditioned on g and trained on {trained_on}, with as "
        "many training scenes as the gripper's own head, the gripper's own head, and the head of the next "
        "gripper in the family, all scored on the held-out gripper's test scenes; each filter calibrated on "
        "its model's own training grippers at the drift level. Cells: value [95% scene-clustered interval].",
        "",
    ]
    lines += _table(
        [
            "held-out gripper",
            "train scenes",
            "within AUC family / own / other",
            "family - other",
            "family / own",
            "selective success",
            "pair coverage",
        ],
        rows,
    )
    lines += [
        f"Goals: family >= 0.9 x own: {_verdict(goals.get('family_at_least_0.9_of_own'), 'met', 'NOT met')}; "
        "family above the other gripper's head with the interval of the difference above 0: "
        f"{_verdict(goals.get('family_above_other_interval'), 'met', 'NOT met')}.",
        "",
    ]
    return lines


def _e9(d: dict[str, Any]) -> list[str]:
    rows = [
        [
            r["name"],
            str(r["n_test_scenes"]),
            _f(r["base_rate"], 2),
            _f(r["within_auc"]),
            _f(r["top1_success"]),
            _f(r["coverage_fixed"]),
            _f(r["coverage_aci"]),
        ]
        for r in d["rows"]
    ]
    p = PAPER["loo_all"]
    rows.append(
        [
            "paper, all 13 objects",
            "",
            "",
            _f(p["within"]),
            _f(p["top1"]),
            _f(p["cov_fixed"]),
            _f(p["cov_aci"]),
        ]
    )
    lines = ["**Table loo** (E9; each row a model trained without that object)", ""]
    return lines + _table(
        ["held-out object", "test scenes", "base", "within", "top-1", "cov. fixed", "cov. ACI"], rows
    )


def _verdict(ok: bool | None, yes: str = "agrees", no: str = "does NOT agree") -> str:
    return "n/a (not measured)" if ok is None else (yes if ok else no)


def _action_responses(e7: dict[str, Any], e8: dict[str, Any]) -> tuple[Any, Any, Any]:
    """(full model, uniform budget, point estimate) action responses from E8's rows and E7."""
    full = e8["rows"][0]["action_response"]
    uni = next((r["action_response"] for r in e8["rows"] if r["variant"] == "uniform-budget"), None)
    return full, uni, e7["models"]["point_estimate"]["action_response"]


def headline_checks(res: Path) -> list[tuple[str, bool | None, str]]:
    """(claim, agrees?, our numbers) for the issue's headline claims."""
    out: list[tuple[str, bool | None, str]] = []
    e1, e2, e3 = _load(res, "E1"), _load(res, "E2"), _load(res, "E3")
    e7, e8 = _load(res, "E7"), _load(res, "E8")
    if e1 is not None:
        fc, ours = e1["methods"]["ferrari_canny"], e1["methods"]["ours"]
        w, c = fc["all"]["within_auc"], fc["curved"]["pooled_auc"]
        near = w["ci95"] is not None and w["ci95"][0] <= 0.5 <= w["ci95"][1]
        out.append(("analytic within-scene AUC near chance (95% CI contains 0.5)", near, _f(w)))
        out.append(("analytic pooled AUC below chance on curved objects", (_val(c) or 1.0) < 0.5, _f(c)))
        ow = ours["all"]["within_auc"]
        above = ow["ci95"] is not None and w["value"] is not None and ow["ci95"][0] > w["value"]
        out.append(
            (
                "ours well above the analytic score within scene (our CI above its value)",
                above,
                f"ours {_f(ow)} vs analytic {_f(w)}",
            )
        )
    if e2 is not None:
        m = e2["methods"]
        o_op, o_all = _val(m["ours"]["operating_point"]), _val(m["ours"]["always_act"])
        f_op, f_all = _val(m["ferrari_canny"]["operating_point"]), _val(m["ferrari_canny"]["always_act"])
        ok = None if None in (o_op, o_all, f_op, f_all) else bool(o_op > o_all and f_op <= f_all)  # type: ignore[operator]
        out.append(
            (
                "selective success rises as the act rate falls for ours, not for the analytic score",
                ok,
                f"ours {_f(o_op)} at 0.25 vs {_f(o_all)} always; analytic {_f(f_op)} vs {_f(f_all)}",
            )
        )
    if e3 is not None and e3.get("synthetic") is not None:
        lv = e3["synthetic"]["levels"]
        n_test = int(e3["synthetic"]["corpus"]["scenes"].get("test", 0))

        def bound(r: dict[str, Any]) -> float:
            # 3 x the standard error of score.py: sqrt(a(1-a)/(n_cal+2) + a(1-a)/n_test)
            a = float(r["alpha"])
            return float(
                3.0 * (a * (1 - a) / (int(r["n_calibration"]) + 2) + a * (1 - a) / max(n_test, 1)) ** 0.5
            )

        ok = all(abs((_val(r["coverage"]) or 0.0) - r["target"]) <= bound(r) for r in lv)
        out.append(
            (
                "synthetic coverage tracks 0.98/0.95/0.90/0.80/0.70 (within 3 standard errors of "
                "calibration + test sampling)",
                ok,
                "/".join(_f(r["coverage"]["value"]) for r in lv),
            )
        )
    if e7 is not None and e8 is not None:
        full, uni, pe = _action_responses(e7, e8)
        ok = (
            None
            if uni is None or full is None or pe is None
            else bool(uni < 0.25 * full and pe < 0.25 * full)
        )
        out.append(
            (
                "uniform budget and point estimate collapse action response (< 1/4 of the full model's)",
                ok,
                f"full {_f(full, 4)}, uniform {_f(uni, 4)}, point estimate {_f(pe, 4)}",
            )
        )
    return out


def goal_checks(res: Path) -> list[tuple[str, bool | None, str]]:
    """(goal, met?, our numbers) for the study's goals on one corpus (docs/study.md, "Goals"):
    the filter at alpha 0.1, selection at the E2 act rate, ranking against the analytic score,
    the action response of E7/E8 and the leave-one-object-out ACI coverage of E9. None: the
    experiment or the number is missing."""
    out: list[tuple[str, bool | None, str]] = []
    e1, e2, e3 = _load(res, "E1"), _load(res, "E2"), _load(res, "E3")
    e7, e8, e9 = _load(res, "E7"), _load(res, "E8"), _load(res, "E9")
    if e3 is not None:
        lv = next((r for r in e3.get("levels", []) if abs(float(r["alpha"]) - 0.1) < 1e-9), None)
        if lv is not None:
            ap = lv["all_pairs"]
            ab, cov, prec = (
                _val(ap["abstention_rate"]),
                _val(ap["pair_coverage"]),
                _val(ap["singleton_precision"]),
            )
            ok = (
                None
                if ab is None or cov is None
                else bool(ab < 0.90 and abs(cov - 0.90) <= 0.02 and prec is not None and prec >= 0.75)
            )
            out.append(
                (
                    "filter at alpha 0.1: abstention < 0.90, pairwise coverage within 0.02 of 0.90, "
                    "singleton precision >= 0.75",
                    ok,
                    f"abstention {_f(ap['abstention_rate'])}, coverage {_f(ap['pair_coverage'])}, "
                    f"precision {_f(ap['singleton_precision'])}",
                )
            )
    if e2 is not None:
        m = e2["methods"]["ours"]
        op, always = _val(m["operating_point"]), _val(m["always_act"])
        out.append(
            (
                f"selection: success at act rate {e2.get('act_rate')} >= always acting + 0.15",
                None if op is None or always is None else bool(op >= always + 0.15),
                f"{_f(m['operating_point'])} vs {_f(m['always_act'])}",
            )
        )
    if e1 is not None:
        ours, fc = e1["methods"]["ours"]["all"], e1["methods"]["ferrari_canny"]["all"]
        ow, fw = ours["within_auc"], fc["within_auc"]
        above = (
            None if ow.get("ci95") is None or fw.get("value") is None else bool(ow["ci95"][0] > fw["value"])
        )
        out.append(
            (
                "ranking: our within-scene AUC's interval above the analytic score's value",
                above,
                f"ours {_f(ow)} vs analytic {_f(fw)}",
            )
        )
        pooled = _val(ours["pooled_auc"])
        out.append(
            (
                "ranking: pooled AUC >= 0.80",
                None if pooled is None else pooled >= 0.80,
                _f(ours["pooled_auc"]),
            )
        )
    if e7 is not None and e8 is not None:
        full, uni, pe = _action_responses(e7, e8)
        out.append(
            (
                "E7/E8: the full model's action response above the uniform budget's and the point estimate's",
                None if None in (full, uni, pe) else bool(full > uni and full > pe),
                f"full {_f(full, 4)}, uniform {_f(uni, 4)}, point estimate {_f(pe, 4)}",
            )
        )
    if e9 is not None and e9.get("rows"):
        covs = [float(r["coverage_aci"]) for r in e9["rows"] if r.get("coverage_aci") is not None]
        mean = sum(covs) / len(covs) if covs else None
        out.append(
            (
                "E9: leave-one-object-out ACI coverage >= 0.88 on average",
                None if mean is None else mean >= 0.88,
                f"{_f(mean)} over {len(covs)} objects",
            )
        )
    return out


def _fit_scale_lines(meta: dict[str, Any]) -> list[str]:
    """The fits that saw fewer training scenes than the main model (study.json ``fit_scale``)."""
    scale: dict[str, str] = meta.get("fit_scale") or {}
    small: dict[str, list[str]] = {}
    for name, how in scale.items():
        if how != "full":
            small.setdefault(how, []).append(name)
    if not small:
        return []
    full = ", ".join(n for n, how in scale.items() if how == "full")
    parts = "; ".join(f"{', '.join(names)} on the {how} of the training fold" for how, names in small.items())
    return [
        f"Fit scale: {full} train on the whole training fold; {parts}. A comparison of the main "
        "model with one of these mixes the variant's effect with that of less data.",
        "",
    ]


def write_results_doc(study_dir: Path, doc: Path, meta: dict[str, Any]) -> Path:
    lines = [
        "# Results: the study beside the paper",
        "",
        f"Generated by `obtrain results-doc` from `{study_dir}` (study `{meta.get('study')}`, config "
        f"`{meta.get('config')}`). Scale: {meta.get('scale')}. Training seeds {meta.get('seeds')}; "
        f"{meta.get('parallel_fits')} fits at a time x {meta.get('threads')} torch thread(s) on "
        f"{meta.get('cpu_count')} CPUs; wall time of this invocation "
        f"{meta.get('timings_s', {}).get('total', 0):.0f} s (fits run {meta.get('fits_run', '?')}, reused "
        f"from an earlier invocation {meta.get('fits_reused', '?')}).",
        *([f"Note: {meta['note']}.", ""] if meta.get("note") else []),
        *_fit_scale_lines(meta),
        *(
            [
                "This page comes from the CI-scale run (`make study-small`): a 481-scene corpus and "
                "4-epoch small-CNN fits, orders of magnitude below the paper's training; it shows "
                "the pipeline end to end and where this scale agrees or not, not a replication. "
                "`make study` / `make paper` regenerate it at their scales.",
                "",
            ]
            if meta.get("study") == "study-small"
            else []
        ),
        "Intervals are 95% scene-clustered bootstrap intervals (test scenes resampled; calibration held "
        "fixed); the paper gives none. Seeds and protocols: `obtrain.experiments.common`.",
        "",
    ]
    # A hand-written reading of the numbers, kept beside the JSON it discusses, so that
    # regenerating the page keeps it.
    discussion = study_dir / "discussion.md"
    if discussion.is_file():
        lines += [discussion.read_text().rstrip(), ""]
    for corpus in meta.get("corpora", []):
        res = study_dir / corpus / "results"
        lines += [f"## Corpus: {corpus}", ""]
        checks = headline_checks(res)
        if checks:
            lines += ["### Headline claims", ""]
            lines += _table(["claim", "verdict", "ours"], [[c, _verdict(ok), s] for c, ok, s in checks])
        goals = goal_checks(res)
        if goals:
            lines += ["### Goals of the study", ""]
            lines += _table(
                ["goal", "met", "ours"], [[g, _verdict(ok, "met", "NOT met"), s] for g, ok, s in goals]
            )
        for exp, fn in (
            ("E1", _e1),
            ("E2", _e2),
            ("E3", _e3),
            ("E4", _e4),
            ("E5", _e5),
            ("E6", _e6),
            ("E7", _e7),
            ("E8", _e8),
            ("E9", _e9),
        ):
            d = _load(res, exp)
            if d is None:
                continue
            lines += [f"### {exp}: {d.get('title', '')}", ""]
            rel = os.path.relpath(res, doc.parent)
            lines += [ln.replace("RES/", f"{rel}/") for ln in fn(d)]
    # experiments beyond the paper, run on their own corpora (E10: a gripper family)
    beyond = [
        (exp, fn, d) for exp, fn in (("E10", _e10),) if (d := _load(study_dir / "beyond", exp)) is not None
    ]
    if beyond:
        lines += ["## Beyond the paper", ""]
    for exp, fn, d in beyond:
        lines += [f"### {exp}: {d.get('title', '')}", "", *fn(d)]
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(lines) + "\n")
    return doc
