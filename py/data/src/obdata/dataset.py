"""The corpus format (docs/dataset.md): ``DIR/manifest.json`` and ``DIR/<fold>/shard-NNNNN.npz``.

The one reader and the one writer of the format, numpy only, for ``obsim generate``, ``obsim
synthetic``, the training package and every experiment::

    from obdata import dataset
    man = dataset.load_manifest(DIR, verify=True)   # dict; version checked, hashes with verify
    ds = dataset.load_dataset(DIR, ("train",))      # validated folds (Fold), names the file and key
    raw = dataset.load_fold(DIR, "test", keys=("state", "success"))  # any stored key, concatenated

Per shard of S scenes, V views and N_a candidates (the keys training reads; MuJoCo corpora store
more, listed in docs/dataset.md):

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
``gripper``      f32 (S, G)             optional: each scene's gripper descriptor
                                        (a corpus over a gripper family)
``gripper_id``   i16 (S,)               optional: the scene's family member
===============  =====================  ==========================================

``cam_K``/``cam_T`` are stored once per shard. Any missing fold, missing key, shape mismatch or
non-finite label is a :class:`DatasetError` naming the file and the key.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

CORPUS_VERSION = 3
"""Version of what a MuJoCo corpus's shards mean (docs/dataset.md): 2 = the centre of mass acts
(``mj_setConst``), rho and nu on the admissible set with per-scene weights, success without the
pad-contact rule, ``unstable`` / ``jaws_on_object`` / ``settle_redraws`` stored; 3 = the friction
median is the object's contact material's (``scene.material_friction``, ``material`` in the
manifest's objects). Readers refuse other versions; synthetic and hand-made sets carry none."""

FOLDS = ("train", "val", "cal", "test")
GRIPPER_DESCRIPTOR = (
    "max_opening_m",
    "pad_width_m",
    "pad_height_m",
    "finger_depth_m",
    "max_grip_force_n",
    "pad_friction",
)
"""The gripper descriptor g of the ``gripper`` key (issue 19), in order: largest opening (m), pad
width ``2 pad_half_width_m`` (m), pad height ``2 pad_half_height_m`` (m), finger depth
``jaw_depth_m`` (m), grip-force bound (N), the pads' sliding friction coefficient (1). The contract
shared by the corpus (obsim), the head (``HeadConfig.gripper_names``, head.json ``gripper.names``)
and docs/dataset.md."""
GRIPPER_DESCRIPTOR_UNITS = ("m", "m", "m", "m", "N", "1")
"""Units of :data:`GRIPPER_DESCRIPTOR`, component by component."""
PER_SHARD_KEYS = ("cam_K", "cam_T")
"""Keys stored once per shard (not stacked over scenes)."""
LABEL_KEYS = ("state", "actions", "success", "slip", "margin", "executable", "weight")
MANIFEST = "manifest.json"


class DatasetError(ValueError):
    """A dataset folder that does not follow docs/dataset.md; the message names the file and key."""


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------


def write_npz(path: Path, arrays: dict[str, npt.NDArray[Any]], compress: bool) -> None:
    """Writes an ``np.load``-compatible npz with fixed timestamps (deterministic bytes), atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    with zipfile.ZipFile(tmp, "w") as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            info.create_system = 3
            zf.writestr(info, buf.getvalue(), compresslevel=6 if compress else None)
    os.replace(tmp, path)


def write_manifest(directory: Path, manifest: dict[str, Any]) -> Path:
    """Writes ``DIR/manifest.json`` atomically (sorted keys, one-space indent: deterministic bytes)."""
    path = Path(directory) / MANIFEST
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


def sha256_file(path: Path) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------
# Manifest and shard listing
# ---------------------------------------------------------------------------


def check_corpus_version(manifest: dict[str, Any], path: Path) -> None:
    """Refuses a MuJoCo corpus (its manifest names the ``simulator``) of another ``corpus_version``."""
    if "simulator" not in manifest:
        return
    found = manifest.get("corpus_version", 1)
    if found != CORPUS_VERSION:
        raise DatasetError(
            f"{path}: corpus_version {found}, this reader reads {CORPUS_VERSION} (the corpus changed "
            "meaning; docs/dataset.md lists each version); remove the folder and run `obsim generate`"
        )


def _read_manifest(directory: Path) -> tuple[dict[str, Any], bytes]:
    path = directory / MANIFEST
    if not path.is_file():
        raise DatasetError(
            f"{path}: missing dataset manifest (an incomplete dataset, or not a dataset folder)"
        )
    raw = path.read_bytes()
    try:
        manifest = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: invalid JSON ({exc})") from exc
    if not isinstance(manifest, dict):
        raise DatasetError(f"{path}: expected a JSON object")
    check_corpus_version(manifest, path)
    return manifest, raw


def load_manifest(directory: str | Path, verify: bool = False) -> dict[str, Any]:
    """Reads ``DIR/manifest.json``; with ``verify`` checks every listed shard's sha256."""
    d = Path(directory)
    manifest, _ = _read_manifest(d)
    if verify:
        for fold in manifest["folds"].values():
            for s in fold["shards"]:
                p = d / s["file"]
                if not p.is_file():
                    raise DatasetError(f"{p}: listed in the manifest but missing")
                if sha256_file(p) != s["sha256"]:
                    raise DatasetError(f"{p}: sha256 does not match the manifest")
    return manifest


def _shards(d: Path, manifest: dict[str, Any], fold: str) -> list[Path]:
    listed = manifest.get("folds", {}).get(fold) if isinstance(manifest.get("folds"), dict) else None
    if isinstance(listed, dict) and "shards" in listed:
        return [d / s["file"] for s in listed["shards"]]
    # a hand-made set (its manifest lists fold sizes only): the fold folder's shards in name order,
    # which is the scene order of every generated corpus too
    folder = d / fold
    found = sorted(folder.glob("shard-*.npz")) if folder.is_dir() else []
    if not found:
        raise DatasetError(f"{folder}: fold {fold!r} is missing (expected {fold}/shard-NNNNN.npz)")
    return found


def shard_paths(directory: str | Path, fold: str) -> list[Path]:
    """The fold's shard files in scene order (from the manifest)."""
    d = Path(directory)
    manifest = load_manifest(d)
    folds = manifest.get("folds", {})
    if fold not in folds:
        raise DatasetError(f"{d}: no fold '{fold}' (folds: {', '.join(folds)})")
    return _shards(d, manifest, fold)


# ---------------------------------------------------------------------------
# Raw reading (every stored key)
# ---------------------------------------------------------------------------


def load_shard(path: str | Path) -> dict[str, npt.NDArray[Any]]:
    """All arrays of one shard."""
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise DatasetError(f"{path}: not a readable npz file ({exc})") from exc
    with z:
        return {k: np.asarray(z[k]) for k in z.files}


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


# ---------------------------------------------------------------------------
# Validated reading (what training and the experiments read)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Fold:
    """One fold, all shards concatenated along the scene axis (numpy arrays, validated)."""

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
    gripper: npt.NDArray[np.float32] | None = None  # (S, G): a corpus over a gripper family
    gripper_id: npt.NDArray[np.int16] | None = None  # (S,)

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

    def select(self: _F, idx: npt.NDArray[np.int64]) -> _F:
        """The scenes ``idx`` as a new fold (copies)."""

        def take(a: npt.NDArray[Any] | None) -> npt.NDArray[Any] | None:
            return None if a is None else a[idx]

        return replace(
            self,
            images=take(self.images),
            depth=take(self.depth),
            obs=take(self.obs),
            state=self.state[idx],
            object_id=self.object_id[idx],
            actions=self.actions[idx],
            success=self.success[idx],
            slip=self.slip[idx],
            margin=self.margin[idx],
            executable=self.executable[idx],
            weight=self.weight[idx],
            gripper=take(self.gripper),
            gripper_id=take(self.gripper_id),
        )

    def observation_array(
        self, idx: npt.NDArray[np.int64], views: int = 0, state_input: bool = False
    ) -> npt.NDArray[np.float32]:
        """Encoder input for scenes ``idx``, f32: (B, V, 4, H, W) RGB in [0, 1] + depth in m,
        (B, V, D) vectors, or (B, 1, 14) with ``state_input`` (privileged baseline).
        ``views`` > 0 keeps the first ``views`` views."""
        if state_input:
            return np.ascontiguousarray(self.state[idx].astype(np.float32)[:, None, :])
        v = slice(None) if views <= 0 else slice(0, views)
        if self.obs is not None:
            return np.ascontiguousarray(self.obs[idx][:, v].astype(np.float32))
        assert self.images is not None and self.depth is not None
        rgb = self.images[idx][:, v].astype(np.float32) / np.float32(255.0)
        depth = self.depth[idx][:, v].astype(np.float32)
        return np.ascontiguousarray(np.concatenate([rgb.transpose(0, 1, 4, 2, 3), depth[:, :, None]], axis=2))


_F = TypeVar("_F", bound=Fold)


@dataclass(frozen=True)
class Dataset:
    root: Path
    manifest: dict[str, object]
    manifest_hash: str
    folds: dict[str, Any]


def _require(z: Any, key: str, path: Path) -> npt.NDArray[Any]:
    if key not in z.files:
        raise DatasetError(f"{path}: missing key {key!r} (docs/dataset.md)")
    return np.asarray(z[key])


def read_shard(path: Path) -> dict[str, npt.NDArray[Any]]:
    """The keys training reads from one shard, shapes and values checked."""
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
        for key in ("gripper", "gripper_id"):
            if key in z.files:
                out[key] = np.asarray(z[key])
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
    if ("gripper" in out) != ("gripper_id" in out):
        raise DatasetError(f"{path}: keys 'gripper' and 'gripper_id' come together (docs/dataset.md)")
    if "gripper" in out:
        if out["gripper"].ndim != 2 or out["gripper"].shape[0] != s:
            raise DatasetError(
                f"{path}: key 'gripper' must be (S, G) with S={s}, found {out['gripper'].shape}"
            )
        if out["gripper_id"].shape != (s,):
            raise DatasetError(
                f"{path}: key 'gripper_id' must have shape {(s,)}, found {out['gripper_id'].shape}"
            )
        if not np.all(np.isfinite(out["gripper"])):
            raise DatasetError(f"{path}: key 'gripper' holds non-finite values")
    for key in ("actions", "slip", "margin", "weight"):
        if not np.all(np.isfinite(out[key])):
            raise DatasetError(f"{path}: key {key!r} holds non-finite values")
    if np.any(np.asarray(out["weight"], dtype=np.float64) < 0):
        raise DatasetError(f"{path}: key 'weight' holds negative values")
    if np.any(np.asarray(out["success"], dtype=np.int64) > 1):
        raise DatasetError(f"{path}: key 'success' must be 0/1")
    return out


def _read_fold(root: Path, manifest: dict[str, Any], name: str, fold_type: type[_F]) -> _F:
    shards = _shards(root, manifest, name)
    if not shards:
        raise DatasetError(f"{root / name}: fold {name!r} has no shards (expected {name}/shard-NNNNN.npz)")
    parts = [read_shard(p) for p in shards]
    keys = set(parts[0])
    for p, part in zip(shards, parts, strict=True):
        if set(part) != keys:
            raise DatasetError(f"{p}: its keys differ from {shards[0].name}'s")
        for k in keys:
            if part[k].shape[1:] != parts[0][k].shape[1:]:
                raise DatasetError(f"{p}: key {k!r} shape {part[k].shape} differs from {shards[0].name}'s")
    cat = {k: np.concatenate([p[k] for p in parts], axis=0) for k in keys}
    return fold_type(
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
        gripper=cat["gripper"].astype(np.float32) if "gripper" in cat else None,
        gripper_id=cat["gripper_id"].astype(np.int16) if "gripper_id" in cat else None,
    )


def load_dataset(root: str | Path, folds: tuple[str, ...] = FOLDS, fold_type: type[Fold] = Fold) -> Dataset:
    """Reads ``root/manifest.json`` and the named folds as ``fold_type`` (a :class:`Fold` or a subclass:
    obtrain's adds the torch view of the observations)."""
    root = Path(root)
    manifest, raw = _read_manifest(root)
    loaded = {name: _read_fold(root, manifest, name, fold_type) for name in folds}
    return Dataset(root=root, manifest=manifest, manifest_hash=hashlib.sha256(raw).hexdigest(), folds=loaded)


__all__ = [
    "CORPUS_VERSION",
    "FOLDS",
    "GRIPPER_DESCRIPTOR",
    "GRIPPER_DESCRIPTOR_UNITS",
    "LABEL_KEYS",
    "MANIFEST",
    "PER_SHARD_KEYS",
    "Dataset",
    "DatasetError",
    "Fold",
    "check_corpus_version",
    "load_dataset",
    "load_fold",
    "load_manifest",
    "load_shard",
    "read_shard",
    "sha256_file",
    "shard_paths",
    "write_manifest",
    "write_npz",
]
