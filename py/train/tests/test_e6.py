"""E6 (docs/sensing.md protocol) end to end on small real data: a configs/sim/tiny.toml MuJoCo
corpus through the fixture bundle (its seeded alpha_omega included), and the probe update on a
small synthetic-oracle fit. Seeds: the corpora's own (tiny.toml seed 7, ``obsim synthetic
--seed 0``), the evaluation's (``latent_seed``, ``random_seed``, ``bootstrap_seed`` = 0,
``probe_seed`` = 0) and the fit's (configs/train/synthetic.toml seed 0).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import outcome_bottleneck as ob
from obtrain.cli import main as cli_main
from obtrain.encoder import load_encoder
from obtrain.experiments import e6
from obtrain.experiments.common import EvalConfig, ExperimentInputError, dataset
from obtrain.experiments.probe import probe_update
from obtrain.sensing import SCORING_DRAW, fold_ambiguities, lookahead_fold

REPO = Path(__file__).resolve().parents[3]
FIXTURE = REPO / "tests" / "fixtures" / "bundle-tiny"


def test_e6_on_a_tiny_mujoco_corpus(tiny_corpus: Path, tmp_path: Path) -> None:
    bundle = tmp_path / "bundle"
    shutil.copytree(FIXTURE, bundle, ignore=shutil.ignore_patterns("generate.py"))
    out = tmp_path / "results"
    res = e6.run(bundle, tiny_corpus, out, {"bootstrap": 50, "e6_k": 16})
    assert json.loads((out / "E6.json").read_text()) == res
    assert res["experiment"] == "E6" and res["acquisition"] == {"trained_by_e6": False}
    # the fixture bundle predates [train] view_subsets: its encoder was trained on the fixed set
    assert res["encoder_training_view_subsets"] == "fixed"
    assert res["figures"] == ["e6_reductions.png"] and (out / "e6_reductions.png").is_file()
    assert res["probe_update"] is None and res["probe_unavailable"]
    ap = res["active_perception"]
    n, n_v = ap["n_scenes"], ap["n_viewpoints"]
    assert (n, n_v, ap["first_view"], ap["k"]) == (3, 8, 0, 16)
    views = ap["views_chosen"]
    assert all(sum(views[h]) == n for h in ("chosen_histogram", "oracle_histogram", "random_histogram"))
    assert views["random_histogram"][0] == 0  # the random second view is never the first view
    assert ap["ig_scoring_draw"]["first_view_max_abs"] < 1e-6

    # Recompute the chosen view's reduction from its parts: b* from the Rust Acquisition,
    # U on the scoring draw (stream 2 i + 1) through sensing.py.
    fold = dataset(tiny_corpus).folds["test"]
    la = lookahead_fold(load_encoder(bundle), fold, 0)
    u0, u = fold_ambiguities(ob.Head.load(bundle), la, fold.actions, 16, 0, SCORING_DRAW)
    acq = ob.Acquisition.load(bundle)
    b = np.array([acq.best_viewpoint(la.mu0[i], la.logvar0[i]) for i in range(n)])
    want = 1 - u[np.arange(n), b].sum() / u0.sum()
    assert ap["reductions"]["chosen_view"]["value"] == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert views["chosen_histogram"] == np.bincount(b, minlength=n_v).tolist()
    assert ap["u_first"]["mean_scoring_draw"] == pytest.approx(u0.mean(), rel=1e-12)
    red = ap["reductions"]
    infl = ap["inflation"]["reduction_units"]
    assert infl == pytest.approx(
        red["oracle_view_reusing_selection_draw"]["value"] - red["oracle_view_independent"]["value"]
    )


def test_e6_trains_alpha_omega_when_the_bundle_has_none(tiny_corpus: Path, tmp_path: Path) -> None:
    bundle = tmp_path / "bundle"
    shutil.copytree(
        FIXTURE,
        bundle,
        ignore=shutil.ignore_patterns("generate.py", "acquisition.json", "acquisition.safetensors"),
    )
    cfg = tmp_path / "acq.toml"
    cfg.write_text("[acquisition]\nepochs = 5\nhidden = [16]\ntarget_samples = 8\n")
    res = e6.run(bundle, tiny_corpus, tmp_path / "out", {"bootstrap": 0, "acquisition_config": str(cfg)})
    info = res["acquisition"]
    assert info["trained_by_e6"] and info["rows"] == 6 * 8
    assert not (bundle / "acquisition.json").exists()  # the given bundle is left as it was
    assert ob.Acquisition.load(Path(info["bundle"])).hidden == [16]


def test_probe_update_on_the_synthetic_oracle(tmp_path: Path) -> None:
    data, run = tmp_path / "syn", tmp_path / "run"
    args = [
        "--out",
        str(data),
        "--seed",
        "0",
        "--train",
        "600",
        "--val",
        "100",
        "--cal",
        "400",
        "--test",
        "400",
    ]
    subprocess.run([sys.executable, "-m", "obsim.cli", "synthetic", *args], check=True, timeout=120, cwd=REPO)
    fit = ["fit", "--data", str(data), "--config", str(REPO / "configs/train/synthetic.toml")]
    fit += ["--out", str(run), "--set", "train.epochs=3", "--threads", "1", "--no-progress"]
    assert cli_main(fit) == 0
    bundle = tmp_path / "bundle"
    assert cli_main(["export", "--run", str(run), "--out", str(bundle)]) == 0
    cfg = EvalConfig.from_dict({"bootstrap": 20})
    res = probe_update(bundle, data, tmp_path / "out", cfg)
    assert res["episodes"] == 400 and res["calibration"]["alpha"] == 0.1
    assert 0.0 < res["posterior_mean_shift"]["mean"] and res["posterior_mean_shift"]["max"] <= 0.5 + 1e-5
    for name in ("with_probe_assimilation", "without_probe_assimilation"):
        cond = res["conditions"][name]
        assert cond["without_abstention"]["acted"] == 400 and cond["without_abstention"]["abstained"] == 0
        w = cond["with_abstention"]
        assert w["acted"] + w["abstained"] == 400
        for d in (cond["without_abstention"], w):
            v = d["success_when_acting"]["value"]
            assert v is None or 0.0 <= v <= 1.0
    assert set(res["with_abstention_by_alpha"]) == {"0.05", "0.2", "0.3"}
    # Reproducible: every draw is seeded.
    again = probe_update(bundle, data, tmp_path / "out", cfg)
    assert again["conditions"] == res["conditions"]


def test_eval_config_refuses_unknown_keys() -> None:
    # Every config loader refuses unknown keys: a misspelt [eval] key is named, not ignored.
    from obtrain.experiments.common import EXTRA_KEYS, EvalConfig, ExperimentInputError

    with pytest.raises(ExperimentInputError, match=r"unknown key 'e6_samples'"):
        EvalConfig.from_dict({"bootstrap": 10, "e6_samples": 16})
    cfg = EvalConfig.from_dict({"bootstrap": 10, "e6_k": 16, "first_view": 2})
    assert cfg.extra == {"e6_k": 16, "first_view": 2} and set(cfg.extra) <= set(EXTRA_KEYS)
    assert EvalConfig.from_dict(cfg.to_dict()) == cfg


def test_e6_on_the_ring_oracle_with_its_bayes_reference(tmp_path: Path) -> None:
    # E6 on the ring oracle (obsim synthetic --views 8, docs/sim.md): vector ring views, alpha_omega
    # trained by E6, and the Bayes reference whose view choice bounds every other one. The config is
    # read through the [eval]-only file form of `obtrain eval --config` (configs/eval/e6-ring.toml).
    from obsim.synthetic import generate_synthetic

    data, run = tmp_path / "ring", tmp_path / "run"
    generate_synthetic(data, {"train": 256, "val": 64, "cal": 16, "test": 48}, seed=2, views=8)
    fit = ["fit", "--data", str(data), "--config", str(REPO / "configs/train/synthetic-ring.toml")]
    fit += ["--out", str(run), "--set", "train.epochs=2", "--threads", "1", "--no-progress"]
    assert cli_main(fit) == 0
    acq = tmp_path / "acq.toml"
    acq.write_text("[acquisition]\nepochs = 3\nhidden = [16]\ntarget_samples = 8\n")
    cfg = tmp_path / "eval.toml"
    cfg.write_text(f'[eval]\nbootstrap = 20\ne6_k = 8\ne6_replicates = 1\nacquisition_config = "{acq}"\n')
    out = tmp_path / "out"
    assert cli_main(["eval", "--run", str(run), "--data", str(data), "--experiments", "E6",
                     "--config", str(cfg), "--out", str(out)]) == 0  # fmt: skip
    ap = json.loads((out / "E6.json").read_text())["active_perception"]
    assert ap["n_viewpoints"] == 8 and ap["n_scenes"] == 48
    assert ap["reductions"]["refuse_current_view"]["value"] == 0.0
    assert ap["views_chosen"]["chosen_is_current_view"] == 0.0
    bayes = ap["bayes_reference"]
    assert bayes["observation"]["model"] == "ring" and bayes["samples"] == e6.BAYES_SAMPLES
    red = {k: v["value"] for k, v in bayes["reductions"].items()}
    # the Bayes-best view is the argmax of the same estimate: no other choice reduces U* more
    for name in ("random_view", "chosen_view", "model_oracle_view", "any_other_view_expected"):
        assert red[name] <= red["bayes_best_view"] + 1e-12, name
    assert red["bayes_best_view"] > 0.3 and red["all_views"] > red["bayes_best_view"]
    assert sum(bayes["bayes_best_histogram"]) == 48
    assert 0.0 <= bayes["chosen_share_of_best_gain"] <= 1.0 + 1e-12
    # Not the ring oracle: a single-view fold is refused naming what E6 needs.
    single = tmp_path / "single"
    generate_synthetic(single, {"train": 8, "val": 8, "cal": 8, "test": 8}, seed=2)
    with pytest.raises(ExperimentInputError, match="one view per scene"):
        e6.active_perception(tmp_path / "out", single, EvalConfig.from_dict({}))


def test_eval_only_config_files_load_and_refuse_unknown_keys(tmp_path: Path) -> None:
    # `obtrain eval --config` takes a file with only an [eval] table (configs/eval/*.toml); each
    # shipped one loads, and a misspelt key is refused naming the file.
    from obtrain.cli import _eval_table
    from obtrain.experiments.common import ExperimentInputError

    shipped = sorted((REPO / "configs/eval").glob("*.toml"))
    assert shipped
    for path in shipped:
        assert EvalConfig.from_dict(_eval_table(path)).bootstrap >= 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[eval]\nbootstrap = 10\nbootstrap_sed = 1\n")
    with pytest.raises(ExperimentInputError, match=r"bad.toml.*unknown key 'bootstrap_sed'"):
        _eval_table(bad)
