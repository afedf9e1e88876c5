"""``[train] importance_weights``: "rho" (Algorithm 1: each executable pair weighted by
d rho / d nu, self-normalised in the batch) or "none" (every executable pair weighs the
same: the nu-risk). docs/training.md says why the switch exists: with the project's first
rho, uniform on a scene-independent box, the rho-weighted success rate of the study's test
pairs was about 1e-4, and a head trained on the rho-risk shrank every score towards it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from obtrain.config import ConfigError, load_fit_config
from obtrain.data import Fold
from obtrain.fit import pair_weight_fold


def test_importance_weights_key_is_validated() -> None:
    assert load_fit_config(None).train.importance_weights == "rho"
    cfg = load_fit_config(None, ["train.importance_weights=none"])
    assert cfg.to_dict()["train"]["importance_weights"] == "none"
    assert cfg.hash() != load_fit_config(None).hash()
    with pytest.raises(ConfigError, match=r"importance_weights must be one of \('rho', 'none'\)"):
        load_fit_config(None, ["train.importance_weights=nu"])


def test_none_weighs_every_pair_the_same_and_rho_keeps_the_stored_weights(
    small_synthetic: Path,
) -> None:
    from obtrain.data import load_dataset

    fold: Fold = load_dataset(small_synthetic, ("val",)).folds["val"]
    assert float(np.std(fold.weight)) > 0  # the oracle's weights are not uniform
    rho = pair_weight_fold(fold, load_fit_config(None))
    assert rho is fold
    none = pair_weight_fold(fold, load_fit_config(None, ["train.importance_weights=none"]))
    assert none.weight.dtype == fold.weight.dtype and none.weight.shape == fold.weight.shape
    assert np.all(none.weight == 1.0)
    # nothing else changes, and the stored fold keeps its weights
    np.testing.assert_array_equal(none.success, fold.success)
    np.testing.assert_array_equal(none.executable, fold.executable)
    assert float(np.std(fold.weight)) > 0
