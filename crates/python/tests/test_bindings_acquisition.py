"""``outcome_bottleneck.Acquisition`` (Rust alpha_omega, docs/sensing.md)
against the torch reference ``obtrain.acquisition.AcquisitionNet`` on the
seeded fixture regressor of tests/fixtures/bundle-tiny, and its typed errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import outcome_bottleneck as ob
from obtrain.acquisition import load_acquisition_torch
from obtrain.export import write_manifest

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "bundle-tiny"


def test_scores_match_torch_within_1e5_and_argmax_ties_to_smallest() -> None:
    acq = ob.Acquisition.load(FIXTURE)
    net = load_acquisition_torch(FIXTURE)
    assert (acq.latent_dim, acq.n_viewpoints, acq.hidden) == (64, 8, [16, 16])
    rng = np.random.default_rng(0)
    chosen = set()
    for _ in range(50):
        mu = (0.5 * rng.standard_normal(64)).astype(np.float32)
        logvar = (-2.0 + 0.3 * rng.standard_normal(64)).astype(np.float32)
        got = acq.scores(mu, logvar)
        with torch.no_grad():
            want = net.scores(torch.from_numpy(mu), torch.from_numpy(logvar)).numpy()
        assert got.dtype == np.float32 and got.shape == (8,)
        np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-5)
        best = acq.best_viewpoint(mu, logvar)
        assert best == int(np.flatnonzero(got == got.max())[0])
        chosen.add(best)
    assert len(chosen) > 1, "the fixture's choice must depend on the latent"


def test_bad_inputs_and_files_raise_typed_errors(tmp_path: Path) -> None:
    acq = ob.Acquisition.load(FIXTURE)
    with pytest.raises(ob.InputShapeError, match="mu"):
        acq.scores(np.zeros(63, np.float32), np.zeros(64, np.float32))
    bad = np.zeros(64, np.float32)
    bad[3] = np.nan
    with pytest.raises(ob.NonFiniteInputError, match="logvar"):
        acq.scores(np.zeros(64, np.float32), bad)
    with pytest.raises(TypeError):
        acq.scores(np.zeros(64, np.int32), np.zeros(64, np.float32))

    dst = tmp_path / "bundle"
    shutil.copytree(FIXTURE, dst)
    spec = json.loads((dst / "acquisition.json").read_text())
    (dst / "acquisition.json").write_text(json.dumps({**spec, "latent_dim": 32}))
    with pytest.raises(ob.HashMismatchError, match=r"acquisition\.json"):
        ob.Acquisition.load(dst)
    write_manifest(dst)
    with pytest.raises(ob.InvalidFieldError, match="latent_dim"):
        ob.Acquisition.load(dst)
    (dst / "acquisition.json").write_text(json.dumps({**spec, "schema_version": 2}))
    write_manifest(dst)
    with pytest.raises(ob.SchemaVersionError):
        ob.Acquisition.load(dst)
    (dst / "acquisition.json").unlink()
    with pytest.raises(ob.BundleIoError, match=r"acquisition\.json"):
        ob.Acquisition.load(dst)
    assert issubclass(ob.BundleIoError, ob.HeadError)
