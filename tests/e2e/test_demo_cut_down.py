"""The demo pipeline cut down (issue 14): every step `make demo` runs, on the tiny sim
config (13 scenes) with the tiny training config (2 epochs), and a 4-scene closed loop:
generate, fit, export, acquisition, sense-threshold (the node config copy with tau_u),
calibrate (selected-action, alpha 0.5: the 2-scene calibration fold, on the deployed view
sets), closed loop against a spawned node, inspect, replay, the closed loop again with
sensing off and the paired comparison. Checks the summary's keys (the always-act
counterfactual beside success when acting; every stage of the stage table, which is
printed), that the node config copy differs from configs/node.toml only in tau_u, that
replay is identical, and that the comparison's counts add up to the two summaries. No
outcome value is asserted: the model is too small for one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import ROOT

closed_loop = pytest.importorskip("obtrain.closed_loop")
pytest.importorskip("obtrain.sensing")

SCENES = 4
SUMMARY_KEYS = (
    "act_rate",
    "abstention_rate",
    "success_when_acting",
    "success_always_act",
    "always_act_scenes",
    "sense_count",
    "empirical_coverage",
    "final_alpha_t",
    "round_trip_ms_p50",
)


def _run(args: list[str], env: dict[str, str]) -> str:
    out = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, f"{args[:3]}: {out.stdout[-2000:]} {out.stderr[-2000:]}"
    return out.stdout


def test_cut_down_demo(node_bin: Path, tmp_path: Path) -> None:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    py = [sys.executable, "-m"]
    sim, corpus, run, bundle = (
        "configs/sim/tiny.toml",
        tmp_path / "corpus",
        tmp_path / "run",
        tmp_path / "bundle",
    )
    _run([*py, "obsim.cli", "generate", "--config", sim, "--out", str(corpus), "--quiet"], env)
    fit = ["--data", str(corpus), "--config", "configs/train/tiny.toml", "--out", str(run)]
    _run([*py, "obtrain.cli", "fit", *fit, "--threads", "1", "--no-progress"], env)
    _run([*py, "obtrain.cli", "export", "--run", str(run), "--out", str(bundle)], env)
    _run(
        [*py, "obtrain.cli", "acquisition", "--bundle", str(bundle), "--data", str(corpus), "--threads", "1"],
        env,
    )
    node_cfg = tmp_path / "node.toml"
    thr = ["--quantile", "0.5", "--node-config", "configs/node.toml", "--out", str(node_cfg)]
    got = json.loads(
        _run(
            [*py, "obtrain.cli", "sense-threshold", "--bundle", str(bundle), "--data", str(corpus), *thr], env
        )
    )
    assert got["tau_u"] > 0 and got["views"] == 1 and got["scenes"] >= 1
    # Recorded in the bundle too (decision.tau_u = "bundle" takes it), listed in the manifest.
    record = json.loads((bundle / "sensing.json").read_text())
    assert record["tau_u"] == got["tau_u"] and record["quantile"] == 0.5 and record["fold"] == "cal"
    assert "sensing.json" in json.loads((bundle / "manifest.json").read_text())["files"]
    base = (ROOT / "configs" / "node.toml").read_text().splitlines()
    copy = node_cfg.read_text().splitlines()
    changed = [(a, b) for a, b in zip(base, copy, strict=True) if a != b]
    assert len(changed) == 1 and changed[0][1] == f"tau_u = {got['tau_u']!r}"
    # calibrated on the view sets the node decides on (first view, plus alpha_omega's where
    # U > tau_u), as `make demo` does; the tiny config's calibration fold has 2 scenes: alpha 0.5
    # is the smallest level it allows
    cal = ["--protocol", "selected-action", "--alpha", "0.5", "--views", "policy"]
    _run([*py, "obtrain.cli", "calibrate", "--bundle", str(bundle), "--data", str(corpus), *cal], env)

    log, result = tmp_path / "decisions.mcap", tmp_path / "closed_loop.json"
    loop = ["--bundle", str(bundle), "--config", sim, "--scenes", str(SCENES), "--seed", "0"]
    node = ["--spawn-node", str(node_bin), "--node-config", str(node_cfg), "--node-log", str(log)]
    printed = _run([*py, "obtrain.cli", "closed-loop", *loop, *node, "--out", str(result), "--quiet"], env)
    summary = json.loads(result.read_text())["summary"]
    for key in SUMMARY_KEYS:
        assert key in summary, key
    # The stage table (issue 20, docs/sensing.md): every stage's p50/p99 in the JSON, measured for
    # each stage every scene passes (the node's own receive-to-publish from its log), and printed.
    assert "stages (ms)" in printed
    for stem, label in closed_loop.STAGES:
        assert f"{stem}_p50" in summary and f"{stem}_p99" in summary, stem
        assert label in printed, label
        if stem != "execute_ms":  # only acted scenes execute
            assert summary["stage_n"][stem] >= SCENES and summary[f"{stem}_p50"] > 0, stem
    assert sum(summary["encoder_paths"].values()) >= SCENES
    assert summary["scenes"] == SCENES and summary["always_act_scenes"] == SCENES
    assert 0.0 <= summary["success_always_act"] <= 1.0
    inspect = _run([str(node_bin), "inspect", str(log)], env)
    assert "complete" in inspect
    replay = _run([str(node_bin), "replay", str(log), "--bundle", str(bundle)], env)
    assert "replay identical" in replay, replay

    # Sensing off on the same scenes (the node config with sense_budget = 0, as `make demo` does)
    # and the paired comparison (docs/sensing.md, "Sensing on and off in the closed loop").
    off_cfg = tmp_path / "node-nosense.toml"
    text = node_cfg.read_text()
    assert text.count("sense_budget = 1") == 1
    off_cfg.write_text(text.replace("sense_budget = 1", "sense_budget = 0"))
    off_result, off_log = tmp_path / "closed_loop_nosense.json", tmp_path / "nosense.mcap"
    node_off = ["--spawn-node", str(node_bin), "--node-config", str(off_cfg), "--node-log", str(off_log)]
    _run([*py, "obtrain.cli", "closed-loop", *loop, *node_off, "--out", str(off_result), "--quiet"], env)
    cmp_out = tmp_path / "compare.json"
    printed = _run(
        [*py, "obsim.cli", "compare-sensing", str(result), str(off_result), "--out", str(cmp_out)], env
    )
    cmp = json.loads(cmp_out.read_text())
    on_s, off_s = summary, json.loads(off_result.read_text())["summary"]
    assert off_s["sense_count"] == 0 and cmp["scenes"] == SCENES
    assert cmp["sensing_on"]["scenes_sensed"] == on_s["scenes_sensed"]
    assert (
        cmp["sensing_on"]["act_rate"] == on_s["act_rate"]
        and cmp["sensing_off"]["act_rate"] == off_s["act_rate"]
    )
    diff = cmp["difference_on_minus_off"]["act_rate"]["value"]
    assert abs(diff - (on_s["act_rate"] - off_s["act_rate"])) < 1e-12
    ss = cmp["sensed_scenes"]
    parts = (
        ss["act_in_both"]
        + ss["abstain_in_both"]
        + ss["act_only_with_sensing"]
        + ss["act_only_without_sensing"]
    )
    assert parts == ss["n"] == on_s["scenes_sensed"]
    assert f"sensing on vs off: {SCENES} scenes" in printed
