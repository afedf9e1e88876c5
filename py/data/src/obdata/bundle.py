"""The bundle folder's ``manifest.json`` (docs/training.md, "Bundle"): the sha256 of every file of the
bundle, the dataset manifest's hash and the git commit; and the bundle hash that ``calibration.json``
and ``sensing.json`` record so that a calibration stays tied to the model it was computed with.

One writer (:func:`write_manifest`, called by every step that adds a file: export, calibrate,
acquisition, sense-threshold) and one reader (:func:`read_manifest`, which checks the hashes the way
the Rust loader ``outcome_head::bundle`` does).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from obdata.dataset import sha256_file
from obdata.provenance import git_commit

MANIFEST = "manifest.json"
BUNDLE_CORE = ("head.safetensors", "head.json", "encoder.safetensors", "encoder.json")
"""The model's files: :func:`bundle_hash` covers these (calibration and sensing files are not in it)."""


class BundleError(ValueError):
    """A bundle folder whose manifest is missing, malformed or does not match the files."""


def write_manifest(out_dir: Path, dataset_manifest_hash: str | None = None) -> dict[str, Any]:
    """Hashes every file of the bundle folder (except the manifest) into ``manifest.json``."""
    out_dir = Path(out_dir)
    files = {p.name: sha256_file(p) for p in sorted(out_dir.iterdir()) if p.is_file() and p.name != MANIFEST}
    manifest = {"files": files, "dataset_manifest_hash": dataset_manifest_hash, "git_commit": git_commit()}
    (out_dir / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return manifest


def refresh_manifest(out_dir: Path) -> dict[str, Any]:
    """Re-hashes a bundle after a step added or changed a file (calibrate, acquisition,
    sense-threshold), keeping the dataset hash the manifest recorded (None without a manifest)."""
    old = Path(out_dir) / MANIFEST
    dataset_hash = json.loads(old.read_text()).get("dataset_manifest_hash") if old.is_file() else None
    return write_manifest(out_dir, dataset_hash)


def read_manifest(bundle: Path, verify: bool = True) -> dict[str, Any]:
    """``manifest.json`` of a bundle; with ``verify`` every listed file must exist with its sha256."""
    path = Path(bundle) / MANIFEST
    if not path.is_file():
        raise BundleError(f"{path}: no bundle manifest")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise BundleError(f"{path}: invalid JSON ({exc})") from exc
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict):
        raise BundleError(f"{path}: field 'files' must be an object of file name -> sha256")
    if verify:
        for name, digest in sorted(files.items()):
            f = Path(bundle) / name
            if not f.is_file():
                raise BundleError(f"{path}: files.{name}: listed but missing")
            if sha256_file(f) != digest:
                raise BundleError(f"{path}: files.{name}: sha256 does not match the file")
    return dict(manifest)


def bundle_hash(out_dir: Path) -> str:
    """sha256 over the sorted ``name:sha256`` lines of the head and encoder files."""
    out_dir = Path(out_dir)
    lines = [f"{name}:{sha256_file(out_dir / name)}" for name in BUNDLE_CORE if (out_dir / name).is_file()]
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


__all__ = [
    "BUNDLE_CORE",
    "MANIFEST",
    "BundleError",
    "bundle_hash",
    "read_manifest",
    "refresh_manifest",
    "write_manifest",
]
