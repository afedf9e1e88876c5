"""Fixtures of the cross-language end-to-end tests: the decision-node binary
(built with cargo if needed), a running node on a unique service prefix, and
MCAP reading with the independent ``mcap`` Python package."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "tests" / "fixtures" / "bundle-tiny"


def _target_dir() -> Path:
    if "CARGO_TARGET_DIR" in os.environ:
        return Path(os.environ["CARGO_TARGET_DIR"])
    out = subprocess.run(
        ["cargo", "metadata", "--format-version", "1", "--no-deps"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return Path(json.loads(out.stdout)["target_directory"])


@pytest.fixture(scope="session")
def node_bin() -> Path:
    """The decision-node binary (debug build, built here if missing or stale)."""
    subprocess.run(
        ["cargo", "build", "-q", "-p", "decision-node", "--bin", "decision-node"], cwd=ROOT, check=True
    )
    path = _target_dir() / "debug" / "decision-node"
    assert path.exists(), path
    return path


@dataclass
class NodeProc:
    proc: subprocess.Popen[str]
    prefix: str
    log: Path

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=timeout_s)


def start_node(
    node_bin: Path,
    tmp: Path,
    prefix: str | None = None,
    decision: dict[str, Any] | None = None,
    **node_keys: Any,
) -> NodeProc:
    """Starts ``decision-node run`` on a unique prefix; returns once it is ready.

    ``node_keys`` go to ``[node]``, ``decision`` overrides ``[decision]`` keys
    (default ``k = 8``, ``tau_u = 0.05``)."""
    prefix = prefix or f"e2e-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    log = tmp / f"{prefix}.mcap"
    keys = {"prefix": prefix, "log": str(log), **node_keys}
    node_section = "\n".join(f"{k} = {json.dumps(v)}" for k, v in keys.items())
    cfg = tmp / f"{prefix}.toml"
    decision_keys = {"k": 8, "tau_u": 0.05, **(decision or {})}
    decision_section = "\n".join(f"{k} = {json.dumps(v)}" for k, v in decision_keys.items())
    cfg.write_text(f"[node]\n{node_section}\n\n[decision]\n{decision_section}\n")
    proc = subprocess.Popen(
        [str(node_bin), "run", "--bundle", str(FIXTURE), "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 60.0)
    line = proc.stdout.readline() if ready else ""
    if "ready" not in line:
        proc.kill()
        _, err = proc.communicate(timeout=10)
        raise RuntimeError(f"decision-node did not become ready: {line!r} {err}")
    return NodeProc(proc, prefix, log)


@pytest.fixture
def node(node_bin: Path, tmp_path: Path) -> Iterator[NodeProc]:
    n = start_node(node_bin, tmp_path)
    yield n
    if n.proc.poll() is None:
        n.proc.kill()
        n.proc.wait(timeout=10)


def read_mcap_streaming(path: Path) -> tuple[list[tuple[str, dict[str, Any]]], str | None]:
    """Every (topic, record) a streaming reader reaches, and the error that ended it (None = clean end)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    out: list[tuple[str, dict[str, Any]]] = []
    error = None
    with path.open("rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append((channels[rec.channel_id], json.loads(rec.data)))
        except Exception as e:
            error = f"{type(e).__name__}: {e}"
    return out, error
