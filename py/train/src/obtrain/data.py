"""Reader of the dataset format of docs/dataset.md (Dex-Net-style npz shards).

Layout: ``DIR/manifest.json`` and ``DIR/<fold>/shard-NNNNN.npz``; folds are
``train``, ``val``, ``cal`` and ``test``. Per shard of S scenes, V views and
N_a candidates:

===============  =====================  ==========================================
key              dtype, shape           meaning
===============  =====================  ==========================================
``rgb``          u8 (S, V, H, W, 3)     images (image datasets)
``depth``        f16 (S, V, H, W)       depth in metres (image datasets)
``obs``          f32 (S, V, D) or       vector observations (synthetic oracle,
                 (S, D)                 ``obsim synthetic``), instead of
                                        ``rgb``/``depth``; (S, D) is one view
``state``        f32 (S, 14)            Eq. state (privileged baseline only);
                                        (S, 6) on the synthetic oracle
``object_id``    i16 (S,)               optional for vector datasets (0)
``actions``      f32 (S, N_a, 7)        Eq. action
``success``      u8 (S, N_a)            lift success
``slip``         f32 (S, N_a)           >= 0
``margin``       f32 (S, N_a)           analytic-tier margin
``executable``   bool (S, N_a)          only executable pairs enter loss/metrics
``weight``       f32 (S, N_a)           d rho / d nu, >= 0
===============  =====================  ==========================================

``cam_K``/``cam_T`` may be present and are not read by training. Any missing
fold, missing key, shape mismatch or non-finite label is a
:class:`DatasetError` naming the file and the key.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

FOLDS = ("train", "val", "cal", "test")
CORPUS_VERSION = 3
"""The MuJoCo corpus version this reader accepts (obsim.shards.CORPUS_VERSION; synthetic sets have none)."""

LABEL_KEYS = ("state", "actions", "success", "slip", "margin", "executable", "weight")


class DatasetError(ValueError):
    """A dataset folder that does not follow docs/dataset.md; the message names the file and key."""


@dataclass(frozen=True)
class Fold:
    """One fold, all shards concatenated along the scene axis."""

    name: str
    images: npt.NDArray[np.uint8] | None  # rgb (S, V, H, W, 3)
    depth: npt.NDArray[np.float16] | None  # (S, V, H, W)
    obs: npt.NDArray[np.float32] | None  # (S, V, D)
    state: npt.NDArray[np.float32]
    object_id: npt.NDArray[np.int16]
    actions: npt.NDArray[np.float32]
    success: npt.NDArray[np.uint8]
    slip: npt.NDArray[np.float32]
    margin: npt.NDArray[np.float32]
    executable: npt.NDArray[np.bool_]
    weight: npt.NDArray[np.float32]

    @property
    def n_scenes(self) -> int:
        return int(self.actions.shape[0])

    @property
    def n_cand(self) -> int:
        return int(self.actions.shape[1])

    @property
    def n_views(self) -> int:
        if self.obs is not None:
            return int(self.obs.shape[1])
        assert self.images is not None
        return int(self.images.shape[1])

    @property
    def is_image(self) -> bool:
        return self.images is not None

    def view_shape(self) -> tuple[int, ...]:
        """One view's shape as the encoder sees it: (4, H, W) or (D,)."""
        if self.obs is not None:
            return (int(self.obs.shape[2]),)
        assert self.images is not None
        return (4, int(self.images.shape[2]), int(self.images.shape[3]))

    def select(self, idx: npt.NDArray[np.int64]) -> Fold:
        """The scenes ``idx`` as a new fold (copies)."""

        def take(a: npt.NDArray[np.generic] | None) -> npt.NDArray[np.generic] | None:
            return None if a is None else a[idx]

        return replace(
            self,
            images=take(self.images),  # type: ignore[arg-type]
            depth=take(self.depth),  # type: ignore[arg-type]
            obs=take(self.obs),  # type: ignore[arg-type]
            state=self.state[idx],
            object_id=self.object_id[idx],
            actions=self.actions[idx],
            success=self.success[idx],
            slip=self.slip[idx],
            margin=self.margin[idx],
            executable=self.executable[idx],
            weight=self.weight[idx],
        )

    def observations(
        self, idx: npt.NDArray[np.int64], views: int = 0, state_input: bool = False
    ) -> torch.Tensor:
        """Encoder input for scenes ``idx``: (B, V, 4, H, W) RGB in [0, 1] + depth in m,
        (B, V, D) vectors, or (B, 1, 14) with ``state_input`` (privileged baseline).
        ``views`` > 0 keeps the first ``views`` views."""
        if state_input:
            return torch.from_numpy(self.state[idx]).float()[:, None, :]
        v = slice(None) if views <= 0 else slice(0, views)
        if self.obs is not None:
            return torch.from_numpy(np.ascontiguousarray(self.obs[idx][:, v])).float()
        assert self.images is not None and self.depth is not None
        rgb = torch.from_numpy(np.ascontiguousarray(self.images[idx][:, v])).float().div_(255.0)
        depth = torch.from_numpy(np.ascontiguousarray(self.depth[idx][:, v].astype(np.float32)))
        return torch.cat([rgb.permute(0, 1, 4, 2, 3), depth[:, :, None]], dim=2)


@dataclass(frozen=True)
class Dataset:
    root: Path
    manifest: dict[str, object]
    manifest_hash: str
    folds: dict[str, Fold]


def _require(z: np.lib.npyio.NpzFile, key: str, path: Path) -> npt.NDArray[np.generic]:
    if key not in z.files:
        raise DatasetError(f"{path}: missing key {key!r} (docs/dataset.md)")
    return np.asarray(z[key])


def _read_shard(path: Path) -> dict[str, npt.NDArray[np.generic]]:
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise DatasetError(f"{path}: not a readable npz file ({exc})") from exc
    with z:
        out = {k: _require(z, k, path) for k in LABEL_KEYS}
        if "obs" in z.files:
            obs = np.asarray(z["obs"])
            out["obs"] = obs[:, None, :] if obs.ndim == 2 else obs  # (S, D): one view
            s0 = out["actions"].shape[0]
            out["object_id"] = (
                np.asarray(z["object_id"]) if "object_id" in z.files else np.zeros(s0, dtype=np.int16)
            )
        else:
            out["object_id"] = _require(z, "object_id", path)
            out["rgb"] = _require(z, "rgb", path)
            out["depth"] = _require(z, "depth", path)
    s, n_a = out["actions"].shape[:2] if out["actions"].ndim == 3 else (-1, -1)
    if out["actions"].ndim != 3 or out["actions"].shape[2] != 7:
        raise DatasetError(f"{path}: key 'actions' must be (S, N_a, 7), found {out['actions'].shape}")
    if out["state"].ndim != 2 or out["state"].shape[0] != s:
        raise DatasetError(f"{path}: key 'state' must be (S, n_state), found {out['state'].shape}")
    expect = {
        "object_id": (s,),
        "success": (s, n_a),
        "slip": (s, n_a),
        "margin": (s, n_a),
        "executable": (s, n_a),
        "weight": (s, n_a),
    }
    for key, shape in expect.items():
        if out[key].shape != shape:
            raise DatasetError(f"{path}: key {key!r} must have shape {shape}, found {out[key].shape}")
    if "obs" in out:
        if out["obs"].ndim != 3 or out["obs"].shape[0] != s:
            raise DatasetError(f"{path}: key 'obs' must be (S, V, D) with S={s}, found {out['obs'].shape}")
    else:
        rgb, depth = out["rgb"], out["depth"]
        if rgb.ndim != 5 or rgb.shape[0] != s or rgb.shape[4] != 3 or rgb.dtype != np.uint8:
            raise DatasetError(f"{path}: key 'rgb' must be u8 (S, V, H, W, 3), found {rgb.dtype} {rgb.shape}")
        if depth.shape != rgb.shape[:4]:
            raise DatasetError(
                f"{path}: key 'depth' must be (S, V, H, W) = {rgb.shape[:4]}, found {depth.shape}"
            )
    for key in ("actions", "slip", "margin", "weight"):
        if not np.all(np.isfinite(out[key])):
            raise DatasetError(f"{path}: key {key!r} holds non-finite values")
    if np.any(np.asarray(out["weight"], dtype=np.float64) < 0):
        raise DatasetError(f"{path}: key 'weight' holds negative values")
    if np.any(np.asarray(out["success"], dtype=np.int64) > 1):
        raise DatasetError(f"{path}: key 'success' must be 0/1")
    return out


def read_fold(root: Path, name: str) -> Fold:
    folder = root / name
    shards = sorted(folder.glob("shard-*.npz")) if folder.is_dir() else []
    if not shards:
        raise DatasetError(f"{folder}: fold {name!r} is missing (expected {name}/shard-NNNNN.npz)")
    parts = [_read_shard(p) for p in shards]
    keys = set(parts[0])
    for p, part in zip(shards, parts, strict=True):
        if set(part) != keys:
            raise DatasetError(f"{p}: its keys differ from {shards[0].name}'s")
        for k in keys:
            if part[k].shape[1:] != parts[0][k].shape[1:]:
                raise DatasetError(f"{p}: key {k!r} shape {part[k].shape} differs from {shards[0].name}'s")
    cat = {k: np.concatenate([p[k] for p in parts], axis=0) for k in keys}
    return Fold(
        name=name,
        images=cat["rgb"].astype(np.uint8) if "rgb" in cat else None,
        depth=cat["depth"].astype(np.float16) if "depth" in cat else None,
        obs=cat["obs"].astype(np.float32) if "obs" in cat else None,
        state=cat["state"].astype(np.float32),
        object_id=cat["object_id"].astype(np.int16),
        actions=cat["actions"].astype(np.float32),
        success=cat["success"].astype(np.uint8),
        slip=cat["slip"].astype(np.float32),
        margin=cat["margin"].astype(np.float32),
        executable=cat["executable"].astype(np.bool_),
        weight=cat["weight"].astype(np.float32),
    )


def load_dataset(root: Path, folds: tuple[str, ...] = FOLDS) -> Dataset:
    """Reads ``root/manifest.json`` and the named folds."""
    root = Path(root)
    mpath = root / "manifest.json"
    if not mpath.is_file():
        raise DatasetError(f"{mpath}: missing dataset manifest (docs/dataset.md)")
    raw = mpath.read_bytes()
    try:
        manifest = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{mpath}: invalid JSON ({exc})") from exc
    if not isinstance(manifest, dict):
        raise DatasetError(f"{mpath}: expected a JSON object")
    if "simulator" in manifest and manifest.get("corpus_version", 1) != CORPUS_VERSION:
        raise DatasetError(
            f"{mpath}: corpus_version {manifest.get('corpus_version', 1)}, obtrain reads {CORPUS_VERSION} "
            "(the corpus changed meaning; docs/dataset.md lists each version); remove it and regenerate"
        )
    loaded = {name: read_fold(root, name) for name in folds}
    return Dataset(root=root, manifest=manifest, manifest_hash=hashlib.sha256(raw).hexdigest(), folds=loaded)
