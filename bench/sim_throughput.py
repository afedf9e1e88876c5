"""Throughput of the simulation tier on one core; prints ONE JSON line.

    python bench/sim_throughput.py [--config configs/sim/paper.toml] [--scenes 26]

Pins itself to one CPU (``sched_setaffinity``) and one llvmpipe thread
(``LP_NUM_THREADS=1``) before MuJoCo loads. Measures, on the procedural corpus:

* ``rollouts_per_s``: executable lift rollouts (the full 1,200-step protocol)
  per second, over a fixed set of centred grasps on every object;
* ``renders_per_s``: 96x96 renders per second (RGB and depth each count one);
* ``scene_rollouts_per_s``: end-to-end generation throughput, candidates per
  second of ``SceneGenerator.scene`` (settle, 8 views, proposal, executability,
  rollouts, analytic labels), renderer start-up excluded (warm-up scene per object);
* ``paper_hours_2_cores``: the paper configuration's 13,000 scenes x 8
  candidates at twice ``scene_rollouts_per_s`` (two worker processes).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["LP_NUM_THREADS"] = "1"
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

import numpy as np

from obsim.config import load_config, repository_root
from obsim.generate import SceneGenerator
from obsim.proposal import sample_rho


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(repository_root() / "configs" / "sim" / "paper.toml"))
    ap.add_argument("--scenes", type=int, default=26, help="timed scenes (default 26: two per object)")
    args = ap.parse_args()
    cfg = load_config(args.config)
    gen = SceneGenerator("procedural", cfg)
    n_obj = len(gen.specs)
    for k in range(n_obj):  # warm-up: compile every model and start its renderer
        gen.scene(0, 10_000 + k, k)

    # rollouts: four rho draws (the admissible set) on each settled object
    rollouts = 0
    t_roll = 0.0
    for k in range(n_obj):
        st = gen.settle(0, 20_000 + k, k)
        for a in sample_rho(st.rng, 4, st.admissible).actions:
            t0 = time.perf_counter()
            r = st.executor.rollout(st.qpos, a)
            t_roll += time.perf_counter() - t0
            rollouts += int(r.executable)

    # renders
    sm, _ = gen.model(0)
    sm.drop_and_settle(np.random.default_rng(0))
    reps = 25
    t0 = time.perf_counter()
    for _ in range(reps):
        sm.render_views()
    t_render = time.perf_counter() - t0
    renders = reps * 2 * cfg.camera.count

    # end to end
    t0 = time.perf_counter()
    for i in range(args.scenes):
        gen.scene(0, i, i)
    t_scene = time.perf_counter() - t0
    scene_rate = args.scenes * cfg.proposal.candidates / t_scene
    total = sum(cfg.dataset.folds.values()) * cfg.proposal.candidates
    print(
        json.dumps(
            {
                "bench": "sim_throughput",
                "rollouts_per_s": round(rollouts / t_roll, 2),
                "renders_per_s": round(renders / t_render, 1),
                "scene_rollouts_per_s": round(scene_rate, 2),
                "paper_hours_2_cores": round(total / (2 * scene_rate) / 3600, 3),
                "rollouts_timed": rollouts,
                "scenes_timed": args.scenes,
                "config": Path(args.config).name,
                "cpus": 1,
            }
        )
    )
    gen.close()


if __name__ == "__main__":
    sys.exit(main())
