"""Burst delivery (issue 18): 1,000 latents published as fast as the Python
publisher can send them to a real decision node, read back by a client that
reads one decision at a time with a pause between reads.

No service overflows (docs/messages.md): a latent the node's full buffer
refuses is sent again, so the node decides every latent; a DecisionMsg that
the client's full buffer refuses is lost, and then the client (a gap in the
seqs it sent) and the node (``/ob/delivery`` records, the closing totals, the
stderr line) must count exactly the same decisions. With a client buffer that
holds the whole burst, every decision arrives."""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import pytest

from .conftest import NodeProc, read_mcap_streaming, start_node

obsim_msg = pytest.importorskip("obsim.msg")
pytest.importorskip("iceoryx2")
pytest.importorskip("mcap")

D = 64
BURST = 1000
SENTINEL = 10**6
# One message candidate keeps the debug node fast (K = 8 samples x 1 candidate).
CAND = [[0.0, 0.0, 0.05, 0.0, 3.14159, 0.0, 0.04]]


def _latent(seq: int) -> object:
    mu = [0.01 * ((seq * 7 + i) % 13 - 6) for i in range(D)]
    return obsim_msg.latent(seq, seq // 4, mu, [-2.0] * D, CAND)


def _burst(node: NodeProc, client_buffer: int) -> tuple[dict[str, object], list[int], str]:
    """Sends the burst, reads slowly, syncs on a sentinel; returns the client's
    delivery counters, the burst seqs it received, and the node's stderr."""
    svc = obsim_msg.Services(node.prefix, buffer=client_buffer)
    svc.wait_for_node()
    t0 = time.monotonic()
    for seq in range(BURST):
        svc.send_latent(_latent(seq))
    send_s = time.monotonic() - t0
    received: list[int] = []
    quiet_since = time.monotonic()
    while time.monotonic() - quiet_since < 1.0:
        got = svc.receive(limit=1)
        if got:
            received += [int(d.seq) for d in got]
            quiet_since = time.monotonic()
        time.sleep(0.001)  # the slow reader
    # Everything before the sentinel's decision has been decided and published.
    svc.send_latent(_latent(SENTINEL))
    assert svc.wait_decision(SENTINEL, timeout_s=60).seq == SENTINEL
    assert node.stop(signal.SIGTERM) == 0
    assert node.proc.stderr is not None
    stderr = node.proc.stderr.read()
    counters = svc.delivery()
    counters["send_s"] = send_s
    print(f"burst of {BURST}, client buffer {client_buffer}: {counters}")
    return counters, received, stderr


def _node_counts(log: Path) -> tuple[list[int], int, dict[str, object], list[int]]:
    msgs, error = read_mcap_streaming(log)
    assert error is None, error
    decided = [r["seq"] for t, r in msgs if t == "/ob/decision"]
    undelivered = [r for t, r in msgs if t == "/ob/delivery" and r["kind"] == "undelivered"]
    totals = [r for t, r in msgs if t == "/ob/delivery" and r["kind"] == "totals"]
    assert len(totals) == 1, totals
    assert all(r["answer_to"] == "latent" and r["undelivered"] == 1 for r in undelivered)
    return decided, sum(r["undelivered"] for r in undelivered), totals[0], [r["seq"] for r in undelivered]


def test_burst_to_a_slow_reader_counts_every_lost_decision_on_both_sides(
    node_bin: Path, tmp_path: Path
) -> None:
    node = start_node(node_bin, tmp_path)  # node.buffer = 256, the client's buffer too
    counters, received, stderr = _burst(node, client_buffer=obsim_msg.QOS_BUFFER)
    decided, node_lost, totals, lost_seqs = _node_counts(node.log)
    # The node decided and logged every latent (none was overwritten on the way in).
    assert decided == [*range(BURST), SENTINEL]
    assert totals["latents_received"] == BURST + 1 and totals["published"] == BURST + 1
    # The client got some decisions and lost the rest; both sides agree on how many, and which.
    missing = counters["decisions_missing"]
    assert len(received) + missing == BURST, (len(received), missing)
    assert missing == node_lost == totals["undelivered_total"]
    assert sorted(set(range(BURST)) - set(received)) == lost_seqs
    assert counters["missing_seqs"] == lost_seqs[:100]
    assert counters["awaiting"] == 0 and counters["stray_decisions"] == 0
    m = re.search(r"published (\d+) undelivered (\d+)", stderr)
    assert m is not None, stderr
    assert (int(m.group(1)), int(m.group(2))) == (BURST + 1, missing)
    # This burst does overflow a 256-decision buffer: the count is not vacuous.
    assert missing > 0


def test_burst_to_a_client_whose_buffer_holds_it_receives_every_decision(
    node_bin: Path, tmp_path: Path
) -> None:
    node = start_node(node_bin, tmp_path, buffer=2048)
    counters, received, _ = _burst(node, client_buffer=2048)
    decided, node_lost, totals, _ = _node_counts(node.log)
    assert decided == [*range(BURST), SENTINEL]
    assert received == list(range(BURST))
    assert counters["decisions_missing"] == 0 == node_lost == totals["undelivered_total"]
