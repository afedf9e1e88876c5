"""ctypes twins of the decision node's iceoryx2 messages (docs/messages.md).

Each class mirrors the field order of the Rust ``#[repr(C)]`` type in
``crates/decision-node/src/msg.rs`` and returns the same iceoryx2
``type_name``; ``py/sim/tests/test_msg.py`` checks sizes, offsets and names
against ``crates/decision-node/schemas/messages.layout.json``, which a Rust
test checks against the Rust types.

:class:`Services` opens the three services of a prefix (``ob/<prefix>/...``
plus their ``/event`` companions) with the same QoS as the node, so that
whichever process starts first creates them compatibly.

Delivery (docs/messages.md): no service overflows, so a full subscriber
buffer refuses a sample rather than overwriting its oldest one. A latent or
feedback that the node's full buffer refuses is sent again until it is taken
(bounded by ``send_timeout_s``, then :class:`DeliveryError`); a DecisionMsg
that this client's full buffer refused is lost, counted by the node
(``/ob/delivery``) and detected here as a gap in the seqs this client sent
(:meth:`Services.delivery`).
"""

from __future__ import annotations

import ctypes
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

MAX_LATENT_DIM = 64
MAX_CAND = 32
ACTION_DIM = 7

VERDICT_ACT = 0
VERDICT_ABSTAIN = 1
VERDICT_SENSE = 2
VERDICT_REJECTED = 3
VERDICT_NAMES = {0: "act", 1: "abstain", 2: "sense", 3: "rejected"}

#: LatentMsg ``flags`` (docs/sensing.md): the prior was re-encoded after a scene-perturbing probe.
PRIOR_REENCODED = 1 << 0
#: LatentMsg ``flags``: the view set extended by the viewpoint the node named in its sense verdict.
SENSE_RESPONSE = 1 << 1
#: FeedbackMsg ``flags``: the task continues; assimilate this outcome as a probe (Eq. tta).
PROBE = 1 << 0

#: Reject codes (codes from 100 answer feedback), as in msg.rs (checked against
#: the ``reject_codes`` of messages.layout.json by py/sim/tests/test_msg.py).
REJECT_CODES = {
    "latent_dim": 1,
    "n_cand": 2,
    "non_finite_latent": 3,
    "logvar_band": 4,
    "non_finite_candidate": 5,
    "candidate_out_of_space": 6,
    "internal": 7,
    "sense_unknown_scene": 8,
    "viewpoint_out_of_range": 9,
    "feedback_unknown_decision": 101,
    "feedback_bad_success": 102,
    "feedback_non_finite": 103,
    "feedback_negative_slip": 104,
    "feedback_scene_mismatch": 105,
    "feedback_not_acted": 106,
    "feedback_duplicate": 107,
    "probe_without_decision": 108,
}

#: QoS shared with crates/decision-node/src/ipc.rs (`Qos::with_buffer`).
QOS_BUFFER = 256
#: No service overflows: a full subscriber buffer refuses new samples (ipc.rs `Qos::safe_overflow`).
QOS_SAFE_OVERFLOW = False
QOS_MAX_PUBLISHERS = 8
QOS_MAX_SUBSCRIBERS = 8
QOS_MAX_NODES = 32
QOS_MAX_NOTIFIERS = 16
QOS_MAX_LISTENERS = 8


class LatentMsg(ctypes.Structure):
    """One encoded observation, sensor node -> decision node (1448 bytes)."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("scene_id", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("latent_dim", ctypes.c_uint32),
        ("n_cand", ctypes.c_uint32),
        ("view_count", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("mu", ctypes.c_float * MAX_LATENT_DIM),
        ("logvar", ctypes.c_float * MAX_LATENT_DIM),
        ("cand", (ctypes.c_float * ACTION_DIM) * MAX_CAND),
    ]

    @staticmethod
    def type_name() -> str:
        return "ob.LatentMsg.v1"


class DecisionMsg(ctypes.Structure):
    """The node's answer to a latent (or to rejected feedback), 96 bytes."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("scene_id", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("verdict", ctypes.c_uint32),
        ("reject_code", ctypes.c_uint32),
        ("action_index", ctypes.c_int32),
        ("viewpoint", ctypes.c_int32),
        ("n_filtered", ctypes.c_uint32),
        ("n_cand", ctypes.c_uint32),
        ("action", ctypes.c_float * ACTION_DIM),
        ("s", ctypes.c_float),
        ("v", ctypes.c_float),
        ("u", ctypes.c_float),
        ("q_hat", ctypes.c_float),
        ("alpha_t", ctypes.c_float),
    ]

    @staticmethod
    def type_name() -> str:
        return "ob.DecisionMsg.v1"


class FeedbackMsg(ctypes.Structure):
    """The outcome of an executed grasp, sensor node -> decision node (40 bytes)."""

    _fields_ = [
        ("decision_seq", ctypes.c_uint64),
        ("scene_id", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("success", ctypes.c_uint8),
        ("pad", ctypes.c_uint8 * 3),
        ("margin", ctypes.c_float),
        ("slip", ctypes.c_float),
        ("flags", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "ob.FeedbackMsg.v1"


def latent(
    seq: int,
    scene_id: int,
    mu: Sequence[float],
    logvar: Sequence[float],
    cand: Sequence[Sequence[float]] = (),
    view_count: int = 1,
    flags: int = 0,
    stamp_ns: int | None = None,
) -> LatentMsg:
    """A LatentMsg from Python sequences (``latent_dim = len(mu)``)."""
    m = LatentMsg()
    m.seq, m.scene_id = seq, scene_id
    m.stamp_ns = time.monotonic_ns() if stamp_ns is None else stamp_ns
    m.latent_dim, m.n_cand, m.view_count, m.flags = len(mu), len(cand), view_count, flags
    for i, (a, b) in enumerate(zip(mu, logvar, strict=True)):
        m.mu[i], m.logvar[i] = a, b
    for j, row in enumerate(cand):
        for c, x in enumerate(row):
            m.cand[j][c] = x
    return m


def feedback(
    decision_seq: int, scene_id: int, success: int, margin: float = 0.0, slip: float = 0.0, flags: int = 0
) -> FeedbackMsg:
    """A FeedbackMsg stamped now (``flags``: :data:`PROBE` or 0)."""
    f = FeedbackMsg()
    f.decision_seq, f.scene_id, f.stamp_ns = decision_seq, scene_id, time.monotonic_ns()
    f.success, f.margin, f.slip, f.flags = success, margin, slip, flags
    return f


class DeliveryError(TimeoutError):
    """A latent or feedback the node's full subscriber buffer kept refusing (no node, or a stuck one)."""


def _open(iox2: Any, node: Any, name: str, payload: type, buffer: int = QOS_BUFFER) -> tuple[Any, Any]:
    svc = (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(payload)
        .subscriber_max_buffer_size(buffer)
        .enable_safe_overflow(QOS_SAFE_OVERFLOW)
        .history_size(0)
        .max_publishers(QOS_MAX_PUBLISHERS)
        .max_subscribers(QOS_MAX_SUBSCRIBERS)
        .max_nodes(QOS_MAX_NODES)
        .open_or_create()
    )
    ev = (
        node.service_builder(iox2.ServiceName.new(name + "/event"))
        .event()
        .max_notifiers(QOS_MAX_NOTIFIERS)
        .max_listeners(QOS_MAX_LISTENERS)
        .max_nodes(QOS_MAX_NODES)
        .open_or_create()
    )
    return svc, ev


@dataclass
class Services:
    """The sensor-node side of one prefix: publish latents and feedback, receive decisions.

    ``buffer`` sizes this client's decision subscriber: it must hold every
    decision the client can have outstanding (the closed loop has one latent
    and one feedback answer in flight; a client that pipelines N latents
    without reading needs N), otherwise the node's publisher finds it full and
    the decision is lost, counted on both sides (:meth:`delivery`).
    ``send_timeout_s`` bounds how long a refused latent or feedback is retried.
    """

    prefix: str = "default"
    buffer: int = QOS_BUFFER
    send_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        import iceoryx2 as iox2

        iox2.set_log_level(iox2.LogLevel.Error)
        self._iox2 = iox2
        self.node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
        base = f"ob/{self.prefix}"
        self.latent_svc, latent_ev = _open(iox2, self.node, base + "/latent", LatentMsg)
        self.feedback_svc, feedback_ev = _open(iox2, self.node, base + "/feedback", FeedbackMsg)
        self.decision_svc, decision_ev = _open(iox2, self.node, base + "/decision", DecisionMsg, self.buffer)
        discard = iox2.BackpressureStrategy.DiscardData
        self.latent_pub = self.latent_svc.publisher_builder().backpressure_strategy(discard).create()
        self.latent_notifier = latent_ev.notifier_builder().create()
        self.feedback_pub = self.feedback_svc.publisher_builder().backpressure_strategy(discard).create()
        self.feedback_notifier = feedback_ev.notifier_builder().create()
        self.decision_sub = self.decision_svc.subscriber_builder().buffer_size(self.buffer).create()
        self.decision_listener = decision_ev.listener_builder().create()
        # Delivery counters (see delivery()); _pending: latent seqs sent, not yet answered, in order.
        self._pending: deque[int] = deque()
        self._pending_count: dict[int, int] = {}
        self.latents_sent = 0
        self.feedback_sent = 0
        self.send_retries = 0
        self.decisions_received = 0
        self.decisions_missing = 0
        self.missing_seqs: list[int] = []
        self.feedback_answers = 0
        self.stray_decisions = 0
        self._inbox: deque[DecisionMsg] = deque()

    def wait_for_node(self, timeout_s: float = 30.0) -> None:
        """Blocks until the node subscribes to the latent service (bounded)."""
        deadline = time.monotonic() + timeout_s
        while self.latent_svc.dynamic_config.number_of_subscribers == 0:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no decision node subscribed to ob/{self.prefix}/latent in {timeout_s} s")
            time.sleep(0.005)

    def _send(self, publisher: Any, notifier: Any, msg: Any, what: str) -> None:
        """Sends until a subscriber (the node) took the sample, bounded by ``send_timeout_s``."""
        deadline = time.monotonic() + self.send_timeout_s
        while int(publisher.send_copy(msg) or 0) < 1:
            self.send_retries += 1
            if time.monotonic() > deadline:
                raise DeliveryError(
                    f"{what} on ob/{self.prefix}: no subscriber took it within {self.send_timeout_s} s "
                    "(no decision node, or its buffer stayed full)"
                )
            time.sleep(0.0002)
        notifier.notify()

    def send_latent(self, msg: LatentMsg) -> None:
        """Publishes a latent (retried while the node's buffer is full); its seq is then awaited."""
        self._send(self.latent_pub, self.latent_notifier, msg, f"latent seq {msg.seq}")
        self.latents_sent += 1
        self._pending.append(int(msg.seq))
        self._pending_count[int(msg.seq)] = self._pending_count.get(int(msg.seq), 0) + 1

    def send_feedback(self, msg: FeedbackMsg) -> None:
        """Publishes a feedback (retried while the node's buffer is full)."""
        self._send(self.feedback_pub, self.feedback_notifier, msg, f"feedback for seq {msg.decision_seq}")
        self.feedback_sent += 1

    def _count(self, d: DecisionMsg) -> None:
        """Gap detection: the node answers latents in the order it took them, so
        a decision for seq s means every latent sent before s without an answer
        yet lost its decision (a full buffer here refused it)."""
        self.decisions_received += 1
        seq = int(d.seq)
        if d.verdict == VERDICT_REJECTED and d.reject_code >= 100:
            self.feedback_answers += 1
        elif self._pending_count.get(seq, 0) > 0:
            while self._pending:
                s = self._pending.popleft()
                self._pending_count[s] -= 1
                if self._pending_count[s] == 0:
                    del self._pending_count[s]
                if s == seq:
                    break
                self.decisions_missing += 1
                self.missing_seqs.append(s)
        else:
            self.stray_decisions += 1

    def delivery(self) -> dict[str, Any]:
        """This client's delivery counters: ``decisions_missing`` is the number of
        latents whose decision did not arrive although a later one did (the
        node's ``/ob/delivery`` count of the same run, for one client);
        ``awaiting`` latents have no answer yet."""
        return {
            "latents_sent": self.latents_sent,
            "feedback_sent": self.feedback_sent,
            "send_retries": self.send_retries,
            "decisions_received": self.decisions_received,
            "decisions_missing": self.decisions_missing,
            "missing_seqs": list(self.missing_seqs[:100]),
            "awaiting": len(self._pending),
            "feedback_answers": self.feedback_answers,
            "stray_decisions": self.stray_decisions,
        }

    def receive(self, limit: int | None = None) -> list[DecisionMsg]:
        """Every decision waiting now, or at most ``limit`` (copies), counted by :meth:`delivery`."""
        out: list[DecisionMsg] = list(self._inbox)
        self._inbox.clear()
        while limit is None or len(out) < limit:
            sample = self.decision_sub.receive()
            if sample is None:
                return out
            d = DecisionMsg.from_buffer_copy(sample.payload().contents)
            self._count(d)
            out.append(d)
        return out

    def wait_decisions(self, count: int, timeout_s: float = 30.0) -> list[DecisionMsg]:
        """Blocks (on the decision event, bounded) until ``count`` decisions arrived."""
        got: list[DecisionMsg] = []
        deadline = time.monotonic() + timeout_s
        while len(got) < count:
            got.extend(self.receive())
            if len(got) >= count:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{len(got)} of {count} decisions arrived in {timeout_s} s")
            self.decision_listener.timed_wait(self._iox2.Duration.from_millis(int(min(left, 0.2) * 1000) + 1))
        return got

    def wait_decision(self, seq: int, timeout_s: float = 30.0) -> DecisionMsg:
        """The decision for latent ``seq`` (skipping answers to feedback, reject codes >= 100,
        and other seqs, which :meth:`delivery` counts); decisions that arrived after it
        are kept for the next call."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.wait_decisions(1, max(deadline - time.monotonic(), 0.001))
            for i, d in enumerate(got):
                if d.seq == seq and not (d.verdict == VERDICT_REJECTED and d.reject_code >= 100):
                    self._inbox.extend(got[i + 1 :])
                    return d
