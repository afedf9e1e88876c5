"""The sensor node's perceive-and-score cycle without rendering, stage by stage, every encoder
inference path side by side (issue 20; docs/sensing.md, "The encoder's inference path and the cycle").

Usage: ``python bench/cycle.py [--node BIN] [--reps N] [--encoders resnet18,small_cnn]
[--views 1,8] [--threads 1,2] [--no-node]``.

One cycle = preprocess (rendered u8 RGB + metres depth -> the encoder's input tensor) + encode
(``obtrain.infer``, to (mu, logvar) as floats) + IPC and the node's decision (a LatentMsg with
8 candidates published over iceoryx2 to a ``decision-node run`` this script starts on a unique
prefix with the fixture bundle, until its DecisionMsg is received). Rendering is left out (it
is the simulator's; ``obtrain closed-loop`` reports it apart).

Encoders: ``resnet18`` (configs/train/paper.toml: features 256) and ``small_cnn`` (the demo's
features 64), seeded random weights, latent d = 64 (the fixture bundle's head, which the node
scores with), 96x96 RGB-D views; every path of ``obtrain.infer.PATHS`` (the bf16 ones where the
CPU has native bf16, the compiled ones where torch inductor can build them; the first
compilation fills inductor's cache, later runs reuse it). For every (encoder, views, threads):
first the sensor's own ``auto`` choice is made exactly as ``obtrain closed-loop`` makes it at
start (a short measured warm-up, ``obtrain.infer.choose_paths``); then every path is measured
side by side, interleaved round-robin (``--reps`` rounds), each cycle timed end to end; the
chosen path's cycle p50 is compared with the fastest path's (``chosen_within_10pct``;
``chosen_over_fastest_encode`` compares preprocess + encode alone, without the
path-independent IPC noise).

Prints one JSON line per (encoder, views, threads) (``"bench": "cycle"``) with the ISA, the
load average, per path the p50 of each stage and the cycle p50/p99, the node's own receive to
publish (from its MCAP log), and the paper's figures beside them (full CPU cycle 16.2 ms, of
which the encoder 14.9 ms); then one ``"bench": "cycle_summary"`` line with the issue's
acceptance figures (2 threads), the oneDNN ISA line and the convolution kernels each path ran
(``ONEDNN_VERBOSE=1`` in a child process).
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import torch

from obtrain.config import ModelConfig
from obtrain.encoder import Encoder, view_set_mask
from obtrain.infer import (
    PATHS,
    InferenceEncoder,
    allowed_paths,
    choose_paths,
    cpu_info,
    measure_paths,
    preload_compiler,
)

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "bundle-tiny"
PAPER_CYCLE_MS, PAPER_ENCODER_MS = 16.2, 14.9
LATENT_DIM, N_CAND, HW = 64, 8, 96
FEATURES = {"resnet18": 256, "small_cnn": 64}
#: The issue's acceptance bounds (cycle p50, ms, 2 threads).
BOUNDS = {("resnet18", 1): 10.0, ("resnet18", 8): 35.0, ("small_cnn", 8): 5.0}


def build(kind: str, seed: int = 0) -> Encoder:
    torch.manual_seed(seed)
    enc = Encoder(ModelConfig(encoder=kind, latent_dim=LATENT_DIM, features=FEATURES[kind]), (4, HW, HW))
    return enc.eval()


def candidates() -> list[list[float]]:
    """8 top-down grasps inside the node's action space."""
    out = []
    for j in range(N_CAND):
        x, y = -0.04 + 0.08 * (j % 4) / 3, -0.02 + 0.04 * (j // 4)
        yaw = np.pi * j / N_CAND
        out.append([x, y, 0.05, float(np.pi * np.cos(yaw)), float(np.pi * np.sin(yaw)), 0.0, 0.05])
    return out


def _onednn_child(kinds: list[str]) -> int:
    """Child mode: one forward per (encoder, path) with ONEDNN_VERBOSE=1, separated by markers."""
    libc = ctypes.CDLL(None)
    torch.set_num_threads(1)
    for kind in kinds:
        enc = build(kind)
        for path in allowed_paths(enc, True):
            ie = InferenceEncoder(enc, path)
            rgb = np.zeros((1, HW, HW, 3), dtype=np.uint8)
            depth = np.full((1, HW, HW), 0.3, dtype=np.float32)
            sys.stdout.flush()
            libc.fflush(None)
            print(f"##path {kind} {path}", flush=True)
            ie(ie.preprocess(rgb, depth), view_set_mask([[0]]))
            sys.stdout.flush()
            libc.fflush(None)
    return 0


def onednn_kernels(kinds: list[str]) -> dict[str, Any]:
    """The oneDNN ISA line and, per encoder and path, the convolution implementations that ran."""
    env = {**os.environ, "ONEDNN_VERBOSE": "1", "OMP_NUM_THREADS": "1"}
    try:
        done = subprocess.run(
            [sys.executable, __file__, "--onednn-child", ",".join(kinds)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
    except (OSError, subprocess.TimeoutExpired) as e:
        return {"error": str(e)}
    isa, current = None, None
    kernels: dict[str, dict[str, list[str]]] = {}
    for line in done.stdout.splitlines():
        if line.startswith("##path "):
            _, kind, path = line.split()
            current = (kind, path)
            kernels.setdefault(kind, {})[path] = []
        elif line.startswith("onednn_verbose") and ",isa:" in line:
            isa = line.split(",isa:", 1)[1].strip()
        elif current and line.startswith("onednn_verbose") and ",exec," in line and ",convolution," in line:
            impl = line.split(",convolution,", 1)[1].split(",", 1)[0]
            got = kernels[current[0]][current[1]]
            if impl not in got:
                got.append(impl)
    return {"isa": isa, "convolution_kernels": kernels, "child_rc": done.returncode}


class Ipc:
    """Publishes one latent and waits for its decision (or nothing, without a node)."""

    def __init__(self, svc: Any) -> None:
        self.svc = svc
        self.cand = candidates()
        self.seq = 0
        #: seq -> (encoder, views, threads, path) of every latent sent.
        self.owner: dict[int, tuple[str, int, int, str]] = {}

    def step(
        self,
        rt: dict[str, list[float]],
        key: tuple[str, int, int],
        path: str,
        mu: torch.Tensor,
        lv: torch.Tensor,
    ) -> None:
        """``measure_paths``' ``extra``: the IPC and node part of one cycle, appended to ``rt[path]``."""
        if self.svc is None:
            rt[path].append(0.0)
            return
        from obsim.msg import latent

        seq, views = self.seq, key[1]
        t0 = time.perf_counter()
        m = latent(seq, seq, mu[0].tolist(), lv[0].tolist(), self.cand, view_count=views)
        self.svc.send_latent(m)
        self.svc.wait_decision(seq, 30.0)
        rt[path].append(1e3 * (time.perf_counter() - t0))
        self.owner[seq] = (*key, path)
        self.seq += 1


def pct(xs: list[float], q: float) -> float | None:
    return round(float(np.percentile(xs, q)), 4) if xs else None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--node", type=Path, default=ROOT / "target" / "release" / "decision-node")
    p.add_argument("--no-node", action="store_true", help="leave IPC and the node out (cycle = pre + enc)")
    p.add_argument("--reps", type=int, default=30, help="interleaved rounds per configuration")
    p.add_argument("--encoders", default="resnet18,small_cnn")
    p.add_argument("--views", default="1,8")
    p.add_argument("--threads", default="1,2")
    p.add_argument("--onednn-child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.onednn_child is not None:
        return _onednn_child(args.onednn_child.split(","))

    kinds = [k for k in args.encoders.split(",") if k]
    view_counts = [int(v) for v in args.views.split(",")]
    thread_counts = [int(t) for t in args.threads.split(",")]
    cpu = cpu_info()
    compiler = preload_compiler()
    load_before = [round(x, 2) for x in os.getloadavg()]
    t_start = time.perf_counter()

    node = svc = None
    tmp = tempfile.TemporaryDirectory()
    log = Path(tmp.name) / "cycle.mcap"
    if not args.no_node:
        from obsim.msg import Services
        from obtrain.closed_loop import NodeProcess

        if not args.node.exists():
            print(
                f"cycle: no decision-node at {args.node} (cargo build --release -p decision-node, "
                "or --node BIN, or --no-node)",
                file=sys.stderr,
            )
            return 2
        prefix = f"bench-cycle-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        cfg = Path(tmp.name) / "node.toml"
        cfg.write_text("[node]\nflush_idle_ms = 100\n")
        node = NodeProcess(args.node, FIXTURE, cfg, prefix, log, 60.0)
        svc = Services(prefix)
        svc.wait_for_node(30.0)

    ipc = Ipc(svc)
    lines: list[dict[str, Any]] = []
    try:
        for kind in kinds:
            enc = build(kind)
            for threads in thread_counts:
                torch.set_num_threads(threads)
                for views in view_counts:
                    # One prepared encoder per path for the choice and the measurement (a compiled
                    # path compiles once per configuration; the thread count is baked in).
                    prep: dict[str, InferenceEncoder] = {}
                    choice = choose_paths(enc, [views], "auto", cpu=cpu, prepared=prep)
                    chosen = choice.by_views[views]
                    paths = [
                        q for q in allowed_paths(enc, bool(cpu["native_bf16"])) if q not in choice.unavailable
                    ]
                    rt: dict[str, list[float]] = {q: [] for q in paths}
                    step = functools.partial(ipc.step, rt, (kind, views, threads))
                    res = measure_paths(
                        enc, paths, views, reps=args.reps, budget_s=1e9, prepared=prep, extra=step
                    )
                    per_path: dict[str, Any] = {}
                    for q in paths:
                        cyc = [a + b for a, b in zip(res[q]["samples_ms"], rt[q], strict=True)]
                        per_path[q] = {
                            "n": len(cyc),
                            "preprocess_ms_p50": round(res[q]["preprocess_ms"], 4),
                            "encode_ms_p50": round(res[q]["encode_ms"], 4),
                            "ipc_and_node_ms_p50": round(statistics.median(rt[q]), 4) if ipc.svc else None,
                            "cycle_ms_p50": pct(cyc, 50),
                            "cycle_ms_p99": pct(cyc, 99),
                        }
                    fastest = min(paths, key=lambda q: (per_path[q]["cycle_ms_p50"], PATHS.index(q)))
                    line = {
                        "bench": "cycle",
                        "encoder": kind,
                        "views": views,
                        "threads": threads,
                        "chosen": chosen,
                        "chosen_cycle_ms_p50": per_path[chosen]["cycle_ms_p50"],
                        "chosen_cycle_ms_p99": per_path[chosen]["cycle_ms_p99"],
                        "fastest": fastest,
                        "chosen_over_fastest": round(
                            per_path[chosen]["cycle_ms_p50"] / per_path[fastest]["cycle_ms_p50"], 4
                        ),
                        "chosen_within_10pct": per_path[chosen]["cycle_ms_p50"]
                        <= 1.1 * per_path[fastest]["cycle_ms_p50"],
                        "chosen_over_fastest_encode": round(
                            res[chosen]["total_ms"] / min(res[q]["total_ms"] for q in paths), 4
                        ),
                        "selection_ms": {
                            k: round(v["total_ms"], 4) for k, v in choice.measured[views].items()
                        },
                        "selection_s": round(choice.seconds, 2),
                        "unavailable": choice.unavailable,
                        "paths": per_path,
                        "paper_cycle_ms": PAPER_CYCLE_MS,
                        "paper_encoder_ms": PAPER_ENCODER_MS,
                        "isa": cpu["torch_cpu_capability"],
                        "native_bf16": cpu["native_bf16"],
                        "load_avg": [round(x, 2) for x in os.getloadavg()],
                    }
                    lines.append(line)
    finally:
        if node is not None:
            rc, err = node.stop()
            if rc != 0:
                print(f"cycle: decision-node exited with {rc}: {err.strip()}", file=sys.stderr)

    node_ms: dict[tuple[str, int, int, str], list[float]] = {}
    if node is not None:
        from obtrain.closed_loop import node_recv_to_publish_ms

        for s, ms in node_recv_to_publish_ms(log).items():
            if s in ipc.owner:
                node_ms.setdefault(ipc.owner[s], []).append(ms)
    tmp.cleanup()
    for line in lines:
        for q, entry in line["paths"].items():
            xs = node_ms.get((line["encoder"], line["views"], line["threads"], q), [])
            entry["node_recv_to_publish_ms_p50"] = pct(xs, 50)
        print(json.dumps(line), flush=True)

    def find(kind: str, views: int, threads: int) -> dict[str, Any] | None:
        for line in lines:
            if (line["encoder"], line["views"], line["threads"]) == (kind, views, threads):
                return line
        return None

    acceptance: dict[str, Any] = {}
    for (kind, views), bound in BOUNDS.items():
        got = find(kind, views, 2)
        if got is not None:
            acceptance[f"{kind}_{views}view_2threads_cycle_ms_p50"] = got["chosen_cycle_ms_p50"]
            acceptance[f"{kind}_{views}view_2threads_bound_ms"] = bound
            acceptance[f"{kind}_{views}view_2threads_ok"] = got["chosen_cycle_ms_p50"] <= bound
    acceptance["chosen_within_10pct_all"] = all(line["chosen_within_10pct"] for line in lines)
    summary = {
        "bench": "cycle_summary",
        "cpu": cpu,
        "onednn": onednn_kernels(kinds),
        "compiler": compiler or "available",
        "node": None if args.no_node else str(args.node),
        "reps": args.reps,
        "acceptance": acceptance,
        "paper_cycle_ms": PAPER_CYCLE_MS,
        "paper_encoder_ms": PAPER_ENCODER_MS,
        "load_before": load_before,
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
