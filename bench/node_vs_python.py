"""Decision node (Rust) against a pure-Python reference of the same decision.

Usage: ``python bench/node_vs_python.py [--bundle DIR] [--node BIN] [--n N]``.

The reference does what one decision of ``decision-node`` does, in Python:
K = 32 latent samples from N(mu, diag exp(logvar)) (numpy), the torch head
over the K x N_a = 8 cross product (``OutcomeHead.cross``, weights loaded from
the bundle), s and v (divisor K), U, the singleton filter at the calibrated
q_hat (numpy: the ceil((n+1)(1-alpha))-th smallest calibration score), and
argmax s - lambda v; "with logging" adds a JSON record of the decision as
the node writes one (``json.dumps``). One thread on both sides
(``torch.set_num_threads(1)``; the node's head is sequential). The node side
is ``decision-node bench --json --ipc-n 0`` on the same synthetic latents'
distribution. The reference is not bit-identical to the node (different
RNG); it is the same arithmetic, for timing. Prints one JSON line with the
medians and ``ratio = python / node`` for decide-only and with logging.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

import outcome_bottleneck as ob
from obtrain.export import load_head_bundle
from obtrain.head import OutcomeHead

ROOT = Path(__file__).resolve().parents[1]
K, N_A = 32, 8


def load_head(bundle: Path) -> tuple[OutcomeHead, int]:
    model = load_head_bundle(bundle)
    return model, model.config.latent_dim


def python_decision(
    model: OutcomeHead, mu: np.ndarray, logvar: np.ndarray, q_hat: float, lam: float, seq: int
) -> dict:
    rng = np.random.default_rng(seq)
    cand = np.asarray(ob.sample_rho(N_A, 0, seq))  # the node's rho sampler (outcome_head::Rho)
    eps = rng.standard_normal((K, mu.size)).astype(np.float32)
    z = mu + np.exp(0.5 * logvar) * eps
    with torch.no_grad():
        out = model.cross(torch.from_numpy(z), torch.from_numpy(cand))
    p = torch.sigmoid(out[..., 0]).double().numpy()  # (K, N_a)
    s = p.mean(axis=0)
    v = ((p - s) ** 2).mean(axis=0)
    u = float(v.mean())
    filtered = np.flatnonzero((1.0 - s <= q_hat) & (s > q_hat))
    chosen = int(filtered[np.argmax(s[filtered] - lam * v[filtered])]) if filtered.size else -1
    return {
        "seq": seq,
        "cand_s": s.tolist(),
        "cand_v": v.tolist(),
        "u": u,
        "filtered": filtered.tolist(),
        "action_index": chosen,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, default=ROOT / "tests" / "fixtures" / "bundle-tiny")
    parser.add_argument(
        "--node", type=Path, default=None, help="decision-node binary (default: release build)"
    )
    parser.add_argument("--n", type=int, default=400)
    args = parser.parse_args()
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    node = args.node
    if node is None:
        target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
        node = target / "release" / "decision-node"
        if not node.exists():
            subprocess.run(["cargo", "build", "--release", "-q", "-p", "decision-node"], cwd=ROOT, check=True)
    out = subprocess.run(
        [str(node), "bench", "--bundle", str(args.bundle), "--json", "--ipc-n", "0", "--n", str(args.n)],
        capture_output=True,
        text=True,
        check=True,
    )
    rust = json.loads(out.stdout)

    model, d = load_head(args.bundle)
    cal = json.loads((args.bundle / "calibration.json").read_text())
    q_hat = float(cal["scores"][math.ceil((cal["n"] + 1) * (1 - cal["alpha"])) - 1])
    rng = np.random.default_rng(0)
    decide_ms, logged_ms = [], []
    for i in range(args.n + 50):
        mu = (0.5 * rng.standard_normal(d)).astype(np.float32)
        logvar = (-2.0 + 0.1 * rng.standard_normal(d)).astype(np.float32)
        t0 = time.perf_counter()
        rec = python_decision(model, mu, logvar, q_hat, 0.5, i)
        t1 = time.perf_counter()
        json.dumps({"latent": {"mu": mu.tolist(), "logvar": logvar.tolist()}, "decision": rec})
        t2 = time.perf_counter()
        if i >= 50:
            decide_ms.append((t1 - t0) * 1e3)
            logged_ms.append((t2 - t0) * 1e3)
    py_decide = statistics.median(decide_ms)
    py_logged = statistics.median(logged_ms)
    node_decide = rust["in_process"]["decide_only"]["p50_us"] / 1e3
    node_logged = rust["in_process"]["with_logging"]["p50_us"] / 1e3
    print(
        json.dumps(
            {
                "bench": "node_vs_python",
                "k": K,
                "n_a": N_A,
                "latent_dim": d,
                "threads": 1,
                "n": args.n,
                "python_decide_ms": py_decide,
                "node_decide_ms": node_decide,
                "ratio_decide": py_decide / node_decide,
                "python_with_logging_ms": py_logged,
                "node_with_logging_ms": node_logged,
                "ratio_with_logging": py_logged / node_logged,
                "node_p99_with_logging_ms": rust["in_process"]["with_logging"]["p99_us"] / 1e3,
                "node_decisions_per_s": rust["in_process"]["decisions_per_s"],
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
