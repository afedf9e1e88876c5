"""A 2-view training corpus for E6 from a MuJoCo corpus (docs/sensing.md, "Measured").

``obtrain fit`` fuses the first ``views`` ring views of every scene, so an
encoder trained on the 8-view set never sees the 1- and 2-view sets E6 encodes
(``o_0`` and ``o_0 ∪ o_b``). This writes a derived corpus whose scenes hold
two views: ring camera 0 twice (with probability ``p_single``; under the
encoder's mean-of-features fusion this is exactly the single view ``o_0``) or
camera 0 and a uniformly drawn other camera ``b``. Scene i of fold f draws from
``numpy.random.default_rng(SeedSequence([seed, f, i]))`` (one uniform, then one
integer). Every other key is copied; ``manifest.json`` gets ``views = 2`` and a
``derived_from`` record (source manifest hash, rule, seed).

    python -m obtrain.experiments.view_sets SRC OUT [--seed 0] [--p-single 0.5]
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np

from obtrain.data import FOLDS


def pair_views(n_views: int, fold_index: int, scene: int, seed: int, p_single: float) -> tuple[int, int]:
    rng = np.random.default_rng(np.random.SeedSequence([seed, fold_index, scene]))
    single = rng.random() < p_single
    b = int(rng.integers(1, n_views))
    return (0, 0) if single else (0, b)


def write_view_set_corpus(src: Path, out: Path, seed: int = 0, p_single: float = 0.5) -> Path:
    raw = (src / "manifest.json").read_bytes()
    manifest = json.loads(raw)
    out.mkdir(parents=True, exist_ok=True)
    for f, name in enumerate(FOLDS):
        entry = manifest["folds"].get(name)
        if not entry:
            continue
        new_shards = []
        for shard in entry["shards"]:
            with np.load(src / shard["file"]) as z:
                arrays = {k: np.asarray(z[k]) for k in z.files}
            first = int(shard.get("first_scene", 0))
            n_views = arrays["rgb"].shape[1]
            pairs = np.array(
                [pair_views(n_views, f, first + j, seed, p_single) for j in range(arrays["rgb"].shape[0])]
            )
            rows = np.arange(pairs.shape[0])[:, None]
            arrays["rgb"] = np.ascontiguousarray(arrays["rgb"][rows, pairs])
            arrays["depth"] = np.ascontiguousarray(arrays["depth"][rows, pairs])
            arrays["view_pairs"] = pairs.astype(np.int16)
            for key in ("cam_K", "cam_T"):
                arrays.pop(key, None)  # per-camera arrays no longer index the views
            path = out / shard["file"]
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, **arrays)  # type: ignore[arg-type]
            new_shards.append({**shard, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()})
        manifest["folds"][name] = {**entry, "shards": new_shards}
    manifest["views"] = 2
    manifest["derived_from"] = {
        "manifest_sha256": hashlib.sha256(raw).hexdigest(),
        "rule": "views (0, 0) with probability p_single else (0, b), b uniform in 1..V-1; "
        "default_rng(SeedSequence([seed, fold, scene]))",
        "seed": seed,
        "p_single": p_single,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("src", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--p-single", type=float, default=0.5)
    args = p.parse_args(argv)
    write_view_set_corpus(args.src, args.out, args.seed, args.p_single)
    print(f"2-view corpus -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
