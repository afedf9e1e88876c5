"""E1's epsilon columns on the tiny MuJoCo corpus: the reconstructed state, the exact L1 inradius
(qhull) against the support-function epsilon, and the touching-the-box mask."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from obtrain.data import load_dataset
from obtrain.experiments.common import (
    NOMINAL_LOG_FRICTION,
    exact_l1_inradius,
    ferrari_canny,
    reconstructed_state,
    touches_box,
)


def test_epsilon_columns(tiny_corpus: Path) -> None:
    fold = load_dataset(tiny_corpus).folds["train"]
    x = reconstructed_state(fold.state.astype(np.float64))
    assert np.all(x[:, 9] == NOMINAL_LOG_FRICTION) and np.all(x[:, 11:14] == 0.0)
    np.testing.assert_array_equal(x[:, :9], fold.state[:, :9].astype(np.float64))

    fc, diff = ferrari_canny(fold)
    assert diff < 1e-5  # the dataset's margin column is this score
    rec, _ = ferrari_canny(fold, reconstructed=True)
    assert rec.shape == fc.shape
    # friction enters the wrench cones: the nominal friction changes the score where it differs
    moved = np.abs(fold.state[:, 9] - NOMINAL_LOG_FRICTION) > 0.05
    assert np.any(np.abs(rec - fc)[moved] > 1e-6)

    touch = touches_box(fold)
    assert touch.shape == fc.shape
    assert np.all(fc[~touch] == 0.0)  # a miss scores 0

    idx = np.arange(fold.n_scenes)
    exact = exact_l1_inradius(fold, idx)
    assert exact.shape == fc.shape and np.all(exact >= 0.0)
    # the support function on a finite direction set bounds the inradius from above
    assert np.all(exact <= fc + 1e-9)
    both = touch & (fc > 0)
    assert both.sum() >= 5
    assert float(np.corrcoef(exact[both], fc[both])[0, 1]) > 0.5
