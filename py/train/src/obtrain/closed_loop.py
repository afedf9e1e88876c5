"""``obtrain closed-loop``: the sensor node of Algorithm 2 against a running decision node.

For each of N fresh MuJoCo scenes (the scene prior, drop and settle, camera
ring and proposal of ``obsim generate``; scene ``i`` is seeded by numpy
``SeedSequence([seed, 4, i])``, a stream no dataset fold uses, and its object
is drawn uniformly from the corpus):

1. render the first ``views`` ring cameras and encode the view set with the
   bundle's encoder (fusion is inside the encoder);
2. publish a LatentMsg carrying the scene's candidate grasps, drawn from the
   proposal nu (or ``n_cand = 0`` with ``--node-candidates``: the node then
   samples from its rho);
3. wait (bounded) for the DecisionMsg;
4. **sense**: render the named viewpoint, add it to the view set, re-encode the
   fused set and publish a new latent for the same scene (next ``seq``) with
   LatentMsg ``flags`` bit 1 ``SENSE_RESPONSE`` (docs/sensing.md); the node's
   per-scene budget ends this, and a node that keeps sensing past the camera
   count is an error;
5. **act**: execute the chosen grasp with the simulation tier's rollout
   (:class:`obsim.rollout.GraspExecutor`) and send FeedbackMsg (success, slip,
   and the analytic tier's wrench margin of the executed grasp); with
   ``--probe-feedback`` the FeedbackMsg carries ``flags`` bit 0 ``PROBE`` (the
   node assimilates the outcome by Eq. tta and persists the scene's latent);
6. **abstain** / rejected: nothing is executed.

Empirical coverage is computed on the acted scenes from the decision's own
``s`` and ``q_hat`` and the protocol of the bundle's ``calibration.json``:
for the pairwise protocols the prediction set ``C = {y : score(y) <= q_hat}``
with ``score(1) = 1 - s`` and ``score(0) = s`` must hold the label, for
selected-action the executed grasp must succeed (:func:`covered`); it is the
same executed-actions-only quantity as ``decision-node inspect``'s.

``--spawn-node BIN`` starts ``BIN run --bundle ... --config ... --prefix ...
--log ...`` itself, waits for its ready line and its services, and stops it
with SIGTERM at the end (the log is then complete).
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from obdata import jsonfloat
from obdata.jsonfloat import clean
from obsim.config import SimConfig
from obsim.msg import (
    MAX_CAND,
    MAX_LATENT_DIM,
    PROBE,
    QOS_BUFFER,
    SENSE_RESPONSE,
    VERDICT_ABSTAIN,
    VERDICT_ACT,
    VERDICT_NAMES,
    VERDICT_SENSE,
    DecisionMsg,
    Services,
    feedback,
    latent,
)

#: The SeedSequence entry that separates closed-loop scenes from the dataset folds (0..3).
CLOSED_LOOP_STREAM = 4


class ClosedLoopError(RuntimeError):
    """A closed-loop run that cannot go on (no node, a timeout, a bundle that does not fit)."""


@dataclass
class SceneRecord:
    """What happened in one scene."""

    scene_id: int
    object_id: int
    object_name: str
    n_cand: int
    latents: list[int] = field(default_factory=list)
    """The seq of every latent sent for the scene, in order."""
    latent_flags: list[int] = field(default_factory=list)
    """The LatentMsg ``flags`` of each of those latents (``SENSE_RESPONSE`` after a sense verdict)."""
    views: list[int] = field(default_factory=list)
    """The ring cameras of the final view set."""
    verdicts: list[str] = field(default_factory=list)
    """The verdict of each latent's decision."""
    verdict: str = ""
    """The final verdict (act, abstain or rejected)."""
    s: float = math.nan
    v: float = math.nan
    u: float = math.nan
    q_hat: float = math.nan
    alpha_t: float = math.nan
    n_filtered: int = 0
    action_index: int = -1
    reject_code: int = 0
    executed: bool = False
    executable: bool = False
    success: bool | None = None
    slip_m: float | None = None
    margin: float | None = None
    covered: bool | None = None
    feedback_seq: int | None = None
    latency_ms: list[float] = field(default_factory=list)
    """Per latent: publish to decision received (the round trip through the node), ms."""
    render_ms: list[float] = field(default_factory=list)
    """Per render call (the first view set, then each sensed view): the simulator's, ms."""
    preprocess_ms: list[float] = field(default_factory=list)
    """Per latent: u8/metres views to the encoder's input tensor, ms."""
    encode_ms: list[float] = field(default_factory=list)
    """Per latent: the encoder forward to (mu, logvar) as floats, ms."""
    encoder_path: list[str] = field(default_factory=list)
    """Per latent: the inference path that encoded it (``obtrain.infer``)."""
    cycle_ms: list[float] = field(default_factory=list)
    """Per latent: preprocess start to decision received (preprocess + encode + message + round trip)."""
    node_ms: list[float] = field(default_factory=list)
    """Per latent: the node's own receive to publish, from its MCAP log (empty without the log)."""
    execute_ms: float | None = None
    """The grasp rollout in the simulator, ms (acted scenes)."""
    argmax_index: int = -1
    """The head's argmax of s over all candidates for the final latent (-1 without candidates)."""
    argmax_s: float | None = None
    """Its s, through the bindings with the node's K, seed and stream: on abstain the node reports
    the same candidate's s in its DecisionMsg."""
    always_success: bool | None = None
    """Counterfactual: the lift had the argmax been executed whatever the verdict (the same scene;
    no feedback is sent for it). ``success`` when the node acted on that candidate."""


def covered(success: bool, s: float, q_hat: float, protocol: str = "one-per-scene") -> bool:
    """Whether an executed action's outcome is covered, as the node's ``err_t`` counts it.

    Pairwise protocols (one-per-scene, all-pairs): the label lies in the
    prediction set ``{y : score(y) <= q_hat}`` of s. Selected-action: every
    accepted candidate should succeed, so covered means success.
    """
    if protocol == "selected-action":
        return success
    score = 1.0 - s if success else s
    return score <= q_hat


class NodeProcess:
    """A ``decision-node run`` child process (``--spawn-node``)."""

    def __init__(
        self, binary: Path, bundle: Path, config: Path, prefix: str, log: Path, timeout_s: float
    ) -> None:
        log.parent.mkdir(parents=True, exist_ok=True)
        cmd = [str(binary), "run", "--bundle", str(bundle), "--config", str(config)]
        cmd += ["--prefix", prefix, "--log", str(log)]
        try:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        except OSError as e:
            raise ClosedLoopError(f"--spawn-node {binary}: cannot start it ({e})") from None
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        if "ready" not in line:
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10)
            raise ClosedLoopError(
                f"decision-node did not print its ready line within {timeout_s} s: "
                f"{line.strip()!r} {err.strip()}"
            )
        self.ready_line = line.strip()

    def stop(self, timeout_s: float = 30.0) -> tuple[int, str]:
        """SIGTERM, wait; returns the exit status and the node's stderr."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10)
            raise ClosedLoopError(f"decision-node did not stop within {timeout_s} s of SIGTERM") from None
        return int(self.proc.returncode), err


class ClosedLoop:
    """Scenes, encoder and the services of one prefix."""

    def __init__(
        self,
        bundle: Path,
        cfg: SimConfig,
        corpus: str,
        seed: int,
        services: Services,
        views: int = 1,
        node_candidates: bool = False,
        timeout_s: float = 30.0,
        probe_feedback: bool = False,
        encoder_path: str = "eager",
        node_sampling: tuple[int, int] = (32, 0),
    ) -> None:
        """``encoder_path``: ``eager`` (the module as loaded), another path of
        ``obtrain.infer.PATHS``, or ``auto`` (measured at start for the first view set and the set
        after one sensed view, at the current torch thread count; ``obtrain closed-loop``'s
        default)."""
        import torch

        from obtrain.infer import SensorEncoder, preload_compiler

        if encoder_path == "auto" or encoder_path.endswith("-compiled"):
            preload_compiler()  # before anything renders (obtrain.infer.compiler_status)
        from obsim.generate import SceneGenerator
        from obtrain.encoder import load_encoder

        self.cfg = cfg
        self.seed = seed
        self.svc = services
        self.node_candidates = node_candidates
        self.timeout_s = timeout_s
        self.probe_feedback = probe_feedback
        self.encoder = load_encoder(bundle)
        shape = (4, cfg.camera.height, cfg.camera.width)
        if tuple(self.encoder.input_shape) != shape:
            raise ClosedLoopError(
                f"{bundle}/encoder.json: view_shape {list(self.encoder.input_shape)} does not match the "
                f"sim config's camera {list(shape)}"
            )
        if self.encoder.latent_dim > MAX_LATENT_DIM:
            raise ClosedLoopError(f"{bundle}: latent_dim {self.encoder.latent_dim} > {MAX_LATENT_DIM}")
        if not 1 <= views <= cfg.camera.count:
            raise ClosedLoopError(f"--views must be in 1..={cfg.camera.count}, got {views}")
        self.views = views
        counts = [views] + ([views + 1] if views < cfg.camera.count else [])
        self.sensor = SensorEncoder.create(self.encoder, counts, encoder_path)
        #: Stage times (ms) and path of the last :meth:`encode`.
        self.last_preprocess_ms = math.nan
        self.last_encode_ms = math.nan
        self.last_path = ""
        cal = bundle / "calibration.json"
        self.protocol = (
            str(json.loads(cal.read_text()).get("protocol", "one-per-scene")) if cal.exists() else ""
        )
        self.gen = SceneGenerator(corpus, cfg)
        self._torch = torch
        self.seq = 0
        from outcome_bottleneck import Head

        #: The bundle's head through the bindings, for the always-act counterfactual: the node's
        #: K and seed, the decision's seq as the sample stream (the node's s, docs/decision-node.md).
        self.head = Head.load(bundle)
        self.node_k, self.node_seed = node_sampling

    def close(self) -> None:
        self.gen.close()

    def encode(
        self, rgb: npt.NDArray[np.uint8], depth: npt.NDArray[np.float32], cams: list[int]
    ) -> tuple[list[float], list[float]]:
        """(mu, logvar) of q(z | view set): rgb (V, H, W, 3) u8, depth (V, H, W) metres, rendered
        from the ring cameras ``cams``; a camera listed twice is fused once
        (``obtrain.encoder.view_set_mask``, the same rule as E6's look-ahead). The sensor's
        inference path (``self.sensor``, ``obtrain.infer``) preprocesses and encodes; the stage
        times land in ``last_preprocess_ms`` / ``last_encode_ms``."""
        from obtrain.encoder import view_set_mask

        mu, logvar = self.sensor.encode(rgb, depth, view_set_mask([cams]))
        self.last_preprocess_ms = self.sensor.last_preprocess_ms
        self.last_encode_ms = self.sensor.last_encode_ms
        self.last_path = self.sensor.last_path
        return mu, logvar

    def _decide(
        self,
        rec: SceneRecord,
        mu: list[float],
        logvar: list[float],
        cand: list[list[float]],
        flags: int = 0,
    ) -> DecisionMsg:
        seq = self.seq
        self.seq += 1
        msg = latent(seq, rec.scene_id, mu, logvar, cand, view_count=len(rec.views), flags=flags)
        t0 = time.perf_counter()
        self.svc.send_latent(msg)
        try:
            d = self.svc.wait_decision(seq, self.timeout_s)
        except TimeoutError:
            raise ClosedLoopError(
                f"no DecisionMsg for latent seq {seq} (scene {rec.scene_id}) on "
                f"ob/{self.svc.prefix}/decision "
                f"within {self.timeout_s} s: is the decision node still running? "
                f"(client delivery counts: {self.svc.delivery()})"
            ) from None
        rec.latency_ms.append(1e3 * (time.perf_counter() - t0))
        rec.latents.append(seq)
        rec.latent_flags.append(flags)
        rec.verdicts.append(VERDICT_NAMES.get(int(d.verdict), str(d.verdict)))
        return d

    def scene(self, index: int) -> SceneRecord:
        """Runs one scene to its final verdict (and its feedback when it acted)."""
        from obsim.proposal import sample_nu
        from outcome_bottleneck import wrench

        cfg, gen = self.cfg, self.gen
        st = gen.settle_stream(
            np.random.SeedSequence([self.seed, CLOSED_LOOP_STREAM, index]), None, f"closed-loop scene {index}"
        )
        object_id, sm, ex, qpos, state, rng = st.object_id, st.model, st.executor, st.qpos, st.state, st.rng
        n = 0 if self.node_candidates else min(cfg.proposal.candidates, MAX_CAND)
        actions = sample_nu(rng, n, st.admissible).actions if n else np.zeros((0, 7))
        cand = [[float(x) for x in row] for row in actions.astype(np.float32)]
        rec = SceneRecord(index, object_id, sm.spec.name, n)

        sm.restore(qpos)
        sm.park_gripper()
        rec.views = list(range(self.views))
        t_render = time.perf_counter()
        rgb, depth = sm.render_views(rec.views)
        rec.render_ms.append(1e3 * (time.perf_counter() - t_render))
        flags = 0
        while True:
            t_cycle = time.perf_counter()
            mu, logvar = self.encode(rgb, depth, rec.views)
            last_latent = (mu, logvar)
            rec.preprocess_ms.append(self.last_preprocess_ms)
            rec.encode_ms.append(self.last_encode_ms)
            rec.encoder_path.append(self.last_path)
            d = self._decide(rec, mu, logvar, cand, flags)
            rec.cycle_ms.append(1e3 * (time.perf_counter() - t_cycle))
            if int(d.verdict) != VERDICT_SENSE:
                break
            if len(rec.views) >= cfg.camera.count:
                raise ClosedLoopError(
                    f"scene {index}: the node asked to sense after all {cfg.camera.count} views were sent "
                    "(sense_budget larger than the camera ring?)"
                )
            cam = int(d.viewpoint) % cfg.camera.count
            sm.restore(qpos)
            sm.park_gripper()
            t_render = time.perf_counter()
            r1, d1 = sm.render_views([cam])
            rec.render_ms.append(1e3 * (time.perf_counter() - t_render))
            rec.views.append(cam)
            rgb, depth = np.concatenate([rgb, r1]), np.concatenate([depth, d1])
            flags = SENSE_RESPONSE  # the next latent answers this sense verdict

        rec.verdict = VERDICT_NAMES.get(int(d.verdict), str(d.verdict))
        rec.s, rec.v, rec.u = float(d.s), float(d.v), float(d.u)
        rec.q_hat, rec.alpha_t = float(d.q_hat), float(d.alpha_t)
        rec.n_filtered, rec.action_index, rec.reject_code = (
            int(d.n_filtered),
            int(d.action_index),
            int(d.reject_code),
        )
        if int(d.verdict) == VERDICT_ACT:
            if n:
                action = actions[int(d.action_index)].astype(np.float64)
            else:
                action = np.array(list(d.action), dtype=np.float64)
            t_exec = time.perf_counter()
            result = ex.rollout(qpos, action)
            rec.execute_ms = 1e3 * (time.perf_counter() - t_exec)
            analytic = wrench.evaluate(state[None], action[None, None], gen.wrench_gripper)
            margin = float(
                np.nan_to_num(np.asarray(analytic["margin"], dtype=np.float64).ravel()[0], nan=0.0)
            )
            rec.executed, rec.executable = True, result.executable
            rec.success, rec.slip_m, rec.margin = result.success, result.slip_m, margin
            rec.covered = covered(result.success, rec.s, rec.q_hat, self.protocol)
            fb_flags = PROBE if self.probe_feedback else 0
            self.svc.send_feedback(
                feedback(int(d.seq), index, int(result.success), margin, result.slip_m, flags=fb_flags)
            )
            rec.feedback_seq = int(d.seq)
        if n and int(d.verdict) in (VERDICT_ACT, VERDICT_ABSTAIN):
            mix = self.head.mixture(
                np.asarray(last_latent[0], dtype=np.float32),
                np.asarray(last_latent[1], dtype=np.float32),
                actions.astype(np.float32),
                self.node_k,
                self.node_seed,
                stream=int(d.seq),
            )
            rec.argmax_index = int(np.argmax(mix.s))
            rec.argmax_s = float(mix.s[rec.argmax_index])
            if rec.executed and rec.argmax_index == rec.action_index:
                rec.always_success = rec.success
            else:
                rec.always_success = ex.rollout(qpos, actions[rec.argmax_index].astype(np.float64)).success
        sm.park_gripper()
        return rec


#: The closed loop's stage table: summary key stem, printed label. ``<stem>_p50`` / ``_p99`` are in
#: the summary (None without samples), ``stage_n[<stem>]`` the sample count. Per latent unless named.
STAGES: tuple[tuple[str, str], ...] = (
    ("render_ms", "render (simulator, per render call)"),
    ("preprocess_ms", "preprocess"),
    ("encode_ms", "encode"),
    ("round_trip_ms", "publish to decision received"),
    ("node_recv_to_publish_ms", "  node receive to publish (its log)"),
    ("execute_ms", "execute (simulator, per acted scene)"),
    ("cycle_ms", "cycle: preprocess to decision received"),
)


def _stage_samples(records: list[SceneRecord]) -> dict[str, list[float]]:
    return {
        "render_ms": [x for r in records for x in r.render_ms],
        "preprocess_ms": [x for r in records for x in r.preprocess_ms],
        "encode_ms": [x for r in records for x in r.encode_ms],
        "round_trip_ms": [x for r in records for x in r.latency_ms],
        "node_recv_to_publish_ms": [x for r in records for x in r.node_ms],
        "execute_ms": [r.execute_ms for r in records if r.execute_ms is not None],
        "cycle_ms": [x for r in records for x in r.cycle_ms],
    }


def node_recv_to_publish_ms(log: Path) -> dict[int, float]:
    """Latent seq -> the node's receive-to-publish time (ms) of its decision, from the
    ``/ob/decision`` records of an MCAP log (``timing.latency_ns``). Needs the ``mcap``
    package (requirements-dev.txt); without it, or a log that cannot be read, returns what was
    read before the problem (a log still being written ends early)."""
    try:
        from mcap.records import Channel, Message
        from mcap.stream_reader import StreamReader
    except ImportError:
        return {}
    out: dict[int, float] = {}
    channels: dict[int, str] = {}
    try:
        with log.open("rb") as f:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message) and channels.get(rec.channel_id) == "/ob/decision":
                    d = json.loads(rec.data)
                    timing = d.get("timing") or {}
                    if "latency_ns" in timing and "seq" in d:
                        out[int(d["seq"])] = 1e-6 * float(timing["latency_ns"])
    except Exception:
        pass
    return out


def summarise(records: list[SceneRecord], protocol: str = "one-per-scene") -> dict[str, Any]:
    """The closed loop's rates (None where a rate has no denominator) and its stage table."""
    n = len(records)
    acted = [r for r in records if r.verdict == "act"]
    abstained = [r for r in records if r.verdict == "abstain"]
    rejected = [r for r in records if r.verdict == "rejected"]
    senses = sum(v == "sense" for r in records for v in r.verdicts)
    always = [r for r in records if r.always_success is not None]

    def rate(k: int, m: int) -> float | None:
        return k / m if m else None

    lat = [x for r in records for x in r.latency_ms]
    return {
        "scenes": n,
        "protocol": protocol,
        "latents": sum(len(r.latents) for r in records),
        "acted": len(acted),
        "abstained": len(abstained),
        "rejected": len(rejected),
        "sense_count": senses,
        "scenes_sensed": sum("sense" in r.verdicts for r in records),
        "act_rate": rate(len(acted), n),
        "abstention_rate": rate(len(abstained), n),
        "success_when_acting": rate(sum(bool(r.success) for r in acted), len(acted)),
        "success_always_act": rate(sum(bool(r.always_success) for r in always), len(always)),
        "always_act_scenes": len(always),
        "empirical_coverage": rate(sum(bool(r.covered) for r in acted), len(acted)),
        "feedback_sent": sum(r.feedback_seq is not None for r in records),
        "final_alpha_t": records[-1].alpha_t if records else None,
        "round_trip_ms_p50": float(np.percentile(lat, 50)) if lat else None,
        "round_trip_ms_p99": float(np.percentile(lat, 99)) if lat else None,
        **stage_summary(records),
    }


def stage_summary(records: list[SceneRecord]) -> dict[str, Any]:
    """p50/p99 of every stage of :data:`STAGES` (``<stem>_p50``, ``<stem>_p99``), the sample
    counts (``stage_n``) and the encoder paths used (``encoder_paths``: path -> latents)."""
    out: dict[str, Any] = {}
    samples = _stage_samples(records)
    for stem, _ in STAGES:
        xs = samples[stem]
        out[f"{stem}_p50"] = float(np.percentile(xs, 50)) if xs else None
        out[f"{stem}_p99"] = float(np.percentile(xs, 99)) if xs else None
    out["stage_n"] = {stem: len(samples[stem]) for stem, _ in STAGES}
    paths: dict[str, int] = {}
    for r in records:
        for p in r.encoder_path:
            paths[p] = paths.get(p, 0) + 1
    out["encoder_paths"] = paths
    return out


def node_sampling(node_config: Path | None) -> tuple[int, int]:
    """The node's latent samples per decision and seed: ``[decision].k`` and ``[node].seed`` of its
    config (the defaults of configs/node.toml, 32 and 0, without one)."""
    if node_config is None or not node_config.exists():
        return 32, 0
    import tomllib

    raw = tomllib.loads(node_config.read_text())
    return int(raw.get("decision", {}).get("k", 32)), int(raw.get("node", {}).get("seed", 0))


def client_buffer(node_config: Path | None) -> int:
    """The decision subscriber buffer that matches the node's: ``[node].buffer`` of its config
    (the services' largest subscriber buffer), else the default."""
    if node_config is None or not node_config.exists():
        return QOS_BUFFER
    import tomllib

    node = tomllib.loads(node_config.read_text()).get("node", {})
    return int(node.get("buffer", QOS_BUFFER))


def node_undelivered(node_stderr: str) -> int | None:
    """The node's count of DecisionMsgs a full subscriber buffer refused, from its closing line."""
    import re

    m = re.search(r"undelivered (\d+)", node_stderr)
    return int(m.group(1)) if m else None


def _fmt(x: Any) -> str:
    return "n/a" if x is None else (f"{x:.3f}" if isinstance(x, float) else str(x))


def summary_text(s: dict[str, Any]) -> str:
    """The human-readable summary printed by ``obtrain closed-loop``."""
    lines = [
        f"closed loop: {s['scenes']} scenes, {s['latents']} latents, {s['sense_count']} sense verdicts "
        f"({s['scenes_sensed']} scenes sensed)",
        f"  act rate            {_fmt(s['act_rate'])}  ({s['acted']} scenes)",
        f"  abstention rate     {_fmt(s['abstention_rate'])}  ({s['abstained']} scenes; "
        f"{s['rejected']} rejected)",
        f"  success when acting {_fmt(s['success_when_acting'])}",
        f"  success always act  {_fmt(s.get('success_always_act'))}  (the head's argmax executed in every "
        f"scene, {s.get('always_act_scenes')} scenes)",
        f"  empirical coverage  {_fmt(s['empirical_coverage'])}  (executed actions, {s['protocol']})",
        f"  final alpha_t       {_fmt(s['final_alpha_t'])}",
        f"  round trip ms       p50 {_fmt(s['round_trip_ms_p50'])}  p99 {_fmt(s['round_trip_ms_p99'])}",
    ]
    if "delivery" in s:
        d = s["delivery"]
        lines.append(
            f"  delivery            {d.get('decisions_received')} decisions received, "
            f"{d.get('decisions_missing')} missing (node: {_fmt(d.get('node_undelivered'))} undelivered), "
            f"{d.get('feedback_answers')} feedback answers, {d.get('send_retries')} send retries"
        )
    return "\n".join(lines + stage_table(s))


def stage_table(s: dict[str, Any]) -> list[str]:
    """The printed stage table (ms, p50 / p99 / n) of a summary with :func:`stage_summary`'s keys."""
    if "stage_n" not in s:
        return []
    paths = ", ".join(f"{p} x{n}" for p, n in sorted(s.get("encoder_paths", {}).items())) or "n/a"
    threads = s.get("torch_threads")
    lines = [f"  stages (ms)  encoder path {paths}" + (f", torch threads {threads}" if threads else "")]
    lines.append(f"    {'stage':<40} {'p50':>9} {'p99':>9} {'n':>6}")
    for stem, label in STAGES:
        lines.append(
            f"    {label:<40} {_fmt(s.get(stem + '_p50')):>9} {_fmt(s.get(stem + '_p99')):>9} "
            f"{s['stage_n'].get(stem, 0):>6}"
        )
    return lines


def run_closed_loop(
    bundle: Path,
    cfg: SimConfig,
    scenes: int,
    corpus: str = "procedural",
    seed: int = 0,
    prefix: str | None = None,
    views: int = 1,
    node_candidates: bool = False,
    spawn_node: Path | None = None,
    node_config: Path | None = None,
    node_log: Path | None = None,
    out: Path | None = None,
    timeout_s: float = 30.0,
    threads: int = 1,
    progress: bool = True,
    probe_feedback: bool = False,
    encoder_path: str = "auto",
) -> dict[str, Any]:
    """Runs the closed loop; returns ``{"summary", "scenes", ...}`` (also written to ``out``).

    ``encoder_path`` (``auto`` or a path of ``obtrain.infer.PATHS``) is chosen once at start, at
    ``threads`` torch threads, and logged as one JSON line on stderr (``encoder_inference``, also
    in the result). With a node log (``--spawn-node``, or ``node_log`` of a running node) each
    latent's node receive-to-publish time is read back from it into the stage table."""
    import torch

    torch.set_num_threads(threads)
    if scenes < 1:
        raise ClosedLoopError(f"--scenes must be >= 1, got {scenes}")
    if prefix is None:
        prefix = f"closed-loop-{os.getpid()}-{uuid.uuid4().hex[:8]}" if spawn_node else "default"
    node: NodeProcess | None = None
    if spawn_node is not None:
        if node_log is None:
            node_log = Path("runs/closed-loop") / f"{prefix}.mcap"
        node = NodeProcess(
            spawn_node, bundle, node_config or Path("configs/node.toml"), prefix, node_log, timeout_s
        )
    node_rc: int | None = None
    node_stderr = ""
    records: list[SceneRecord] = []
    delivery: dict[str, Any] = {}
    protocol = ""
    encoder_inference: dict[str, Any] = {}
    t0 = time.perf_counter()
    try:
        # The client's decision buffer matches the node's [node].buffer (docs/messages.md).
        buffer = client_buffer(node_config or Path("configs/node.toml")) if spawn_node else QOS_BUFFER
        svc = Services(prefix, buffer=buffer)
        try:
            svc.wait_for_node(timeout_s)
        except TimeoutError as e:
            raise ClosedLoopError(
                f"{e}: start `decision-node run --prefix {prefix}` or pass --spawn-node"
            ) from None
        loop = ClosedLoop(
            bundle,
            cfg,
            corpus,
            seed,
            svc,
            views,
            node_candidates,
            timeout_s,
            probe_feedback,
            encoder_path=encoder_path,
            node_sampling=node_sampling(node_config or Path("configs/node.toml")),
        )
        protocol = loop.protocol
        encoder_inference = loop.sensor.choice.record()
        print(jsonfloat.dumps({"encoder_inference": encoder_inference}), file=sys.stderr, flush=True)
        try:
            for i in range(scenes):
                records.append(loop.scene(i))
                if progress:
                    r = records[-1]
                    print(
                        f"scene {i + 1}/{scenes} {r.object_name}: {'/'.join(r.verdicts)}"
                        + (f" success={int(bool(r.success))}" if r.executed else ""),
                        file=sys.stderr,
                        flush=True,
                    )
        finally:
            loop.close()
        # Let the node read the last feedback before it is stopped.
        time.sleep(0.2)
        svc.receive()  # answers to the last feedback, if any, are counted
        delivery = svc.delivery()
    finally:
        if node is not None:
            node_rc, node_stderr = node.stop()
    if node is not None and node_rc != 0:
        raise ClosedLoopError(f"decision-node exited with status {node_rc}: {node_stderr.strip()}")
    if node_log is not None and node_log.exists():
        node_ms = node_recv_to_publish_ms(node_log)
        for r in records:
            r.node_ms = [node_ms[q] for q in r.latents if q in node_ms]
    summary = summarise(records, protocol)
    summary["torch_threads"] = threads
    summary["encoder_path"] = encoder_inference["paths"].get(str(views))
    summary["cpu_capability"] = encoder_inference["cpu"]["torch_cpu_capability"]
    result: dict[str, Any] = {
        "summary": summary,
        "seconds": time.perf_counter() - t0,
        "bundle": str(bundle),
        "prefix": prefix,
        "seed": seed,
        "corpus": corpus,
        "views": views,
        "probe_feedback": probe_feedback,
        "encoder_inference": encoder_inference,
        "node_log": str(node_log) if node_log is not None else None,
        "node_stderr": node_stderr.strip() or None,
        "scenes": [asdict(r) for r in records],
    }
    if node is not None:
        delivery["node_undelivered"] = node_undelivered(node_stderr)
    result["summary"]["delivery"] = delivery
    safe: dict[str, Any] = clean(result)  # non-finite values spelled (obdata.jsonfloat)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(jsonfloat.dumps(safe, indent=1) + "\n")
    return safe


__all__ = [
    "STAGES",
    "ClosedLoop",
    "ClosedLoopError",
    "SceneRecord",
    "covered",
    "node_recv_to_publish_ms",
    "run_closed_loop",
    "stage_summary",
    "stage_table",
    "summarise",
    "summary_text",
]
