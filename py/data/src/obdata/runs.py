"""A training run folder (``obtrain fit --out RUN``; docs/training.md): its file names, the keys of its
checkpoint, and the reader and writer of its per-epoch metrics. The checkpoint itself is a torch file
that :mod:`obtrain.fit` writes (``fit``) and reads (``read_checkpoint``); this module names it so that
every reader finds the same files without importing the trainer.

============================  ====================================================================
file                          content
============================  ====================================================================
``checkpoint.pt``             the last epoch whose every step had a finite loss (keys below)
``metrics.jsonl``             one JSON object per epoch (non-finite values spelled per
                              :mod:`obdata.jsonfloat`)
``config.json``               the run's provenance (config, git commit, dataset hash, threads, ...);
                              ``config.resume-<epoch>.json`` for a resumed run
``done.json``                 written by ``obtrain study`` when a fit finished (its command line)
============================  ====================================================================
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from obdata.jsonfloat import decode, dumps

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"
RUN_CONFIG = "config.json"
DONE = "done.json"
CHECKPOINT_KEYS = (
    "epoch",
    "fit_config",
    "config_hash",
    "view_shape",
    "encoder_state",
    "head_state",
    "head_config",
    "optimizer",
    "history",
    "dataset_manifest_hash",
)
"""What ``checkpoint.pt`` holds (a head-only checkpoint holds ``head_config``, ``head_state`` and
``config_hash``)."""


def checkpoint_path(run: Path) -> Path:
    """``run/checkpoint.pt`` for a run folder, ``run`` itself for a checkpoint file."""
    run = Path(run)
    return run / CHECKPOINT if run.is_dir() else run


def is_run(path: Path) -> bool:
    """A folder holding a checkpoint."""
    return (Path(path) / CHECKPOINT).is_file()


def append_metrics(run: Path, record: dict[str, Any]) -> None:
    """Appends one epoch's record to ``metrics.jsonl``."""
    with (Path(run) / METRICS).open("a") as f:
        f.write(dumps(record) + "\n")


def read_metrics(run: Path) -> list[dict[str, Any]]:
    """Every epoch's record of ``metrics.jsonl`` (empty when the file is absent)."""
    path = Path(run) / METRICS
    if not path.is_file():
        return []
    return [dict(decode(json.loads(ln))) for ln in path.read_text().splitlines() if ln.strip()]


__all__ = [
    "CHECKPOINT",
    "CHECKPOINT_KEYS",
    "DONE",
    "METRICS",
    "RUN_CONFIG",
    "append_metrics",
    "checkpoint_path",
    "is_run",
    "read_metrics",
]
