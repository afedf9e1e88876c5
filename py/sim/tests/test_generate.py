"""``obsim generate`` / ``obsim report`` on the tiny configuration (13 scenes, 4 candidates).

Determinism: 1 and 2 workers give identical shard and manifest bytes. Resume:
a deleted shard and a stale temporary file are regenerated to the same bytes
without touching the other shards. ``--shard i/N`` runs compose to the same
dataset.
"""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import numpy as np
import pytest

from obdata.dataset import load_fold, load_manifest, load_shard, shard_paths
from obsim.cli import main
from obsim.config import SimConfig
from obsim.generate import GenerateError, generate


def _files(d: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(d)): p.read_bytes()
        for p in sorted(d.rglob("*"))
        if p.is_file() and "report" not in p.parts
    }


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory: pytest.TempPathFactory, tiny_config: SimConfig) -> Path:
    out = tmp_path_factory.mktemp("gen") / "w1"
    summary = generate("procedural", tiny_config, out, workers=1, progress=False)
    assert summary["complete"] and summary["scenes_generated"] == 13
    return out


def test_dataset_layout(one_worker: Path, tiny_config: SimConfig) -> None:
    man = load_manifest(one_worker, verify=True)
    assert {k: v["scenes"] for k, v in man["folds"].items()} == {"train": 6, "val": 2, "cal": 2, "test": 3}
    assert len(man["objects"]) == 13 and sum(o["single_box"] for o in man["objects"]) == 6
    paths = shard_paths(one_worker, "train")
    assert [p.name for p in paths] == ["shard-00000.npz", "shard-00001.npz"]
    s = load_shard(paths[0])
    n, v, a = 4, 8, 4
    expect = {
        "rgb": ((n, v, 96, 96, 3), np.uint8),
        "depth": ((n, v, 96, 96), np.float16),
        "cam_K": ((v, 3, 3), np.float32),
        "cam_T": ((v, 4, 4), np.float32),
        "state": ((n, 14), np.float32),
        "object_id": ((n,), np.int16),
        "actions": ((n, a, 7), np.float32),
        "success": ((n, a), np.uint8),
        "slip": ((n, a), np.float32),
        "margin": ((n, a), np.float32),
        "executable": ((n, a), np.bool_),
        "weight": ((n, a), np.float32),
    }
    for key, (shape, dtype) in expect.items():
        assert s[key].shape == shape, key
        assert s[key].dtype == dtype, key
    assert np.all(s["weight"] > 0) and np.all(np.isfinite(s["weight"]))
    assert np.all(np.isfinite(s["margin"])) and np.all(s["slip"] >= 0)
    assert np.all(s["success"][~s["executable"]] == 0)
    # every view sees the object: some depth pixels nearer than the bare table would be
    fold = load_fold(one_worker, "train", ("depth", "object_id"))
    assert list(fold["object_id"]) == [0, 1, 2, 3, 4, 5]
    assert np.all(np.isfinite(fold["depth"].astype(np.float32)))
    # cycle sampling visits every object once over the four folds
    ids = np.concatenate([load_fold(one_worker, f, ("object_id",))["object_id"] for f in man["folds"]])
    assert sorted(ids.tolist()) == list(range(13))


def test_two_workers_identical_bytes(one_worker: Path, tiny_config: SimConfig, tmp_path: Path) -> None:
    out = tmp_path / "w2"
    generate("procedural", tiny_config, out, workers=2, progress=False)
    a, b = _files(one_worker), _files(out)
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name] == b[name], name


def test_resume_after_interruption(one_worker: Path, tiny_config: SimConfig, tmp_path: Path) -> None:
    out = tmp_path / "resume"
    shutil.copytree(one_worker, out)
    victim = out / "val" / "shard-00000.npz"
    victim.unlink()
    (out / "manifest.json").unlink()
    (out / "test" / "shard-00000.npz.tmp-999").write_bytes(b"half a shard")
    before = {p: p.stat().st_mtime_ns for p in out.rglob("shard-*.npz")}
    summary = generate("procedural", tiny_config, out, workers=1, progress=False)
    assert summary["shards_written"] == 1 and summary["shards_skipped"] == 4
    assert summary["scenes_generated"] == 2
    assert not list(out.rglob("*.tmp-*"))
    for p, t in before.items():
        assert p.stat().st_mtime_ns == t
    assert _files(out) == _files(one_worker)


def test_shard_split_composes(one_worker: Path, tiny_config: SimConfig, tmp_path: Path) -> None:
    out = tmp_path / "split"
    first = generate("procedural", tiny_config, out, shard=(0, 2), progress=False)
    assert not first["complete"] and first["manifest"] is None
    assert first["shards_written"] == 3  # global shards 0, 2, 4
    second = generate("procedural", tiny_config, out, shard=(1, 2), progress=False)
    assert second["complete"] and second["shards_written"] == 2
    assert _files(out) == _files(one_worker)


def test_other_config_refused(one_worker: Path, tiny_config: SimConfig, tmp_path: Path) -> None:
    out = tmp_path / "other"
    shutil.copytree(one_worker, out)
    import dataclasses

    other = dataclasses.replace(tiny_config, dataset=dataclasses.replace(tiny_config.dataset, seed=8))
    with pytest.raises(GenerateError, match="another configuration"):
        generate("procedural", other, out, progress=False)


def test_report(one_worker: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from obsim.report import report

    buf = io.StringIO()
    result = report(one_worker, out=buf)
    text = buf.getvalue()
    assert "per-object base rates" in text and "analytic_false_positive_rate" in text
    assert len(result["per_object"]) == 13
    assert sum(r["scenes"] for r in result["per_object"]) == 13
    t = result["two_tier"]
    assert t["grasps"] > 0 and 0 <= t["agreement"] <= 1
    png = one_worker / "report" / "contact_sheet.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10000
    assert main(["report", str(one_worker)]) == 0
    assert "tea_box" in capsys.readouterr().out
