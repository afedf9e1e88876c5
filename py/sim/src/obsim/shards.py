"""The shard files of a corpus (docs/dataset.md): the version of what they mean, their
deterministic npz writer and their checksum. numpy only, so that reading a dataset
(:mod:`obsim.dataset`) or writing the synthetic oracle never imports the MuJoCo generator."""

from __future__ import annotations

import hashlib
import io
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

CORPUS_VERSION = 3
"""Version of what the shards mean (docs/dataset.md): 2 = the centre of mass acts (``mj_setConst``),
rho and nu on the admissible set with per-scene weights, success without the pad-contact rule,
``unstable`` / ``jaws_on_object`` / ``settle_redraws`` stored; 3 = the friction median is the
object's contact material's (``scene.material_friction``, ``material`` in the manifest's objects).
Readers refuse other versions."""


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


def sha256_file(path: Path) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


__all__ = ["CORPUS_VERSION", "sha256_file", "write_npz"]
