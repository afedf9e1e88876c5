"""The closed loop's sense path (docs/sensing.md; paper Algorithm 2, the sensing lines).

A scripted stand-in for the decision node's services answers the first latent
of a scene with a sense verdict naming ring camera 5 and the second with an
act; the test checks what the sensor side sends: the second latent encodes the
view set {0, 5} (re-encoded by the fixture encoder, so its latent differs from
the first), carries LatentMsg flags bit 1 SENSE_RESPONSE, the first carries 0,
and the feedback carries PROBE only when asked for.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scripted_node import BUNDLE, ScriptedServices

from obsim.config import SimConfig
from obsim.msg import (
    PROBE,
    SENSE_RESPONSE,
)
from obtrain.closed_loop import ClosedLoop


@pytest.mark.parametrize("probe_feedback", [False, True])
def test_sense_response_flag_on_the_re_encoded_latent(tiny_config: SimConfig, probe_feedback: bool) -> None:
    svc = ScriptedServices()
    loop = ClosedLoop(BUNDLE, tiny_config, "procedural", 0, svc, probe_feedback=probe_feedback)  # type: ignore[arg-type]
    try:
        rec = loop.scene(0)
    finally:
        loop.close()
    assert rec.verdicts == ["sense", "act"] and rec.views == [0, 5]
    first, second = svc.latents
    assert first.flags == 0 and first.view_count == 1
    assert second.flags == SENSE_RESPONSE == 2 and second.view_count == 2
    assert second.scene_id == first.scene_id and second.seq == first.seq + 1
    assert rec.latent_flags == [0, SENSE_RESPONSE]
    d = first.latent_dim
    mu1, mu2 = np.array(first.mu[:d]), np.array(second.mu[:d])
    assert np.max(np.abs(mu1 - mu2)) > 1e-4, "the sense response must be re-encoded from the fused view set"
    assert len(svc.feedback) == 1 and svc.feedback[0].decision_seq == second.seq
    assert svc.feedback[0].flags == (PROBE if probe_feedback else 0)


@pytest.mark.parametrize("viewpoint", [5, 0])
def test_closed_loop_encodes_view_sets_as_e6_does(tiny_config: SimConfig, viewpoint: int) -> None:
    # The sense response {0, 5} is the latent E6's look-ahead gives o_0 ∪ o_5 from the same
    # rendered views (obtrain.encoder.view_set_mask in both), and sensing a view already
    # seen (camera 0 again) leaves the latent as it was: a view set is a set.
    import torch

    from obtrain.sensing import encode_lookahead

    svc = ScriptedServices(viewpoint)
    loop = ClosedLoop(BUNDLE, tiny_config, "procedural", 0, svc)  # type: ignore[arg-type]
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    encode = loop.encode

    def spy(rgb: np.ndarray, depth: np.ndarray, cams: list[int]) -> tuple[list[float], list[float]]:
        seen.append((rgb.copy(), depth.copy()))
        return encode(rgb, depth, cams)

    loop.encode = spy  # type: ignore[method-assign]
    try:
        rec = loop.scene(0)
    finally:
        loop.close()
    assert rec.views == [0, viewpoint]
    first, second = svc.latents
    d = first.latent_dim
    mu1, mu2 = np.array(first.mu[:d]), np.array(second.mu[:d])
    lv2 = np.array(second.logvar[:d])
    rgb, depth = seen[1]
    x = torch.from_numpy(rgb).float().div(255.0).permute(0, 3, 1, 2)
    views = torch.cat([x, torch.from_numpy(depth.astype(np.float32))[:, None]], dim=1)[None]
    la = encode_lookahead(loop.encoder, views, first=0)
    np.testing.assert_allclose(mu2, la.mu[0, 1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(lv2, la.logvar[0, 1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(mu1, la.mu0[0], rtol=0, atol=1e-6)
    if viewpoint == 0:
        np.testing.assert_allclose(mu2, mu1, rtol=0, atol=1e-6)
        np.testing.assert_allclose(lv2, np.array(first.logvar[:d]), rtol=0, atol=1e-6)
    else:
        assert np.max(np.abs(mu2 - mu1)) > 1e-4


def test_flag_values_follow_the_contract() -> None:
    # docs/sensing.md: LatentMsg bit 1 SENSE_RESPONSE, FeedbackMsg bit 0 PROBE.
    assert (SENSE_RESPONSE, PROBE) == (1 << 1, 1 << 0)
    assert Path(BUNDLE / "encoder.json").is_file()
