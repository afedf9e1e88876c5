"""A small multi-view fixture in the dataset format of docs/dataset.md, for the training-loop tests.

Not an oracle: the synthetic oracle (docs/sim.md) is ``obsim.synthetic`` and
the synthetic-oracle training test (``test_train_synthetic.py``) runs on it.
This fixture stays for the loop tests (resume, NaN stop, variants, torchrun,
bad input) because it carries what the oracle does not: several views per
scene (mean fusion inside the encoder), object ids (leave-one-object-out),
proposal weights d rho / d nu != 1 and non-executable candidates.

Task (all draws from ``numpy.random.default_rng(SeedSequence([seed, fold]))``):
state x ~ N(0, I_6); each of V views observes o_v = A_v x + 0.05 noise with a
fixed random A_v (8 x 6, from ``default_rng(seed)``); only u = x[:3] matters
for outcomes. Actions a are drawn from the proposal nu = N(0, 1.2^2 I_7);
rho = N(0, I_7), so weight = d rho / d nu = prod_j N(a_j; 0, 1) / N(a_j; 0, 1.2^2).
With c = u . a[:3] / sqrt(3):

- success ~ Bern(sigmoid(2 c - 0.5 a[6]^2 + 0.5));
- margin = 0.5 tanh(c) + 0.05 noise;
- slip = 0 when P = sigmoid(1 + c) says so, else log-normal(-3 + 0.3 c, 0.5^2);
- executable = ||a[:3]|| < 4.5 (about 99.8% of draws).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from obdata.dataset import GRIPPER_DESCRIPTOR

FOLD_INDEX = {"train": 0, "val": 1, "cal": 2, "test": 3}


def _sigmoid(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = 1.0 / (1.0 + np.exp(-x))
    return out


def fold_arrays(n: int, n_cand: int, views: int, seed: int, fold: str) -> dict[str, np.ndarray]:
    mix = np.random.default_rng(seed)
    a_views = mix.standard_normal((views, 8, 6)).astype(np.float32) / np.sqrt(6.0)
    rng = np.random.default_rng(np.random.SeedSequence([seed, FOLD_INDEX[fold]]))
    x = rng.standard_normal((n, 6))
    obs = np.einsum("vij,sj->svi", a_views, x) + 0.05 * rng.standard_normal((n, views, 8))
    a = 1.2 * rng.standard_normal((n, n_cand, 7))
    u = x[:, :3]
    c = np.einsum("sj,snj->sn", u, a[..., :3]) / np.sqrt(3.0)
    success = rng.random((n, n_cand)) < _sigmoid(2.0 * c - 0.5 * a[..., 6] ** 2 + 0.5)
    margin = 0.5 * np.tanh(c) + 0.05 * rng.standard_normal((n, n_cand))
    zero = rng.random((n, n_cand)) < _sigmoid(1.0 + c)
    slip = np.where(zero, 0.0, np.exp(-3.0 + 0.3 * c + 0.5 * rng.standard_normal((n, n_cand))))
    log_w = (-0.5 * a**2 + 0.5 * (a / 1.2) ** 2 + np.log(1.2)).sum(axis=-1)
    state = np.zeros((n, 14), dtype=np.float32)
    state[:, :6] = x
    return {
        "obs": obs.astype(np.float32),
        "state": state,
        "object_id": (np.arange(n) % 4).astype(np.int16),
        "actions": a.astype(np.float32),
        "success": success.astype(np.uint8),
        "slip": slip.astype(np.float32),
        "margin": margin.astype(np.float32),
        "executable": np.linalg.norm(a[..., :3], axis=-1) < 4.5,
        "weight": np.exp(log_w).astype(np.float32),
    }


def write_dataset(
    root: Path,
    sizes: dict[str, int],
    n_cand: int = 4,
    views: int = 2,
    seed: int = 0,
    shard_size: int = 50_000,
    n_cand_by_fold: dict[str, int] | None = None,
) -> Path:
    """Writes ``root/manifest.json`` and ``root/<fold>/shard-NNNNN.npz``."""
    root.mkdir(parents=True, exist_ok=True)
    for fold, n in sizes.items():
        arrays = fold_arrays(n, (n_cand_by_fold or {}).get(fold, n_cand), views, seed, fold)
        (root / fold).mkdir(exist_ok=True)
        for i, start in enumerate(range(0, n, shard_size)):
            part = {k: v[start : start + shard_size] for k, v in arrays.items()}
            np.savez(root / fold / f"shard-{i:05d}.npz", **part)  # type: ignore[arg-type]
    manifest = {
        "kind": "obtrain-test-synthetic",
        "seed": seed,
        "folds": sizes,
        "n_cand": n_cand,
        "views": views,
    }
    (root / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return root


#: A two-member gripper family (the descriptor of docs/sim.md, "Gripper family").
NAMES = GRIPPER_DESCRIPTOR
MEMBERS = np.array([[0.08, 0.022, 0.018, 0.045, 20.0, 0.1], [0.05, 0.03, 0.02, 0.03, 40.0, 0.9]], np.float32)


def write_family_dataset(root: Path, sizes: dict[str, int], members: np.ndarray | None = None) -> Path:
    """The loop fixture's task (4 candidates, 2 views) over ``members`` (default the two
    :data:`MEMBERS`), member = scene index mod their count; member 1's candidates also succeed
    with probability 0.9 each (an outcome that depends on the gripper, not on the views). Shards
    store ``gripper``/``gripper_id``, the manifest the ``gripper_family`` (ranges from the
    members)."""
    from obdata.dataset import write_manifest, write_npz

    members = MEMBERS if members is None else np.asarray(members, np.float32)
    for f, (name, n) in enumerate(sizes.items()):
        arr = fold_arrays(n, 4, 2, 0, name)
        gid = (np.arange(n) % len(members)).astype(np.int16)
        rng = np.random.default_rng(100 + f)
        p1 = rng.random((n, 4)) < 0.9
        lifted = p1 | (arr["success"] == 1)
        arr["success"] = np.where(gid[:, None] == 1, lifted, arr["success"]).astype(np.uint8)
        arr["gripper"], arr["gripper_id"] = members[gid], gid
        write_npz(root / name / "shard-00000.npz", arr, compress=False)
    write_manifest(
        root,
        {
            "folds": {k: v for k, v in sizes.items()},
            "gripper_family": {
                "names": list(NAMES),
                "min": members.min(0).tolist(),
                "max": members.max(0).tolist(),
                "members": members.tolist(),
            },
        },
    )
    return root
