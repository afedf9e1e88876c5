"""A scripted stand-in for the decision node, shared by the closed-loop tests: it records what the
closed loop publishes and answers the first latent with sense (a viewpoint), the second with act
(candidate 0)."""

from __future__ import annotations

from obsim.config import repository_root
from obsim.msg import VERDICT_ACT, VERDICT_SENSE, DecisionMsg, FeedbackMsg, LatentMsg

BUNDLE = repository_root() / "tests" / "fixtures" / "bundle-tiny"


class ScriptedServices:
    """Records what the closed loop publishes; answers sense (``viewpoint``), then act (candidate 0)."""

    prefix = "scripted"

    def __init__(self, viewpoint: int = 5) -> None:
        self.viewpoint = viewpoint
        self.latents: list[LatentMsg] = []
        self.feedback: list[FeedbackMsg] = []

    def send_latent(self, msg: LatentMsg) -> None:
        self.latents.append(LatentMsg.from_buffer_copy(msg))

    def send_feedback(self, msg: FeedbackMsg) -> None:
        self.feedback.append(FeedbackMsg.from_buffer_copy(msg))

    def wait_decision(self, seq: int, timeout_s: float = 30.0) -> DecisionMsg:
        d = DecisionMsg()
        d.seq, d.scene_id = seq, self.latents[-1].scene_id
        first = len(self.latents) == 1
        d.verdict = VERDICT_SENSE if first else VERDICT_ACT
        d.viewpoint = self.viewpoint if first else -1
        d.action_index = -1 if first else 0
        d.s, d.q_hat = 0.5, 0.5
        return d
