"""Run-folder behaviour: seeds, resume, NaN stop, variants, torchrun data parallel."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from obtrain.cli import main as cli_main
from obtrain.config import load_fit_config
from obtrain.fit import CHECKPOINT, fit

# The repository root (py/train/tests/<file> -> three levels up).
REPO = Path(__file__).resolve().parents[3]

SYNTH = REPO / "configs" / "train" / "synthetic.toml"


def _metrics(run: Path) -> list[dict[str, float]]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


def test_resume_continues_exactly(small_synthetic: Path, tmp_path: Path) -> None:
    cfg2 = load_fit_config(SYNTH, ["train.epochs=3"])
    full = fit(small_synthetic, cfg2, tmp_path / "full", progress=False)
    fit(small_synthetic, load_fit_config(SYNTH, ["train.epochs=2"]), tmp_path / "part", progress=False)
    resumed = fit(small_synthetic, cfg2, tmp_path / "part", resume=True, progress=False)
    a, b = full.history[-1], resumed.history[-1]
    for key in ("train_loss", "val_D_succ", "val_within_auc", "val_R_nats"):
        assert a[key] == b[key], key
    sa = torch.load(tmp_path / "full" / CHECKPOINT, weights_only=False)["head_state"]
    sb = torch.load(tmp_path / "part" / CHECKPOINT, weights_only=False)["head_state"]
    for name in sa:
        torch.testing.assert_close(sa[name], sb[name], rtol=0, atol=0)
    assert [m["epoch"] for m in _metrics(tmp_path / "part")] == [1, 2, 3]


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(
    small_synthetic: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    base = ["fit", "--data", str(small_synthetic), "--config", str(SYNTH), "--out", str(run), "--no-progress"]
    assert cli_main([*base, "--set", "train.epochs=1"]) == 0
    before = (run / CHECKPOINT).read_bytes()
    # lr = 1e30 drives the weights to overflow within a step or two: the loss turns non-finite.
    code = cli_main([*base, "--resume", "--set", "train.epochs=3", "--set", "train.lr=1e30"])
    err = capsys.readouterr().err
    assert code == 3
    assert (
        "non-finite loss at epoch 2" in err
        and f"last good checkpoint kept: {run / CHECKPOINT} (epoch 1)" in err
    )
    assert (run / CHECKPOINT).read_bytes() == before
    assert len(_metrics(run)) == 1


@pytest.mark.parametrize(
    ("overrides", "check"),
    [
        (["train.deterministic=true"], "point"),
        (["train.constant_z=true"], "constant"),
        (["train.estimator='post'", "train.samples=1"], "post"),
        (["model.encoder='state_mlp'", "model.mlp_hidden=[32]"], "state"),
        (["train.exclude_objects=[0, 1]"], "loo"),
    ],
)
def test_variants_train(small_synthetic: Path, tmp_path: Path, overrides: list[str], check: str) -> None:
    cfg = load_fit_config(SYNTH, ["train.epochs=3", "train.warmup_epochs=1", *overrides])
    h = fit(small_synthetic, cfg, tmp_path / "run", progress=False).history
    last = h[-1]
    if check in ("point", "constant"):
        assert last["val_R_nats"] == 0.0 and last["train_R"] == 0.0
    else:
        assert last["val_R_nats"] > 0.0
    if check == "constant":
        assert last["val_mu_abs"] == 0.0
    if check == "loo":
        info = json.loads((tmp_path / "run" / "config.json").read_text())
        assert info["n_train_scenes"] == 192 and info["n_val_scenes"] == 64
    assert last["train_loss"] < h[0]["train_loss"]


def test_torchrun_two_processes_match_one(small_synthetic: Path, tmp_path: Path) -> None:
    # 2-process DistributedDataParallel (gloo) against 1 process on the same
    # global batches and eps draws: the per-epoch training loss and the
    # validation D_succ agree within 1e-4 relative (float summation order in
    # the all-reduce and in half-size matmuls is the only difference).
    sets = ["--set", "train.epochs=3", "--set", "train.warmup_epochs=1"]
    args = [
        "-m",
        "obtrain.cli",
        "fit",
        "--data",
        str(small_synthetic),
        "--config",
        str(SYNTH),
        "--threads",
        "1",
        "--no-progress",
        *sets,
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    one = tmp_path / "one"
    two = tmp_path / "two"
    subprocess.run([sys.executable, *args, "--out", str(one)], check=True, env=env, timeout=300)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc-per-node",
            "2",
            *args,
            "--out",
            str(two),
        ],
        check=True,
        env=env,
        timeout=300,
    )
    m1, m2 = _metrics(one), _metrics(two)
    assert len(m1) == len(m2) == 3
    for a, b in zip(m1, m2, strict=True):
        for key in ("train_loss", "train_D_succ", "val_D_succ"):
            assert b[key] == pytest.approx(a[key], rel=1e-4), key
    assert json.loads((two / "config.json").read_text())["world_size"] == 2
