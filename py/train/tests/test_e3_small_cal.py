"""E3 on a toy corpus whose cal fold is too small for the conformal levels: a typed error
naming the dataset, fold, count and level, raised before any run is scored."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from synthetic_data import write_dataset

import outcome_bottleneck.conformal as conf
from obtrain.data import load_dataset
from obtrain.experiments import e3
from obtrain.experiments.common import ExperimentInputError


def test_min_calibration_is_the_crates_boundary() -> None:
    for alpha in (0.02, 0.05, 0.1, 0.2, 0.3):
        k = e3.min_calibration(alpha)
        conf.Calibration.from_scores("all-pairs", np.linspace(0.1, 0.9, k), alpha)
        with pytest.raises(conf.CalibrationTooSmallError):
            conf.Calibration.from_scores("all-pairs", np.linspace(0.1, 0.9, k - 1), alpha)
    assert [e3.min_calibration(a) for a in (0.05, 0.1, 0.2)] == [19, 9, 4]


def test_too_small_cal_fold_is_a_typed_error(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "toy", {"train": 8, "val": 4, "cal": 3, "test": 6}, n_cand=4, seed=5)
    n_exec = int(load_dataset(data).folds["cal"].executable.sum())
    assert 0 < n_exec < 19  # 3 scenes x 4 candidates: fewer than alpha = 0.05 needs
    missing_run = tmp_path / "no-such-run"  # never opened: the check comes first
    with pytest.raises(e3.CalibrationFoldTooSmallError) as info:
        e3.run(missing_run, data, tmp_path / "out", {"alphas": [0.05, 0.1, 0.2], "bootstrap": 0})
    err = info.value
    assert isinstance(err, ExperimentInputError)
    assert (err.fold, err.protocol, err.count, err.alpha, err.needed) == (
        "cal",
        "all-pairs",
        n_exec,
        0.05,
        19,
    )
    msg = str(err)
    assert "'cal' fold" in msg and f"holds {n_exec} all-pairs" in msg and "ceil(1/alpha - 1) = 19" in msg
    assert str(data) in msg
    assert not (tmp_path / "out" / "E3.json").exists()
    # levels the fold can serve pass the check (alpha = 0.5 needs 1 pair); then the missing run is named
    with pytest.raises(ExperimentInputError, match="no-such-run"):
        e3.run(missing_run, data, tmp_path / "out", {"alphas": [0.5], "drift_alpha": 0.5, "bootstrap": 0})
