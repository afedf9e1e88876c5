"""``obtrain calibrate --views``: the calibration fold encoded from the view sets the node decides on
(docs/sensing.md, "Calibrating on the deployed view sets"), on the tiny MuJoCo corpus with the
fixture bundle (its seeded alpha_omega)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import outcome_bottleneck as ob
from obtrain.calibrate import calibrate_bundle
from obtrain.data import load_dataset
from obtrain.encoder import load_encoder
from obtrain.score import encode_fold
from obtrain.sensing import SENSING_JSON, deployed_latents, sense_threshold, write_sensing_record

REPO = Path(__file__).resolve().parents[3]
FIXTURE = REPO / "tests" / "fixtures" / "bundle-tiny"


def _bundle(tmp_path: Path, tiny_corpus: Path, tau_u: float | None = None) -> Path:
    bundle = tmp_path / "bundle"
    shutil.copytree(FIXTURE, bundle, ignore=shutil.ignore_patterns("generate.py"))
    rec = sense_threshold(bundle, tiny_corpus, fold="test", quantile=0.5, k=8)
    if tau_u is not None:
        rec["tau_u"] = tau_u
    write_sensing_record(bundle, rec)
    return bundle


def test_policy_latents_follow_the_sense_rule(tmp_path: Path, tiny_corpus: Path) -> None:
    bundle = _bundle(tmp_path, tiny_corpus)
    fold = load_dataset(tiny_corpus, ("test",)).folds["test"]
    tau_u = json.loads((bundle / SENSING_JSON).read_text())["tau_u"]
    dep = deployed_latents(bundle, fold)
    assert np.array_equal(dep.sensed, dep.u_first > tau_u) and dep.sensed.any() and not dep.sensed.all()
    enc, acq = load_encoder(bundle), ob.Acquisition.load(bundle)
    with torch.no_grad():
        mu1, lv1 = encode_fold(enc, fold, views=1)
        for i in range(fold.n_scenes):
            if not dep.sensed[i]:
                assert dep.viewpoint[i] == -1
                assert np.array_equal(dep.mu[i], mu1[i]) and np.array_equal(dep.logvar[i], lv1[i])
                continue
            b = acq.best_viewpoint(mu1[i], lv1[i])
            assert dep.viewpoint[i] == b  # the Rust choice (the fixture predates first_view)
            mu2, lv2 = enc(fold.observations(np.array([i]))[:, [0, b]])
            np.testing.assert_allclose(dep.mu[i], mu2.numpy()[0], rtol=0, atol=1e-6)
            np.testing.assert_allclose(dep.logvar[i], lv2.numpy()[0], rtol=0, atol=1e-6)


def test_calibrate_views_one_and_policy(tmp_path: Path, tiny_corpus: Path) -> None:
    # tau_u above every U: no scene senses, so "policy" is the first view alone
    bundle = _bundle(tmp_path, tiny_corpus, tau_u=1e9)
    one = calibrate_bundle(bundle, tiny_corpus, "test", 0.5, "selected-action", views="1")
    pol = calibrate_bundle(bundle, tiny_corpus, "test", 0.5, "selected-action", views="policy")
    allv = calibrate_bundle(bundle, tiny_corpus, "test", 0.5, "selected-action", views="encoder")
    assert np.array_equal(one.scores, pol.scores)
    assert not np.array_equal(one.scores, allv.scores)  # the 8-view latents score the fold differently
    with pytest.raises(ValueError, match="views must be"):
        calibrate_bundle(bundle, tiny_corpus, "test", 0.5, "selected-action", views="two")
    with pytest.raises(ValueError, match=r"views must be in \[1, 8\]"):
        calibrate_bundle(bundle, tiny_corpus, "test", 0.5, "selected-action", views="9")
    (bundle / SENSING_JSON).unlink()
    with pytest.raises(ValueError, match="no sensing.json"):
        calibrate_bundle(bundle, tiny_corpus, "test", 0.5, "selected-action", views="policy")
