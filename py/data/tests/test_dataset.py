"""The corpus format's one reader and writer (obdata.dataset; docs/dataset.md): deterministic shard
bytes, the manifest's hashes, the corpus version, the checks that name the file and the key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from obdata import dataset as ds


def _arrays(s: int, n_a: int = 3, d: int = 5, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.standard_normal((s, 2, d)).astype(np.float32),
        "state": rng.standard_normal((s, 6)).astype(np.float32),
        "actions": rng.standard_normal((s, n_a, 7)).astype(np.float32),
        "success": rng.integers(0, 2, (s, n_a)).astype(np.uint8),
        "slip": rng.random((s, n_a)).astype(np.float32),
        "margin": rng.standard_normal((s, n_a)).astype(np.float32),
        "executable": np.ones((s, n_a), dtype=bool),
        "weight": np.ones((s, n_a), dtype=np.float32),
    }


def _corpus(root: Path, sizes: dict[str, int], simulator: bool = False) -> Path:
    folds = {}
    for name, n in sizes.items():
        shards = []
        for k, start in enumerate(range(0, n, 4)):
            path = root / name / f"shard-{k:05d}.npz"
            ds.write_npz(path, _arrays(min(4, n - start), seed=k), compress=k % 2 == 1)
            shards.append(
                {"file": f"{name}/{path.name}", "scenes": min(4, n - start), "sha256": ds.sha256_file(path)}
            )
        folds[name] = {"scenes": n, "shards": shards}
    man: dict[str, object] = {"folds": folds}
    if simulator:
        man |= {"simulator": {"mujoco": "x"}, "corpus_version": ds.CORPUS_VERSION}
    ds.write_manifest(root, man)
    return root


def test_writer_is_deterministic_and_the_reader_reads_it_back(tmp_path: Path) -> None:
    a, b = (
        _corpus(tmp_path / "a", {"train": 10, "test": 3}),
        _corpus(tmp_path / "b", {"train": 10, "test": 3}),
    )
    for f in ("manifest.json", "train/shard-00000.npz", "train/shard-00001.npz"):
        assert (a / f).read_bytes() == (b / f).read_bytes()
    man = ds.load_manifest(a, verify=True)
    assert man["folds"]["train"]["scenes"] == 10
    data = ds.load_dataset(a, ("train", "test"))
    train = data.folds["train"]
    assert train.n_scenes == 10 and train.n_cand == 3 and train.n_views == 2 and train.view_shape() == (5,)
    raw = ds.load_fold(a, "train", keys=("actions",))
    np.testing.assert_array_equal(raw["actions"], train.actions)
    sub = train.select(np.array([2, 7]))
    assert sub.n_scenes == 2 and type(sub) is ds.Fold
    x = train.observation_array(np.array([0, 1]), views=1)
    assert x.shape == (2, 1, 5) and x.dtype == np.float32


def test_tampered_shard_and_missing_pieces_are_named(tmp_path: Path) -> None:
    root = _corpus(tmp_path, {"train": 5})
    shard = root / "train/shard-00001.npz"
    ds.write_npz(shard, _arrays(1, seed=9), compress=False)
    with pytest.raises(ds.DatasetError, match=r"shard-00001\.npz: sha256 does not match"):
        ds.load_manifest(root, verify=True)
    bad = _arrays(4)
    bad["weight"][0, 0] = -1.0
    ds.write_npz(root / "train/shard-00000.npz", bad, compress=False)
    with pytest.raises(ds.DatasetError, match=r"shard-00000\.npz: key 'weight' holds negative"):
        ds.load_dataset(root, ("train",))
    del bad["slip"]
    ds.write_npz(root / "train/shard-00000.npz", bad, compress=False)
    with pytest.raises(ds.DatasetError, match="missing key 'slip'"):
        ds.load_dataset(root, ("train",))
    with pytest.raises(ds.DatasetError, match="no fold 'val'"):
        ds.shard_paths(root, "val")
    with pytest.raises(ds.DatasetError, match="missing dataset manifest"):
        ds.load_manifest(tmp_path / "nowhere")


def test_other_corpus_versions_are_refused(tmp_path: Path) -> None:
    root = _corpus(tmp_path, {"train": 2}, simulator=True)
    assert ds.load_manifest(root)["corpus_version"] == ds.CORPUS_VERSION
    man = json.loads((root / "manifest.json").read_text())
    man["corpus_version"] = ds.CORPUS_VERSION - 1
    (root / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ds.DatasetError, match=f"corpus_version {ds.CORPUS_VERSION - 1}"):
        ds.load_dataset(root, ("train",))


def test_a_hand_made_set_is_read_in_shard_name_order(tmp_path: Path) -> None:
    for k in (1, 0):
        ds.write_npz(tmp_path / "train" / f"shard-{k:05d}.npz", _arrays(2, seed=k), compress=False)
    (tmp_path / "manifest.json").write_text(json.dumps({"folds": {"train": 4}}))
    fold = ds.load_dataset(tmp_path, ("train",)).folds["train"]
    np.testing.assert_array_equal(fold.actions[:2], _arrays(2, seed=0)["actions"])
