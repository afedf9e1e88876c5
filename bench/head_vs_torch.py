"""Outcome head: Rust (``outcome_bottleneck.Head``) against PyTorch, same weights, same process.

Usage: ``python bench/head_vs_torch.py [--bundle DIR] [--repeats N]``.

K = 32 latent samples x N_a = 8 candidates, d = 64, one thread for both
(``torch.set_num_threads(1)``; the Rust forward is sequential). The two are
timed interleaved (torch call, Rust call, torch call, ...) after a warm-up, so
that load from other processes hits both alike; the medians are reported.
Prints one JSON line:

- ``torch_ms``, ``rust_ms``: median wall time of one cross-product forward;
- ``ratio``: rust_ms / torch_ms;
- ``gflops``: the Rust forward's arithmetic (2 flops per multiply-add of every
  layer, ``Head.flops``) over ``rust_ms``;
- ``isa``: the kernel path the Rust head ran (``avx512``, ``avx2``; the
  process default, which ``OB_ISA`` forces), named by the lanes of the peak;
- ``peak_fraction``: gflops over the measured single-core f32 FMA peak of
  that path (``outcome_bottleneck.fma_peak_gflops``: a register-resident loop
  of 12 independent vector FMAs; best of 40 short runs),
  reported as ``peak_gflops`` with its ``peak_lanes``; measured before and
  after the timed runs, the larger kept. On a loaded machine both figures
  move: compare ``ratio`` (interleaved, so load hits both sides alike);
- ``max_abs_diff``: the largest |rust - torch| over the outputs (a sanity check).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import outcome_bottleneck as ob
from obtrain.config import HeadConfig, config_hash
from obtrain.export import export_head, fresh_head, load_head_bundle

K, N_A, D = 32, 8, 64


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--bundle", type=Path, default=None, help="bundle folder (default: a seeded d=64 head)"
    )
    parser.add_argument("--repeats", type=int, default=400)
    parser.add_argument("--warmup", type=int, default=50)
    args = parser.parse_args()

    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory() as tmp:
        bundle = args.bundle
        if bundle is None:
            bundle = Path(tmp) / "bundle"
            export_head(fresh_head(HeadConfig(latent_dim=D), seed=13), bundle, config_hash({"bench": 1}))
        rust = ob.Head.load(bundle)
        model = load_head_bundle(bundle)

    rng = np.random.default_rng(0)
    z = rng.standard_normal((K, rust.latent_dim)).astype(np.float32)
    a = rng.standard_normal((N_A, 7)).astype(np.float32) * 0.1
    zt, at = torch.from_numpy(z), torch.from_numpy(a)

    # The peak is measured before and after the timed runs and the larger kept,
    # so that a burst of load from other processes lowers it only if it lasts.
    peak_before = ob.fma_peak_gflops()
    torch_t: list[float] = []
    rust_t: list[float] = []
    with torch.inference_mode():
        for i in range(args.warmup + args.repeats):
            t0 = time.perf_counter()
            ref = model.cross(zt, at)
            t1 = time.perf_counter()
            out = rust.forward(z, a)
            t2 = time.perf_counter()
            if i >= args.warmup:
                torch_t.append(t1 - t0)
                rust_t.append(t2 - t1)
    diff = float(np.abs(out - ref.numpy()).max())
    torch_ms = statistics.median(torch_t) * 1e3
    rust_ms = statistics.median(rust_t) * 1e3
    gflops = rust.flops(K, N_A) / (rust_ms * 1e-3) / 1e9
    peak_after = ob.fma_peak_gflops()
    peaks = [p for p in (peak_before, peak_after) if p is not None]
    peak_gflops, lanes = max(peaks) if peaks else (float("nan"), 0)
    print(
        json.dumps(
            {
                "bench": "head_vs_torch",
                "k": K,
                "n_a": N_A,
                "d": rust.latent_dim,
                "threads": 1,
                "isa": {16: "avx512", 8: "avx2"}.get(lanes, "scalar"),
                "torch_ms": round(torch_ms, 4),
                "rust_ms": round(rust_ms, 4),
                "ratio": round(rust_ms / torch_ms, 4),
                "mflop": round(rust.flops(K, N_A) / 1e6, 2),
                "gflops": round(gflops, 2),
                "peak_gflops": round(peak_gflops, 2),
                "peak_lanes": lanes,
                "peak_fraction": round(gflops / peak_gflops, 4),
                "max_abs_diff": diff,
                "torch_version": torch.__version__,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
