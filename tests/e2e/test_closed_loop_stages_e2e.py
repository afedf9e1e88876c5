"""The cut-down demo's closed loop (issue 20): ``obtrain closed-loop`` as ``make demo`` runs it
(``--spawn-node``, ``configs/node.toml``, ``--node-log``, ``--out``, ``--quiet``), with the
fixture bundle, the tiny sim config and 2 scenes, the encoder path chosen by ``auto`` at 1
torch thread. Checks the printed stage table, the stage keys of the summary JSON, the logged
path choice, and that the node's receive-to-publish times were read back from its MCAP log
for every latent. No time is asserted."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from .conftest import FIXTURE, ROOT

pytest.importorskip("obtrain.closed_loop")
pytest.importorskip("iceoryx2")
pytest.importorskip("mcap")

SCENES = 2
STAGE_KEYS = (
    "render_ms",
    "preprocess_ms",
    "encode_ms",
    "round_trip_ms",
    "node_recv_to_publish_ms",
    "execute_ms",
    "cycle_ms",
)


def test_cut_down_demo_prints_the_stage_table(node_bin: Path, tmp_path: Path) -> None:
    from obtrain.closed_loop import STAGES

    assert tuple(stem for stem, _ in STAGES) == STAGE_KEYS
    prefix = f"e2e-stages-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    log, out = tmp_path / "decisions.mcap", tmp_path / "closed_loop.json"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "obtrain.cli", "closed-loop", "--bundle", str(FIXTURE)]
    cmd += ["--config", "configs/sim/tiny.toml", "--scenes", str(SCENES), "--seed", "0", "--prefix", prefix]
    cmd += ["--spawn-node", str(node_bin), "--node-config", "configs/node.toml", "--node-log", str(log)]
    cmd += ["--out", str(out), "--quiet", "--torch-threads", "1", "--encoder-path", "auto"]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr

    # The printed summary: the rates, then the stage table with every stage's row.
    assert "act rate" in done.stdout and "stages (ms)" in done.stdout
    for _, label in STAGES:
        assert label in done.stdout, label
    printed = json.loads(done.stdout.strip().splitlines()[-1])

    # The path choice is logged once on stderr and kept in the result.
    logged = [json.loads(x) for x in done.stderr.splitlines() if x.startswith('{"encoder_inference"')]
    assert len(logged) == 1
    res = json.loads(out.read_text())
    choice = res["encoder_inference"]
    assert logged[0]["encoder_inference"] == choice
    assert choice["mode"] == "auto" and choice["threads"] == 1 and set(choice["paths"]) == {"1", "2"}
    assert "torch_cpu_capability" in choice["cpu"] and "native_bf16" in choice["cpu"]

    summary, scenes = res["summary"], res["scenes"]
    assert printed == summary
    latents = summary["latents"]
    for stem in STAGE_KEYS:
        assert f"{stem}_p50" in summary and f"{stem}_p99" in summary
    n = summary["stage_n"]
    assert n["preprocess_ms"] == n["encode_ms"] == n["round_trip_ms"] == n["cycle_ms"] == latents
    assert n["render_ms"] == latents  # one render per latent: the first set, then each sensed view
    assert n["execute_ms"] == summary["acted"]
    # The node's own receive to publish, one per latent, from its log.
    assert n["node_recv_to_publish_ms"] == latents and summary["node_recv_to_publish_ms_p50"] is not None
    for stem in ("render_ms", "preprocess_ms", "encode_ms", "round_trip_ms", "cycle_ms"):
        assert summary[f"{stem}_p50"] is not None
    assert summary["torch_threads"] == 1 and summary["encoder_path"] == choice["paths"]["1"]
    assert sum(summary["encoder_paths"].values()) == latents
    for s in scenes:
        assert len(s["node_ms"]) == len(s["latents"]) == len(s["cycle_ms"]) == len(s["encoder_path"])
        assert s["encoder_path"][0] == choice["paths"]["1"]
