"""Reading datasets written by ``obsim generate`` and ``obsim synthetic`` (format: docs/dataset.md).

A training package needs four calls::

    from obsim import dataset
    man = dataset.load_manifest(DIR)            # dict, hashes checked with verify=True
    for path in dataset.shard_paths(DIR, "train"):
        shard = dataset.load_shard(path)        # dict of numpy arrays
    fold = dataset.load_fold(DIR, "test", keys=("state", "actions", "success"))
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from obsim.shards import CORPUS_VERSION, sha256_file

PER_SHARD_KEYS = ("cam_K", "cam_T")
"""Keys stored once per shard (not stacked over scenes)."""


class DatasetError(ValueError):
    """A dataset folder is incomplete, or a shard does not match its manifest hash."""


def check_corpus_version(manifest: dict[str, Any], path: Path) -> None:
    """Refuses a MuJoCo corpus (its manifest names the ``simulator``) of another ``corpus_version``;
    synthetic and hand-made test sets carry neither."""
    if "simulator" not in manifest:
        return
    found = manifest.get("corpus_version", 1)
    if found != CORPUS_VERSION:
        raise DatasetError(
            f"{path}: corpus_version {found}, this obsim reads {CORPUS_VERSION} (the corpus changed "
            "meaning; docs/dataset.md lists each version); remove the folder and run `obsim generate`"
        )


def load_manifest(directory: str | Path, verify: bool = False) -> dict[str, Any]:
    """Reads ``DIR/manifest.json``; with ``verify`` checks every shard's sha256."""
    d = Path(directory)
    path = d / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"{path}: no manifest (an incomplete dataset, or not a dataset folder)")
    manifest: dict[str, Any] = json.loads(path.read_text())
    check_corpus_version(manifest, path)
    if verify:
        for fold in manifest["folds"].values():
            for s in fold["shards"]:
                p = d / s["file"]
                if not p.is_file():
                    raise DatasetError(f"{p}: listed in the manifest but missing")
                if sha256_file(p) != s["sha256"]:
                    raise DatasetError(f"{p}: sha256 does not match the manifest")
    return manifest


def shard_paths(directory: str | Path, fold: str) -> list[Path]:
    """The fold's shard files in scene order (from the manifest)."""
    d = Path(directory)
    manifest = load_manifest(d)
    if fold not in manifest["folds"]:
        raise DatasetError(f"{d}: no fold '{fold}' (folds: {', '.join(manifest['folds'])})")
    return [d / s["file"] for s in manifest["folds"][fold]["shards"]]


def load_shard(path: str | Path) -> dict[str, npt.NDArray[Any]]:
    """All arrays of one shard."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def load_fold(
    directory: str | Path, fold: str, keys: tuple[str, ...] | None = None
) -> dict[str, npt.NDArray[Any]]:
    """A whole fold with per-scene arrays concatenated over shards (``cam_K``/``cam_T`` from the first)."""
    parts: dict[str, list[npt.NDArray[Any]]] = {}
    per_shard: dict[str, npt.NDArray[Any]] = {}
    for p in shard_paths(directory, fold):
        with np.load(p, allow_pickle=False) as z:
            for k in z.files:
                if keys is not None and k not in keys:
                    continue
                if k in PER_SHARD_KEYS:
                    per_shard.setdefault(k, z[k])
                else:
                    parts.setdefault(k, []).append(z[k])
    out = {k: np.concatenate(v) for k, v in parts.items()}
    out.update(per_shard)
    return out
