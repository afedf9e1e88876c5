"""The dataset as training sees it: :mod:`obdata.dataset` (the one reader of docs/dataset.md) with the
torch view of a fold's observations.

:class:`Fold` is :class:`obdata.dataset.Fold` plus :meth:`Fold.observations` (a torch tensor);
:func:`load_dataset` reads the folds as that class. Every format check (missing fold or key, shapes,
non-finite labels, the corpus version) is obdata's, raised as :class:`DatasetError` naming the file
and the key.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from obdata.dataset import CORPUS_VERSION, FOLDS, LABEL_KEYS, Dataset, DatasetError
from obdata.dataset import Fold as ArrayFold
from obdata.dataset import load_dataset as _load_dataset


class Fold(ArrayFold):
    """One fold, all shards concatenated along the scene axis, with a torch view of its inputs."""

    def observations(
        self, idx: npt.NDArray[np.int64], views: int = 0, state_input: bool = False
    ) -> torch.Tensor:
        """Encoder input for scenes ``idx`` (:meth:`obdata.dataset.Fold.observation_array`) as a tensor."""
        return torch.from_numpy(self.observation_array(idx, views, state_input))


def load_dataset(root: Path, folds: tuple[str, ...] = FOLDS) -> Dataset:
    """Reads ``root/manifest.json`` and the named folds (as :class:`Fold`)."""
    return _load_dataset(root, folds, fold_type=Fold)


__all__ = ["CORPUS_VERSION", "FOLDS", "LABEL_KEYS", "Dataset", "DatasetError", "Fold", "load_dataset"]
