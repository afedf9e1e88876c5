"""The closed loop's encoder path and stage timings (issue 20; docs/sensing.md).

A scripted stand-in for the node answers sense (camera 5), then act: the sense path encodes on
every inference path, each latent within that path's documented tolerance of the eager fp32
encoder's; each scene records its stages; the summary carries the stage keys and prints the
stage table. No test asserts a time."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scripted_node import BUNDLE, ScriptedServices

from obsim.config import SimConfig
from obsim.msg import SENSE_RESPONSE, LatentMsg
from obtrain.closed_loop import STAGES, ClosedLoop, SceneRecord, summarise, summary_text
from obtrain.infer import COMPILED, PATHS, cpu_info, preload_compiler, tolerance

# torch's compiler must be imported before anything renders (obtrain.infer.compiler_status).
COMPILER = preload_compiler()


def _run(cfg: SimConfig, path: str) -> tuple[SceneRecord, ScriptedServices, ClosedLoop]:
    svc = ScriptedServices()
    loop = ClosedLoop(BUNDLE, cfg, "procedural", 0, svc, encoder_path=path)  # type: ignore[arg-type]
    try:
        rec = loop.scene(0)
    finally:
        loop.close()
    return rec, svc, loop


def _mu_logvar(m: LatentMsg) -> tuple[np.ndarray, np.ndarray]:
    d = m.latent_dim
    return np.array(m.mu[:d]), np.array(m.logvar[:d])


@pytest.fixture(scope="module")
def eager(tiny_config: SimConfig) -> tuple[SceneRecord, ScriptedServices, ClosedLoop]:
    return _run(tiny_config, "eager")


@pytest.mark.parametrize("path", [p for p in PATHS if p != "eager"])
def test_sense_path_on_every_encoder_path(
    tiny_config: SimConfig, eager: tuple[SceneRecord, ScriptedServices, ClosedLoop], path: str
) -> None:
    if path.startswith("bf16") and not cpu_info()["native_bf16"]:
        # On a CPU without native bf16 the path is refused at start, naming the reason.
        with pytest.raises(ValueError, match="no native bf16"):
            _run(tiny_config, path)
        return
    if path in COMPILED and COMPILER is not None:
        # Without a C++ compiler (or after a render) a compiled path is refused with that reason.
        with pytest.raises(RuntimeError, match=re.escape(COMPILER)):
            _run(tiny_config, path)
        return
    rec0, svc0, _ = eager
    rec, svc, _ = _run(tiny_config, path)
    assert rec.verdicts == rec0.verdicts == ["sense", "act"] and rec.views == [0, 5]
    assert rec.encoder_path == [path, path] and rec0.encoder_path == ["eager", "eager"]
    assert [m.flags for m in svc.latents] == [0, SENSE_RESPONSE]
    assert [m.view_count for m in svc.latents] == [1, 2]
    for fast, ref in zip(svc.latents, svc0.latents, strict=True):
        (mu, lv), (mu0, lv0) = _mu_logvar(fast), _mu_logvar(ref)
        assert np.max(np.abs(mu - mu0)) <= tolerance(path)
        assert np.max(np.abs(lv - lv0)) <= tolerance(path)
    # The sense response is re-encoded from the fused set on the fast path too.
    mu1, mu2 = _mu_logvar(svc.latents[0])[0], _mu_logvar(svc.latents[1])[0]
    assert np.max(np.abs(mu1 - mu2)) > 1e-4


def test_auto_path_in_the_closed_loop(tiny_config: SimConfig) -> None:
    rec, svc, loop = _run(tiny_config, "auto")
    choice = loop.sensor.choice.record()
    assert choice["mode"] == "auto" and set(choice["paths"]) == {"1", "2"}
    assert set(choice["measured_ms"]["1"]) == set(loop.sensor.choice.measured[1])
    assert rec.encoder_path == [choice["paths"]["1"], choice["paths"]["2"]]
    assert len(svc.latents) == 2


def test_scene_records_every_stage(eager: tuple[SceneRecord, ScriptedServices, ClosedLoop]) -> None:
    rec, _, _ = eager
    # Two renders (first set, sensed view), two latents, one rollout.
    assert len(rec.render_ms) == 2
    for xs in (rec.preprocess_ms, rec.encode_ms, rec.latency_ms, rec.cycle_ms):
        assert len(xs) == 2 and all(math.isfinite(x) and x >= 0 for x in xs)
    # The cycle of a latent holds its preprocess, encode and round trip (nested intervals).
    for c, p, e, rt in zip(rec.cycle_ms, rec.preprocess_ms, rec.encode_ms, rec.latency_ms, strict=True):
        assert c >= p + e + rt - 1e-6
    assert rec.executed and rec.execute_ms is not None and rec.execute_ms > 0
    assert rec.node_ms == []  # no node log here


def test_summary_has_the_stage_keys_and_table(
    eager: tuple[SceneRecord, ScriptedServices, ClosedLoop],
) -> None:
    rec, _, _ = eager
    s = summarise([rec], "selected-action")
    for stem, _ in STAGES:
        assert f"{stem}_p50" in s and f"{stem}_p99" in s
    assert s["stage_n"] == {
        "render_ms": 2,
        "preprocess_ms": 2,
        "encode_ms": 2,
        "round_trip_ms": 2,
        "node_recv_to_publish_ms": 0,
        "execute_ms": 1,
        "cycle_ms": 2,
    }
    assert s["node_recv_to_publish_ms_p50"] is None and s["encode_ms_p50"] is not None
    assert s["encoder_paths"] == {"eager": 2}
    text = summary_text(s)
    assert "stages (ms)" in text and "encoder path eager x2" in text
    for _, label in STAGES:
        assert label in text


def test_the_command_line_offers_every_encoder_path() -> None:
    # obtrain closed-loop --encoder-path offers auto plus exactly obtrain.infer.PATHS, in order.
    from obtrain.cli import build_parser

    argv = ["closed-loop", "--bundle", "b", "--scenes", "1", "--encoder-path", COMPILED[0]]
    args = build_parser().parse_args(argv)
    assert args.encoder_path == COMPILED[0]
    action = next(
        a
        for sub in build_parser()._subparsers._group_actions  # type: ignore[union-attr]
        for name, p in sub.choices.items()  # type: ignore[union-attr]
        if name == "closed-loop"
        for a in p._actions
        if a.dest == "encoder_path"
    )
    assert tuple(action.choices or ()) == ("auto", *PATHS)
