"""E10 (issue 19): leave-one-gripper-out on a two-member family of the loop fixture. The experiment
trains its runs (family-<h>, only-<m>), scores each held-out member's test scenes with the family
head (its own g), the member's own head and the other member's head, and writes the paired
differences; the pooled figures are recomputed here from the per-member ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from synthetic_data import MEMBERS, write_family_dataset

from obtrain.experiments import load_experiment
from obtrain.experiments.common import ExperimentInputError

REPO = Path(__file__).resolve().parents[3]


def _eval_config(root: Path, **extra: str) -> dict:
    """The [eval] table of these fits: the synthetic fit config, one thread, a short bootstrap."""
    return {
        "bootstrap": 50,
        "runs_dir": str(root / "runs"),
        "e10_fit_config": str(REPO / "configs/train/synthetic.toml"),
        "e10_threads": 1,
        "drift_alpha": 0.2,
        **extra,
    }


@pytest.fixture(scope="module")
def e10(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    root = tmp_path_factory.mktemp("e10")
    data = write_family_dataset(root / "data", {"train": 160, "val": 32, "cal": 80, "test": 80})
    res = load_experiment("E10")(root / "runs", data, root / "out", _eval_config(root))
    return res, root


def test_e10_trains_its_runs_and_reports_every_held_out_member(e10: tuple[dict, Path]) -> None:
    res, root = e10
    assert sorted(p.name for p in (root / "runs").iterdir()) == ["family-0", "family-1", "only-0", "only-1"]
    on_disk = json.loads((root / "out" / "E10.json").read_text())
    assert on_disk["experiment"] == "E10" and len(res["rows"]) == 2
    import jsonschema

    from obtrain.experiments.common import RESULTS_SCHEMA

    validator = jsonschema.Draft202012Validator(json.loads(RESULTS_SCHEMA.read_text()))
    assert not [e.message for e in validator.iter_errors(on_disk)]
    assert not validator.is_valid({**on_disk, "rows": []})
    for row in res["rows"]:
        h = row["held_out"]
        assert row["other"] == 1 - h and row["n_train_scenes"] == 80
        assert row["models"]["family"]["calibration"]["members"] == [1 - h]
        assert row["models"]["own"]["calibration"]["members"] == [h]
        for name in ("family", "own", "other"):
            auc = row["models"][name]["within_auc"]["value"]
            assert auc is None or 0.0 <= auc <= 1.0
    # the family runs saw as many training scenes as the member's own run, from the other member
    info = json.loads((root / "runs" / "family-0" / "config.json").read_text())
    assert info["n_train_scenes"] == 80


def test_pooled_difference_is_the_scene_mean_over_both_folds(e10: tuple[dict, Path]) -> None:
    res, _ = e10
    d = [r["differences"]["family_minus_other"] for r in res["rows"]]
    pooled = res["pooled"]["differences"]["family_minus_other"]
    n = [x["n"] for x in d]
    assert pooled["n"] == sum(n)
    vals = [x["value"] for x in d]
    if all(v is not None for v in vals) and sum(n) > 0:
        assert pooled["value"] == pytest.approx(float(np.dot(vals, n) / sum(n)), rel=1e-9)
    goals = res["goals"]
    assert set(goals) == {"family_at_least_0.9_of_own", "family_above_other_interval"}


def test_e10_refuses_a_corpus_without_a_family(tmp_path: Path, small_synthetic: Path) -> None:
    with pytest.raises(ExperimentInputError, match="needs a corpus over a gripper family"):
        load_experiment("E10")(tmp_path, small_synthetic, tmp_path / "out", {"runs_dir": str(tmp_path)})


def test_the_results_page_renders_e10(e10: tuple[dict, Path], tmp_path: Path) -> None:
    import shutil

    from obtrain.experiments.report import write_results_doc

    res, root = e10
    (tmp_path / "study" / "beyond").mkdir(parents=True)
    shutil.copy(root / "out" / "E10.json", tmp_path / "study" / "beyond" / "E10.json")
    text = write_results_doc(tmp_path / "study", tmp_path / "results.md", {"corpora": []}).read_text()
    assert "## Beyond the paper" in text and f"### E10: {res['title']}" in text
    n_both = res["pooled"]["differences"]["family_minus_other"]["n"]
    assert f"{res['corpus']['scenes']['test']} test scenes, {n_both} of them with both outcomes" in text
    assert "trained on the other grippers" in text  # no dense family corpus in this run
    pooled = next(ln for ln in text.splitlines() if ln.startswith("| pooled over the held-out grippers"))
    w = res["pooled"]["within_auc"]["family"]["value"]
    assert (f"{w:.3f}" if w is not None else "--") in pooled


def test_a_denser_family_corpus_trains_the_family_heads(e10: tuple[dict, Path]) -> None:
    # e10_family_data: the family head of held-out h is trained on a second corpus over the same
    # family (here 3 members, the two of the first corpus and one between them), on every member
    # whose descriptor is not h's, and calibrated there; the own and other heads are reused.
    _, root = e10
    many = np.concatenate([MEMBERS, MEMBERS.mean(axis=0, keepdims=True)])
    fam = write_family_dataset(root / "many", {"train": 240, "val": 32, "cal": 90, "test": 12}, many)
    cfg = _eval_config(root, e10_family_data=str(fam))
    before = {p.name: p.stat().st_mtime_ns for p in (root / "runs").iterdir()}
    res = load_experiment("E10")(root / "runs", root / "data", root / "out-many", cfg)
    after = {p.name: p.stat().st_mtime_ns for p in (root / "runs").iterdir()}
    assert set(after) - set(before) == {"family-many-0", "family-many-1"}
    assert all(after[name] == t for name, t in before.items() if name.startswith("only-"))
    assert res["family_corpus"]["scenes"]["train"] == 240
    for row in res["rows"]:
        h = row["held_out"]
        assert row["family_train_members"] == 2
        assert row["models"]["family"]["calibration"]["members"] == [1 - h, 2]
        assert row["models"]["own"]["calibration"]["members"] == [h]
    info = json.loads((root / "runs" / "family-many-0" / "config.json").read_text())
    assert info["n_train_scenes"] == 80  # as many as the held-out member's own head
    # a corpus over another family (a wider range) is refused with the field named
    wide = write_family_dataset(root / "wide", {"train": 8, "val": 4, "cal": 4, "test": 4}, many * 1.5)
    with pytest.raises(ExperimentInputError, match=r"gripper_family\.min"):
        cfg_wide = {**cfg, "e10_family_data": str(wide)}
        load_experiment("E10")(root / "runs", root / "data", root / "out-wide", cfg_wide)
