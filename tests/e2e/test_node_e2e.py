"""End-to-end: a real decision-node process, Python publishers over iceoryx2
(the ctypes twins of obsim.msg), and the MCAP log read back with the
independent ``mcap`` Python package. Every wait is bounded; each test uses its
own service prefix."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import ROOT, NodeProc, read_mcap_streaming, start_node

obsim_msg = pytest.importorskip("obsim.msg")
pytest.importorskip("iceoryx2")
pytest.importorskip("mcap")

D = 64


def _latent(seq: int, scene: int, with_cand: bool = False) -> object:
    import numpy as np

    rng = np.random.default_rng(seq)
    mu = (0.5 * rng.standard_normal(D)).tolist()
    logvar = [-2.0] * D
    cand = []
    if with_cand:
        for j in range(6):
            t = j / 6
            cand.append(
                [0.05 * t - 0.025, 0.02 - 0.04 * t, 0.03 + 0.05 * t, 0.0, math.pi, 0.0, 0.03 + 0.04 * t]
            )
    return obsim_msg.latent(seq, scene, mu, logvar, cand)


def test_python_publisher_round_trip_and_mcap_read_back(node: NodeProc) -> None:
    from mcap.reader import make_reader

    svc = obsim_msg.Services(node.prefix)
    svc.wait_for_node()
    decisions = {}
    for seq in range(24):
        svc.send_latent(_latent(seq, seq // 2, with_cand=seq % 3 == 0))
        decisions[seq] = svc.wait_decision(seq)
    acted = [d for d in decisions.values() if d.verdict == obsim_msg.VERDICT_ACT]
    for d in acted:
        svc.send_feedback(obsim_msg.feedback(d.seq, d.scene_id, success=1, margin=0.01))
    bad = _latent(100, 99)
    bad.mu[7] = float("nan")
    svc.send_latent(bad)
    rej = svc.wait_decision(100)
    assert (rej.verdict, rej.reject_code) == (
        obsim_msg.VERDICT_REJECTED,
        obsim_msg.REJECT_CODES["non_finite_latent"],
    )
    # Feedback for an unknown decision: answered with verdict 3, code >= 100.
    svc.send_feedback(obsim_msg.feedback(123456, 1, success=1))
    fb_rej = svc.wait_decisions(1)[0]
    assert fb_rej.reject_code == obsim_msg.REJECT_CODES["feedback_unknown_decision"]
    # The node keeps serving after both rejects.
    svc.send_latent(_latent(101, 100))
    assert svc.wait_decision(101).verdict != obsim_msg.VERDICT_REJECTED

    assert node.stop(signal.SIGTERM) == 0
    with node.log.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "SIGTERM must finish the file with its summary"
        topics: dict[str, int] = {}
        records = []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert (
                channel.message_encoding == "json" and schema is not None and schema.encoding == "jsonschema"
            )
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            records.append((channel.topic, json.loads(message.data)))
    assert topics["/ob/config"] == 1
    assert topics["/ob/latent"] == 26 and topics["/ob/decision"] == 26
    assert topics["/ob/feedback"] == len(acted) + 1
    assert topics.get("/ob/aci", 0) == len(acted)
    assert topics["/ob/reject"] == 2
    # The logged payload is the published message, byte for byte.
    for topic, rec in records:
        if topic == "/ob/decision" and rec["seq"] in decisions:
            got = bytes(decisions[rec["seq"]])
            assert bytes.fromhex(rec["payload"]) == got
            assert len(rec["cand_s"]) == rec["n_cand"] and rec["rng"]["stream"] == rec["seq"]
    # Replay of the log is bit exact.
    out = subprocess.run(
        [
            str(node.proc.args[0]),
            "replay",
            str(node.log),
            "--bundle",
            str(ROOT / "tests/fixtures/bundle-tiny"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_kill_9_leaves_a_log_readable_up_to_64_messages_before_the_kill(
    node_bin: Path, tmp_path: Path
) -> None:
    node = start_node(node_bin, tmp_path, flush_every=64, flush_idle_ms=600_000)
    svc = obsim_msg.Services(node.prefix)
    svc.wait_for_node()
    n = 70
    for seq in range(n):
        svc.send_latent(_latent(seq, seq))
        svc.wait_decision(seq)
    node.stop(signal.SIGKILL)
    written = 1 + 2 * n  # config + (latent, decision) per message
    msgs, error = read_mcap_streaming(node.log)
    assert error is not None, "a killed writer leaves no footer"
    assert written - 64 <= len(msgs) <= written, (len(msgs), written)
    assert msgs[0][0] == "/ob/config"
    out = subprocess.run(
        [str(node_bin), "inspect", str(node.log), "--json"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["complete"] is False and summary["messages"] == len(msgs)


def test_sigterm_loses_nothing(node_bin: Path, tmp_path: Path) -> None:
    node = start_node(node_bin, tmp_path, flush_every=64, flush_idle_ms=600_000)
    svc = obsim_msg.Services(node.prefix)
    svc.wait_for_node()
    for seq in range(10):
        svc.send_latent(_latent(seq, seq))
    svc.wait_decisions(10)
    assert node.stop(signal.SIGTERM) == 0
    msgs, error = read_mcap_streaming(node.log)
    assert error is None
    # config, (latent, decision) per message, and the closing delivery totals
    assert len(msgs) == 1 + 2 * 10 + 1
    topic, totals = msgs[-1]
    assert topic == "/ob/delivery" and totals["kind"] == "totals"
    assert (totals["published"], totals["undelivered_total"], totals["latents_received"]) == (10, 0, 10)


PUBLISHER = """
import sys, time
sys.path[:0] = {paths!r}
from obsim import msg
svc = msg.Services({prefix!r})
svc.wait_for_node()
for seq in range({start}, {stop}):
    svc.send_latent(msg.latent(seq, seq, [0.1] * 64, [-2.0] * 64))
print("sent", flush=True)
time.sleep(float({linger}))
"""


def _publisher(prefix: str, start: int, stop: int, linger: float) -> subprocess.Popen[str]:
    code = PUBLISHER.format(paths=sys.path, prefix=prefix, start=start, stop=stop, linger=linger)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def test_a_restarted_publisher_is_picked_up(node: NodeProc) -> None:
    svc = obsim_msg.Services(node.prefix)  # only the decision subscriber is used
    first = _publisher(node.prefix, 0, 5, linger=60)
    assert first.stdout is not None and first.stdout.readline().strip() == "sent"
    got = svc.wait_decisions(5)
    first.kill()  # SIGKILL: its ports are left stale
    first.wait(timeout=10)
    second = _publisher(node.prefix, 5, 10, linger=0)
    assert second.stdout is not None and second.stdout.readline().strip() == "sent"
    assert second.wait(timeout=30) == 0
    got += svc.wait_decisions(5)
    assert sorted(d.seq for d in got) == list(range(10))
    assert node.proc.poll() is None, "the node kept running"


def test_two_prefixes_do_not_see_each_other(node_bin: Path, tmp_path: Path) -> None:
    a = start_node(node_bin, tmp_path)
    b = start_node(node_bin, tmp_path)
    try:
        sa, sb = obsim_msg.Services(a.prefix), obsim_msg.Services(b.prefix)
        sa.wait_for_node()
        sb.wait_for_node()
        sa.send_latent(_latent(1, 1))
        assert sa.wait_decision(1).seq == 1
        with pytest.raises(TimeoutError):
            sb.wait_decisions(1, timeout_s=0.5)
        sb.send_latent(_latent(2, 2))
        assert sb.wait_decision(2).seq == 2
        assert sa.receive() == []
    finally:
        assert a.stop() == 0 and b.stop() == 0
    seqs_a = [r["seq"] for t, r in read_mcap_streaming(a.log)[0] if t == "/ob/latent"]
    seqs_b = [r["seq"] for t, r in read_mcap_streaming(b.log)[0] if t == "/ob/latent"]
    assert (seqs_a, seqs_b) == ([1], [2])


def test_sense_response_and_probe_feedback_round_trip_and_replay(node_bin: Path, tmp_path: Path) -> None:
    """The sense path and a PROBE feedback through the real node (docs/sensing.md):
    the sense verdict names argmax alpha_omega (checked with the Rust
    regressor through the bindings), the SENSE_RESPONSE latent answers it, a
    PROBE feedback persists the Rust tta posterior that the scene's next
    decision uses, rejects 8 and 108 come back typed, and replay is exact."""
    import numpy as np

    import outcome_bottleneck as ob

    fixture = ROOT / "tests/fixtures/bundle-tiny"
    acq = ob.Acquisition.load(fixture)
    head = ob.Head.load(fixture)
    node = start_node(node_bin, tmp_path, decision={"tau_u": 0.0, "sense_budget": 1})
    svc = obsim_msg.Services(node.prefix)
    svc.wait_for_node()
    f32 = np.float32

    def sync() -> None:
        # Feedback is handled in order: the answer to a bad feedback means
        # everything sent before it was processed.
        svc.send_feedback(obsim_msg.feedback(10**9, 0, success=1))
        (d,) = svc.wait_decisions(1)
        assert d.reject_code == obsim_msg.REJECT_CODES["feedback_unknown_decision"]

    seq = 0
    acted = None
    sensed = []
    for scene in range(40):
        seq += 1
        first = _latent(seq, scene)
        svc.send_latent(first)
        d = svc.wait_decision(seq)
        assert d.verdict == obsim_msg.VERDICT_SENSE, "tau_u = 0: every first latent of a scene senses"
        mu = np.array(first.mu[:D], dtype=f32)
        logvar = np.array(first.logvar[:D], dtype=f32)
        assert d.viewpoint == acq.best_viewpoint(mu, logvar)
        sensed.append(d.viewpoint)
        seq += 1
        resp = _latent(seq, scene)
        resp.flags = obsim_msg.SENSE_RESPONSE
        resp.view_count = 2
        svc.send_latent(resp)
        d = svc.wait_decision(seq)
        assert d.verdict in (obsim_msg.VERDICT_ACT, obsim_msg.VERDICT_ABSTAIN), "budget spent: no sense"
        if d.verdict == obsim_msg.VERDICT_ACT:
            acted = (resp, d)
            break
    assert acted is not None, f"no act among {len(sensed)} scenes"
    resp, d = acted
    # The second answer to the same sense verdict is a typed reject (8).
    seq += 1
    again = _latent(seq, d.scene_id)
    again.flags = obsim_msg.SENSE_RESPONSE
    svc.send_latent(again)
    rej = svc.wait_decision(seq)
    assert rej.verdict == obsim_msg.VERDICT_REJECTED
    assert rej.reject_code == obsim_msg.REJECT_CODES["sense_unknown_scene"]
    # PROBE feedback: applied silently; an unknown decision gives 108.
    svc.send_feedback(obsim_msg.feedback(d.seq, d.scene_id, success=0, margin=0.01, flags=obsim_msg.PROBE))
    svc.send_feedback(obsim_msg.feedback(987654, d.scene_id, success=1, flags=obsim_msg.PROBE))
    (fb,) = svc.wait_decisions(1)
    assert (fb.seq, fb.reject_code) == (987654, obsim_msg.REJECT_CODES["probe_without_decision"])
    sync()
    seq += 1
    svc.send_latent(_latent(seq, d.scene_id))
    after = svc.wait_decision(seq)
    assert after.verdict != obsim_msg.VERDICT_REJECTED
    assert node.stop(signal.SIGTERM) == 0

    msgs, error = read_mcap_streaming(node.log)
    assert error is None
    assert msgs[0][1]["sensing"]["enabled"] is True
    probes = [r for t, r in msgs if t == "/ob/probe"]
    assert len(probes) == 1 and probes[0]["kind"] == "probe" and probes[0]["probes"] == [d.seq]
    want_mu, want_logvar, _ = head.assimilate_probe(
        np.array(resp.mu[:D], dtype=f32),
        np.array(resp.logvar[:D], dtype=f32),
        np.array(list(d.action), dtype=f32),
        False,
        0.01,
        0.0,
        seed=0,
        stream=d.seq,
    )
    assert np.array_equal(np.array(probes[0]["mu"], dtype=f32), want_mu)
    assert np.array_equal(np.array(probes[0]["logvar"], dtype=f32), want_logvar)
    decisions = {r["seq"]: r for t, r in msgs if t == "/ob/decision"}
    used = decisions[seq]["latent_used"]
    assert used["source"] == "persisted" and used["probes"] == 1
    assert np.array_equal(np.array(used["mu"], dtype=f32), want_mu)
    assert decisions[d.seq]["sense_response_to"] == d.seq - 1
    assert len(decisions[d.seq - 1]["alpha"]) == acq.n_viewpoints
    out = subprocess.run(
        [str(node_bin), "replay", str(node.log), "--bundle", str(fixture)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "replay identical" in out.stdout
