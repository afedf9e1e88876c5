"""The study at CI scale (`make study-small`, configs/study/small.toml) and its outputs.

The module fixture runs ``obtrain study --config configs/study/small.toml`` into
``runs/study-small`` (or uses ``OB_STUDY_SMALL_DIR`` when set, e.g. the folder
``make study-small`` just wrote); corpus and finished fits with the same command
line are reused, the evaluation is always rerun. On an idle 2-core machine the
whole study takes the time stated in docs/results.md / configs/study/small.toml.

The fast tests at the top exercise the pieces without the study.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from obtrain.config import load_fit_config
from obtrain.experiments import EXPERIMENTS, UnknownExperimentError, load_experiment, parse_experiments
from obtrain.experiments.common import (
    RESULTS_SCHEMA,
    EvalConfig,
    ExperimentInputError,
    estimate,
    risk_coverage,
)
from obtrain.experiments.study import fit_plan, fit_scale, load_study_config, variant_overrides
from obtrain.metrics import best_accuracy

REPO = Path(__file__).resolve().parents[3]
SMALL = REPO / "configs" / "study" / "small.toml"
FIGURES = ("geosplit", "perobject", "riskcov", "coverage", "drift", "ident", "frontier")
EXPS = ("E1", "E2", "E3", "E4", "E5", "E6", "E7", "E8", "E9")


# --------------------------------------------------------------------------- fast pieces


def test_parse_experiments_and_unknown_ids() -> None:
    assert parse_experiments("e1, E3") == ["E1", "E3"]
    assert parse_experiments("all") == list(EXPERIMENTS)
    with pytest.raises(UnknownExperimentError, match="E11"):
        parse_experiments("E1,E11")


def test_missing_module_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(EXPERIMENTS, "E4", "obtrain.experiments.no_such_module")
    with pytest.raises(UnknownExperimentError, match="no_such_module is not implemented"):
        load_experiment("E4")
    assert callable(load_experiment("E1"))


def test_best_accuracy_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    s = rng.integers(0, 6, 300).astype(np.float64)
    y = rng.integers(0, 2, 300)
    brute = max(float(((s > t) == y).mean()) for t in [-np.inf, *np.unique(s)])
    assert best_accuracy(s, y) == pytest.approx(brute)
    assert best_accuracy([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0


def test_risk_coverage_by_hand() -> None:
    # 4 scenes x 2 candidates; the top candidate by score and its confidence per scene:
    s = np.array([[0.9, 0.1], [0.2, 0.7], [0.4, 0.3], [0.6, 0.95]])
    ex = np.array([[True, True], [True, True], [True, True], [True, False]])
    y = np.array([[1, 0], [1, 0], [0, 1], [1, 1]], dtype=np.uint8)
    # chosen: scene0 cand0 (0.9, success), scene1 cand1 (0.7, fail), scene2 cand0 (0.4, fail),
    # scene3 cand0 (0.6, success; cand1 not executable). Confidence order: 0, 1, 3, 2.
    curve, executed = risk_coverage(s, s, ex, y, np.array([0.25, 0.5, 0.75, 1.0]))
    assert executed.tolist() == [1.0, 0.0, 1.0, 0.0]
    assert curve.tolist() == [1.0, 0.5, pytest.approx(2 / 3), 0.5]


def test_bootstrap_is_seeded_per_label() -> None:
    cfg = EvalConfig(bootstrap=200, bootstrap_seed=3)
    x = np.random.default_rng(0).random(50)

    def stat(idx: np.ndarray[Any, np.dtype[np.int64]]) -> float:
        return float(x[idx].mean())

    a = estimate(float(x.mean()), stat, 50, cfg, "lab", 50)
    b = estimate(float(x.mean()), stat, 50, cfg, "lab", 50)
    c = estimate(float(x.mean()), stat, 50, cfg, "other", 50)
    assert a == b and a["ci95"] != c["ci95"]
    assert a["ci95"][0] < x.mean() < a["ci95"][1]


def test_results_doc_keeps_the_discussion_beside_the_json(tmp_path: Path) -> None:
    from obtrain.experiments.report import write_results_doc

    meta = {"study": "s", "config": "c.toml", "scale": "tiny", "corpora": []}
    doc = write_results_doc(tmp_path, tmp_path / "r.md", meta)
    assert "Where ours agrees" not in doc.read_text()
    (tmp_path / "discussion.md").write_text("## Where ours agrees\n\nE3 only.\n")
    text = write_results_doc(tmp_path, tmp_path / "r.md", meta).read_text()
    assert "## Where ours agrees\n\nE3 only.\n" in text
    assert text.index("Where ours agrees") > text.index("Intervals are 95%")
    meta["fit_scale"] = {"main": "full", "d16": "first 520 scenes", "k1": "first 520 scenes"}
    text = write_results_doc(tmp_path, tmp_path / "r.md", meta).read_text()
    assert "Fit scale: main train on the whole training fold; d16, k1 on the first 520 scenes" in text


def _goal_results(res: Path, abstention: float, op: float, lower: float, response: float) -> None:
    def v(x: float, ci: list[float] | None = None) -> dict[str, Any]:
        return {"value": x, "ci95": ci, "n": 10}

    level = {"abstention_rate": v(abstention), "pair_coverage": v(0.91), "singleton_precision": v(0.8)}
    files = {
        "E1": {
            "methods": {
                "ours": {"all": {"within_auc": v(0.8, [lower, 0.9]), "pooled_auc": v(0.82)}},
                "ferrari_canny": {"all": {"within_auc": v(0.7, [0.6, 0.8]), "pooled_auc": v(0.6)}},
            }
        },
        "E2": {"act_rate": 0.25, "methods": {"ours": {"operating_point": v(op), "always_act": v(0.6)}}},
        "E3": {"levels": [{"alpha": 0.05, "all_pairs": {}}, {"alpha": 0.1, "all_pairs": level}]},
        "E7": {"models": {"point_estimate": {"action_response": 0.01}}},
        "E8": {
            "rows": [
                {"variant": "full", "action_response": response},
                {"variant": "uniform-budget", "action_response": 0.02},
            ]
        },
        "E9": {"rows": [{"coverage_aci": 0.9}, {"coverage_aci": 0.87}]},
    }
    res.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (res / f"{name}.json").write_text(json.dumps(data))


def test_goal_checks_read_each_goal_from_the_json(tmp_path: Path) -> None:
    from obtrain.experiments.report import goal_checks

    _goal_results(tmp_path / "met", abstention=0.8, op=0.76, lower=0.71, response=0.05)
    _goal_results(tmp_path / "not", abstention=0.95, op=0.74, lower=0.69, response=0.015)
    met = goal_checks(tmp_path / "met")
    assert [ok for _, ok, _ in met] == [True, True, True, True, True, True]
    assert [ok for _, ok, _ in goal_checks(tmp_path / "not")] == [False, False, False, True, False, True]
    assert "abstention 0.800" in met[0][2] and "0.885 over 2 objects" in met[5][2]
    assert goal_checks(tmp_path / "absent") == []


def test_every_variant_of_the_study_is_a_valid_fit_config() -> None:
    cfg = load_study_config(SMALL)
    plan = fit_plan(cfg)
    assert {"main", "privileged-state", "point-estimate", "uniform-budget", "beta-30", "loo-3"} <= set(plan)
    for name, overrides in plan.items():
        fc = load_fit_config(REPO / cfg.train_config, overrides)
        if name == "point-estimate":
            assert fc.train.deterministic
        if name == "uniform-budget":
            assert fc.train.beta_succ == fc.train.beta_margin == fc.train.beta_slip == 1.0
        if name.startswith("beta-"):
            assert fc.train.beta_succ == float(name[5:])
        if name.startswith("loo-"):
            assert fc.train.exclude_objects == (int(name[4:]),)
    assert variant_overrides("privileged-state") == [
        'model.encoder="state_mlp"',
        "model.mlp_hidden=[256, 256]",
    ]


def test_study_configs_load_and_refuse_unknown_keys(tmp_path: Path) -> None:
    # Every config loader refuses unknown keys: each shipped study config loads, and a misspelt
    # key in any of its tables is refused with the table named.
    for path in sorted((REPO / "configs/study").glob("*.toml")):
        load_study_config(path)
    text = (REPO / "configs/study/study.toml").read_text()
    for old, new, table in (
        ("threads = 1", "threadz = 1", "study"),
        ("workers = 2", "workerz = 2", "corpus"),
        ("seed = 0\ntrain = 8000", "sead = 0\ntrain = 8000", "synthetic"),
        ("small_fit_scenes = 520", "small_fit_scene = 520", "train"),
    ):
        assert old in text, old
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace(old, new, 1))
        with pytest.raises(ExperimentInputError, match=rf"unknown key\(s\) .* in \[{table}\]"):
            load_study_config(bad)


def test_the_study_trains_its_small_fits_on_the_first_scenes() -> None:
    # configs/study/study.toml: the main model (both seeds) and the two baselines E7/E8 compare it
    # with see the whole training fold; every other fit sees the first small_fit_scenes scenes.
    cfg = load_study_config(REPO / "configs/study/study.toml")
    assert cfg.small_fit_scenes == 520
    plan = fit_plan(cfg)
    full = {"main", "main-seed1", "point-estimate", "uniform-budget"}
    for name, overrides in plan.items():
        fc = load_fit_config(REPO / cfg.train_config, overrides)
        assert fc.train.max_train_scenes == (0 if name in full else 520), name
        assert fit_scale(cfg, name) == ("full" if name in full else "first 520 scenes")
    small = fit_plan(load_study_config(SMALL))  # no small_fit_scenes: no fit is cut
    assert not any(o.startswith("train.max_train_scenes") for ov in small.values() for o in ov)


# --------------------------------------------------------------------------- the study


@pytest.fixture(scope="module")
def study_dir() -> Path:
    given = os.environ.get("OB_STUDY_SMALL_DIR")
    if given:
        return Path(given)
    out = REPO / "runs" / "study-small"
    subprocess.run(
        [sys.executable, "-m", "obtrain.cli", "study", "--config", str(SMALL), "--out", str(out)],
        check=True,
        cwd=REPO,
    )
    return out


@pytest.fixture(scope="module")
def results(study_dir: Path) -> dict[str, dict[str, Any]]:
    res = study_dir / "procedural" / "results"
    return {e: json.loads((res / f"{e}.json").read_text()) for e in EXPS}


def _walk(obj: Any, path: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += [(f"{path}/{k}", v), *_walk(v, f"{path}/{k}")]
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _walk(v, f"{path}/{i}")
    return out


@pytest.mark.slow
def test_results_validate_against_the_schema(results: dict[str, dict[str, Any]]) -> None:
    import jsonschema  # requirements-dev.txt

    schema = json.loads(RESULTS_SCHEMA.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    for exp, doc in results.items():
        errors = [f"{list(e.absolute_path)}: {e.message}" for e in validator.iter_errors(doc)]
        assert not errors, f"{exp}: {errors[:5]}"
        assert doc["experiment"] == exp
    # the schema does reject an AUC outside [0, 1]
    bad = json.loads(json.dumps(results["E1"]))
    bad["methods"]["ours"]["all"]["within_auc"]["value"] = 1.5
    assert not validator.is_valid(bad)


@pytest.mark.slow
def test_every_auc_lies_in_unit_interval(results: dict[str, dict[str, Any]]) -> None:
    n = 0
    for exp, doc in results.items():
        for path, v in _walk(doc):
            if not path.rsplit("/", 1)[-1].endswith("auc"):
                continue
            vals = [v["value"], *(v["ci95"] or [])] if isinstance(v, dict) else [v]
            for x in vals:
                if x is not None:
                    assert 0.0 <= x <= 1.0, f"{exp}{path} = {x}"
                    n += 1
    assert n > 100


@pytest.mark.slow
def test_coverage_is_ordered_by_alpha(results: dict[str, dict[str, Any]]) -> None:
    e3 = results["E3"]
    syn = e3["synthetic"]["levels"]
    alphas = [r["alpha"] for r in syn]
    assert alphas == sorted(alphas) and len(alphas) == 5
    cov = [r["coverage"]["value"] for r in syn]
    assert all(a > b for a, b in itertools.pairwise(cov)), cov
    # 64,000 test points, n_cal = 2000: the deviation from the target is dominated by the
    # calibration draw (sd about sqrt(a(1-a)/2000) <= 0.0103); 3 sd.
    for r in syn:
        assert abs(r["coverage"]["value"] - r["target"]) <= 0.031, r
        assert r["n_calibration"] == 2000
        # selected action: P(act and the executed candidate fails) <= alpha (marginal), 3 sd
        assert r["selected_action"]["executed_failure_rate"]["value"] <= r["alpha"] + 0.031
    corpus = e3["levels"]
    assert [r["alpha"] for r in corpus] == [0.05, 0.1, 0.2]
    q = [r["all_pairs"]["q_hat"] for r in corpus]
    pc = [r["all_pairs"]["pair_coverage"]["value"] for r in corpus]
    assert all(a >= b for a, b in itertools.pairwise(q)), q
    assert all(a >= b for a, b in itertools.pairwise(pc)), pc
    # (abstention is not monotone in alpha in general: below q_hat = 0.5 the singleton
    # test is s >= 1 - q_hat, which tightens as q_hat falls)
    d = e3["drift"]
    for key in ("fixed", "aci"):
        assert d[key]["worst_window"] <= d[key]["marginal"] + 1e-12
        assert d[key]["worst_object_segment"] <= d[key]["marginal"] + 1e-12


@pytest.mark.slow
def test_every_figure_exists_as_png(study_dir: Path, results: dict[str, dict[str, Any]]) -> None:
    res = study_dir / "procedural" / "results"
    named = {f for doc in results.values() for f in doc["figures"]}
    assert {f"{f}.png" for f in FIGURES} <= named
    for name in named:
        blob = (res / name).read_bytes()
        assert blob[:8] == b"\x89PNG\r\n\x1a\n" and len(blob) > 5000, name


@pytest.mark.slow
def test_baselines_and_intervals(results: dict[str, dict[str, Any]]) -> None:
    e1 = results["E1"]
    # the analytic score recomputed by the wrench crate is the dataset's margin (f32 rounding)
    assert e1["ferrari_canny_vs_dataset_margin_max_abs_diff"] < 1e-4
    m = e1["methods"]
    assert m["majority"]["all"]["pooled_auc"]["value"] == 0.5
    assert m["majority"]["all"]["action_response"] == 0.0
    assert {"ours", "ferrari_canny", "random", "majority", "privileged_state"} <= set(m)
    for name, groups in m.items():
        for g, rep in groups.items():
            est = rep["within_auc"]
            if est["ci95"] is not None:
                assert est["ci95"][0] <= est["ci95"][1], (name, g)
                assert est["n"] > 0
    e4 = results["E4"]["synthetic"]
    # the crate's finite-difference kernel is the closed-form ker J_N at every state (paper: max 0.056 deg)
    assert e4["n_states"] == 50 and e4["rank_recovered"] == 50 and e4["kernel_dim_recovered"] == 50
    assert e4["max_angle_deg"] < 0.1
    e7 = results["E7"]["models"]
    # Plumbing, not the paper's claim: at this scale the order of the two action responses is
    # noise (corpus version 3 at 208 training scenes: point estimate 0.0058, ours 0.0041; the
    # full study reports the comparison, docs/results.md). Both are measured, finite and from
    # two different models.
    pe, ours = e7["point_estimate"]["action_response"], e7["ours"]["action_response"]
    assert 0.0 <= pe < 1.0 and 0.0 <= ours < 1.0 and pe != ours
    e5 = results["E5"]["rows"]
    assert [r["beta"] for r in e5] == [1.0, 3.0, 10.0, 30.0, 100.0]
    e9 = results["E9"]["rows"]
    assert [r["object"] for r in e9] == [3, 9] and all(r["n_test_scenes"] == 10 for r in e9)


@pytest.mark.slow
def test_results_doc_has_every_table(study_dir: Path) -> None:
    assert str(load_study_config(SMALL).results_doc) == "{out}/results.md"
    doc = (study_dir / "results.md").read_text()
    for heading in (
        "Table proxy",
        "Fig. geosplit",
        "Table selective",
        "Table coverage",
        "Table drift",
        "Fig. ident",
        "Table frontier",
        "E6 active perception",
        "E7 point estimate",
        "Table ablations",
        "Table loo",
        "Headline claims",
    ):
        assert heading in doc, heading
    meta = json.loads((study_dir / "study.json").read_text())
    assert meta["timings_s"]["total"] > 0
