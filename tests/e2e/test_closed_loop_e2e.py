"""End-to-end closed loop: ``obtrain closed-loop --spawn-node`` with the fixture
bundle (its seeded small-CNN encoder and head), real MuJoCo scenes, a real
decision-node process over iceoryx2 on a unique prefix, and its MCAP log read
back with the ``mcap`` package, replayed and inspected."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from .conftest import FIXTURE, ROOT, read_mcap_streaming

pytest.importorskip("obtrain.closed_loop")
pytest.importorskip("iceoryx2")
pytest.importorskip("mcap")

SCENES = 4


def test_closed_loop_four_scenes_against_a_real_node(node_bin: Path, tmp_path: Path) -> None:
    prefix = f"e2e-cl-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    cfg = tmp_path / "node.toml"
    cfg.write_text("[node]\nflush_idle_ms = 50\n\n[decision]\nk = 16\ntau_u = 0.05\nsense_budget = 1\n")
    log, out = tmp_path / "cl.mcap", tmp_path / "cl.json"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "obtrain.cli", "closed-loop", "--bundle", str(FIXTURE)]
    cmd += ["--scenes", str(SCENES), "--seed", "0", "--prefix", prefix, "--config", "configs/sim/tiny.toml"]
    cmd += ["--spawn-node", str(node_bin), "--node-config", str(cfg), "--node-log", str(log)]
    cmd += ["--out", str(out), "--timeout", "20", "--quiet"]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "act rate" in done.stdout and "empirical coverage" in done.stdout

    res = json.loads(out.read_text())
    summary, scenes = res["summary"], res["scenes"]
    assert summary["scenes"] == SCENES and [s["scene_id"] for s in scenes] == list(range(SCENES))
    # Every scene ended in a decision; sensing respected the budget of 1.
    for s in scenes:
        assert s["verdict"] in ("act", "abstain"), s
        assert 1 <= len(s["latents"]) <= 2 and s["verdicts"][-1] == s["verdict"]
        assert s["verdicts"][:-1] == ["sense"] * (len(s["latents"]) - 1)
        assert len(s["views"]) == len(s["latents"]) and s["views"][0] == 0
        assert s["n_cand"] == 4
    acted = [s for s in scenes if s["verdict"] == "act"]
    # The seeded scenes and the fixture give both verdicts.
    assert acted and any(s["verdict"] == "abstain" for s in scenes)
    for s in acted:
        assert s["executed"] and s["success"] in (True, False) and s["feedback_seq"] == s["latents"][-1]
        assert 0 <= s["action_index"] < s["n_cand"] and s["n_filtered"] >= 1
        assert s["slip_m"] >= 0.0 and s["margin"] is not None
    for s in scenes:
        if s["verdict"] != "act":
            assert not s["executed"] and s["feedback_seq"] is None
    # The always-act counterfactual: the head's argmax through the bindings with the node's K,
    # seed and stream is the candidate whose s the node reports when it abstains.
    always = [s for s in scenes if s["always_success"] is not None]
    assert len(always) == sum(s["verdict"] in ("act", "abstain") and s["n_cand"] > 0 for s in scenes)
    for s in always:
        assert 0 <= s["argmax_index"] < s["n_cand"]
        if s["verdict"] == "abstain":
            assert abs(s["argmax_s"] - s["s"]) < 1e-6, (s["argmax_s"], s["s"])
        if s["verdict"] == "act" and s["argmax_index"] == s["action_index"]:
            assert s["always_success"] == s["success"]
    assert summary["always_act_scenes"] == len(always)
    assert summary["success_always_act"] == sum(bool(s["always_success"]) for s in always) / len(always)
    assert summary["acted"] == len(acted) and summary["feedback_sent"] == len(acted)
    assert summary["act_rate"] == len(acted) / SCENES
    assert summary["abstention_rate"] == (SCENES - len(acted)) / SCENES

    # The node's log, read by an independent reader: one decision per latent
    # (same verdicts), one feedback and one ACI step per acted scene, whose
    # err_t is the complement of the coverage the sensor side computed.
    records, error = read_mcap_streaming(log)
    assert error is None
    by_seq = {r["seq"]: r for t, r in records if t == "/ob/decision"}
    sent = [(q, v) for s in scenes for q, v in zip(s["latents"], s["verdicts"], strict=True)]
    assert sorted(by_seq) == sorted(q for q, _ in sent) == list(range(summary["latents"]))
    assert all(by_seq[q]["verdict_name"] == v for q, v in sent)
    fb = [r for t, r in records if t == "/ob/feedback"]
    aci = {r["decision_seq"]: r for t, r in records if t == "/ob/aci"}
    assert sorted(r["decision_seq"] for r in fb) == sorted(aci) == sorted(s["feedback_seq"] for s in acted)
    for s in acted:
        a = aci[s["feedback_seq"]]
        assert a["success"] == int(s["success"]) and a["err"] is (not s["covered"])
    assert summary["empirical_coverage"] == sum(bool(s["covered"]) for s in acted) / len(acted)

    replay = subprocess.run(
        [str(node_bin), "replay", str(log), "--bundle", str(FIXTURE)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert replay.returncode == 0, replay.stdout + replay.stderr
    inspect = subprocess.run(
        [str(node_bin), "inspect", str(log), "--json"], capture_output=True, text=True, timeout=60
    )
    assert inspect.returncode == 0, inspect.stderr
    info = json.loads(inspect.stdout)
    assert info["complete"] is True and info["decisions"] == summary["latents"]
    assert info["verdicts"]["act"] == len(acted) and info["verdicts"]["sense"] == summary["sense_count"]
    assert info["feedback_applied"] == len(acted) and info["rejects"] == {}

    from obsim.demo_plots import plot

    pngs = plot(res, tmp_path / "plots")
    assert [p.name for p in pngs] == ["s_hist.png", "alpha_trace.png", "outcome_by_verdict.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
