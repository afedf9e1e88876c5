"""The encoder's inference path on the sensor side (issue 20; docs/sensing.md, "The encoder's
inference path and the cycle").

Training and the experiments use :class:`obtrain.encoder.Encoder` as it is. The sensor node
(``obsim closed-loop``, ``bench/cycle.py``) encodes one view set at a time, where layout and
precision decide the latency; it runs the encoder through one of these **paths**:

========== =========================================================== ==================
path       what                                                        tolerance vs eager
========== =========================================================== ==================
``eager``  the module as loaded, NCHW fp32 (what the closed loop ran   0 (the reference)
           before), inference mode
``fp32``   a copy with every Conv2d -> BatchNorm2d pair folded into    :data:`FP32_ATOL`
           the convolution (``torch.fx`` conv-bn fusion), NCHW fp32
``fp32-cl`` ``fp32`` with weights and input channels-last (NHWC; the   :data:`FP32_ATOL`
           rendered HWC images become the input without a permute
           copy)
``bf16``   ``fp32`` with the backbone under CPU bf16 autocast; the     :data:`BF16_ATOL`
           per-view features are cast back to fp32 before the fusion
           mean and the linear layer to (mu, logvar), which run fp32
``bf16-cl`` ``bf16`` channels-last                                     :data:`BF16_ATOL`
========== =========================================================== ==================

Tolerance: the largest absolute difference of any entry of mu and of logvar from the
``eager`` path on the same input (the decision node replays the latent it received, so the
path never affects replay; it moves the latent the node decides on by at most this much).

Choosing (:func:`choose_paths`): ``auto`` measures every allowed path at start on synthetic
views of the encoder's shape, for each view count the sensor will encode (the first view set
and the set after one sensed view), interleaved round-robin after two warm-up calls each, and
takes the smallest median of preprocess + encode. bf16 paths are allowed only on a CPU with
native bf16 (``avx512_bf16`` or ``amx_bf16`` in /proc/cpuinfo, and oneDNN reporting bf16
support); a bf16 path is kept only when it beats the fastest fp32 path by more than
:data:`BF16_MARGIN` (otherwise the exact path wins). A view count that was not measured uses the
path of the nearest measured count. An explicit path name skips the measurement.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import statistics
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from obtrain.encoder import POINT_LOGVAR, Encoder

PATHS: tuple[str, ...] = ("eager", "fp32", "fp32-cl", "bf16", "bf16-cl")
#: The reference path: the module as loaded (bit for bit what ``Encoder.forward`` gives).
REFERENCE = "eager"
#: Largest |mu - mu_eager| and |logvar - logvar_eager| of the fp32 paths (measured <= 2e-6).
FP32_ATOL = 1e-5
#: The same for the bf16 paths (measured <= 1e-2 on the fixture and a random ResNet-18).
BF16_ATOL = 5e-2
#: A bf16 path is chosen only when it is faster than the fastest fp32 path by more than this.
BF16_MARGIN = 0.05
#: The /proc/cpuinfo flags recorded with every measurement.
ISA_FLAGS: tuple[str, ...] = (
    "avx2",
    "fma",
    "avx512f",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)

#: Environment variables that cap the ISA torch and oneDNN use (recorded by :func:`cpu_info`).
ISA_LIMIT_ENV: tuple[str, ...] = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA")


def tolerance(path: str) -> float:
    """The documented max-abs tolerance of ``path`` against ``eager`` (module docstring)."""
    _check_path(path)
    if path == REFERENCE:
        return 0.0
    return BF16_ATOL if path.startswith("bf16") else FP32_ATOL


def _check_path(path: str) -> None:
    if path not in PATHS:
        raise ValueError(f"unknown encoder path {path!r}; expected one of {', '.join(PATHS)} or 'auto'")


def _cpuinfo(text: str | None = None) -> tuple[str, set[str]]:
    if text is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            text = ""
    model, flags = "", set[str]()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key in ("flags", "Features") and not flags:
            flags = set(value.split())
    return model, flags


def cpu_info(cpuinfo_text: str | None = None) -> dict[str, Any]:
    """What the CPU offers the encoder: model, torch's kernel capability, the ISA flags of
    :data:`ISA_FLAGS` present, whether bf16 is native (``native_bf16``: a bf16 flag and oneDNN
    reporting bf16, which an ``ONEDNN_MAX_CPU_ISA`` cap below AVX-512 turns off), and the ISA caps
    set in the environment (``isa_limits``)."""
    model, flags = _cpuinfo(cpuinfo_text)
    try:
        capability = str(torch.backends.cpu.get_cpu_capability())
    except Exception:  # pragma: no cover - very old torch
        capability = "unknown"
    try:
        onednn_bf16 = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except Exception:  # pragma: no cover - torch without oneDNN
        onednn_bf16 = False
    native = bool({"avx512_bf16", "amx_bf16"} & flags) and onednn_bf16
    return {
        "cpu": model or "unknown",
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_cpu_capability": capability,
        "isa_flags": [f for f in ISA_FLAGS if f in flags],
        "onednn_bf16": onednn_bf16,
        "native_bf16": native,
        "amx": "amx_tile" in flags,
        # ISA caps set in the environment (e.g. an AVX2 run on an AVX-512 machine).
        "isa_limits": {k: os.environ[k] for k in ISA_LIMIT_ENV if k in os.environ},
    }


def allowed_paths(encoder: Encoder, native_bf16: bool) -> list[str]:
    """The paths ``auto`` may choose for ``encoder`` on a CPU with/without native bf16."""
    if len(encoder.input_shape) != 3:
        return ["eager", "fp32"]  # vector encoders: no image layout to change
    return [p for p in PATHS if native_bf16 or not p.startswith("bf16")]


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """A copy of ``module`` (eval mode) with each Conv2d -> BatchNorm2d pair folded into the
    convolution (``torch.fx.experimental.optimization.fuse``, which follows the traced graph).
    A module without BatchNorm2d, or one that cannot be traced, is returned as a plain copy."""
    out = copy.deepcopy(module).eval()
    if not any(isinstance(m, nn.BatchNorm2d) for m in out.modules()):
        return out
    from torch.fx.experimental.optimization import fuse

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fused: nn.Module = fuse(out)
    except Exception:  # not traceable: keep the unfused copy (still correct)
        return out
    return fused


class _Bf16Backbone(nn.Module):
    """Runs the wrapped per-view backbone under CPU bf16 autocast; returns fp32 features."""

    def __init__(self, inner: nn.Module) -> None:
        super().__init__()
        self.inner = inner

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y: torch.Tensor = self.inner(x)
        return y.float()


class InferenceEncoder:
    """``encoder`` prepared for one inference path (the original module is never modified)."""

    def __init__(self, encoder: Encoder, path: str) -> None:
        _check_path(path)
        self.path = path
        self.reference = encoder
        self.channels_last = path.endswith("-cl")
        image = len(encoder.input_shape) == 3
        if not image and path not in ("eager", "fp32"):
            raise ValueError(
                f"encoder path {path!r} needs an image encoder, got view shape {encoder.input_shape}"
            )
        if path == REFERENCE:
            self.module: Encoder = encoder
        else:
            m = copy.deepcopy(encoder).eval()
            m.backbone = fold_batchnorm(m.backbone)
            if path.startswith("bf16"):
                m.backbone = _Bf16Backbone(m.backbone)
            if self.channels_last:
                m = m.to(memory_format=torch.channels_last)
            self.module = m
        self.module.eval()

    def preprocess(self, rgb: npt.NDArray[np.uint8], depth: npt.NDArray[np.float32]) -> torch.Tensor:
        """(1, V, 4, H, W) float observation of one view set: rgb (V, H, W, 3) u8, depth (V, H, W)
        metres. Channels-last paths fill an NHWC buffer (the rendered layout) and hand the
        encoder its NCHW view, so no permute copy is made."""
        if self.channels_last:
            v, h, w = depth.shape
            buf = torch.empty((v, h, w, 4), dtype=torch.float32)
            torch.div(torch.from_numpy(np.ascontiguousarray(rgb)), 255.0, out=buf[..., :3])
            buf[..., 3] = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))
            return buf.permute(0, 3, 1, 2)[None]
        x = torch.from_numpy(np.ascontiguousarray(rgb)).float().div_(255.0).permute(0, 3, 1, 2)
        d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[:, None]
        return torch.cat([x, d], dim=1)[None]

    def __call__(
        self, obs: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, logvar), each (B, d) fp32, as :meth:`Encoder.forward` (inference mode)."""
        with torch.inference_mode():
            mu, logvar = self.module(obs, mask)
            if self.reference.point_estimate:
                logvar = torch.full_like(logvar, POINT_LOGVAR)
        return mu.float(), logvar.float()


def synthetic_views(
    shape: Sequence[int], views: int, seed: int = 0
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
    """Seeded rendered-like views: rgb (V, H, W, 3) u8 and depth (V, H, W) in [0.2, 0.5] m."""
    _, h, w = (int(s) for s in shape)
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, size=(views, h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 0.5, size=(views, h, w)).astype(np.float32)
    return rgb, depth


def _ms(samples: list[float], q: float) -> float:
    return float(np.percentile(samples, q)) if samples else math.nan


def measure_paths(
    encoder: Encoder,
    paths: Sequence[str],
    views: int,
    reps: int = 10,
    budget_s: float = 1.5,
    warmup: int = 2,
    prepared: dict[str, InferenceEncoder] | None = None,
    extra: Callable[[str, torch.Tensor, torch.Tensor], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Preprocess + encode of one ``views``-view set on each path, interleaved round-robin
    (so load from other processes hits all paths alike) after ``warmup`` calls each.

    Stops after ``reps`` rounds or once ``budget_s`` has passed (at least 3 rounds). Returns per
    path ``{"n", "preprocess_ms", "encode_ms", "total_ms"}`` (medians) and the raw totals
    (``samples_ms``). ``extra(path, mu, logvar)`` runs after each timed encode, untimed here
    (the cycle benchmark times its IPC through it)."""
    rgb, depth = synthetic_views(encoder.input_shape, views)
    cams = list(range(views))
    from obtrain.encoder import view_set_mask

    mask = view_set_mask([cams])
    prepared = prepared if prepared is not None else {}
    for p in paths:
        if p not in prepared:
            prepared[p] = InferenceEncoder(encoder, p)
        for _ in range(warmup):
            prepared[p](prepared[p].preprocess(rgb, depth), mask)
    pre: dict[str, list[float]] = {p: [] for p in paths}
    enc: dict[str, list[float]] = {p: [] for p in paths}
    t_start = time.perf_counter()
    rounds = 0
    while rounds < reps and (rounds < 3 or time.perf_counter() - t_start < budget_s):
        for p in paths:
            ie = prepared[p]
            t0 = time.perf_counter()
            obs = ie.preprocess(rgb, depth)
            t1 = time.perf_counter()
            mu, logvar = ie(obs, mask)
            mu.tolist(), logvar.tolist()
            t2 = time.perf_counter()
            pre[p].append(1e3 * (t1 - t0))
            enc[p].append(1e3 * (t2 - t1))
            if extra is not None:
                extra(p, mu, logvar)
        rounds += 1
    out: dict[str, dict[str, Any]] = {}
    for p in paths:
        total = [a + b for a, b in zip(pre[p], enc[p], strict=True)]
        out[p] = {
            "n": len(total),
            "preprocess_ms": statistics.median(pre[p]),
            "encode_ms": statistics.median(enc[p]),
            "total_ms": statistics.median(total),
            "samples_ms": total,
        }
    return out


def pick(medians: dict[str, float], margin: float = BF16_MARGIN) -> str:
    """The rule of ``auto`` on measured medians (ms): the fastest path, unless it is a bf16
    path that does not beat the fastest fp32 path by more than ``margin`` (then that one)."""
    if not medians:
        raise ValueError("no measured path to pick from")
    fastest = min(medians, key=lambda p: (medians[p], PATHS.index(p)))
    exact = {p: t for p, t in medians.items() if not p.startswith("bf16")}
    if fastest.startswith("bf16") and exact:
        best_exact = min(exact, key=lambda p: (exact[p], PATHS.index(p)))
        if medians[best_exact] <= medians[fastest] * (1.0 + margin):
            return best_exact
    return fastest


@dataclass
class PathChoice:
    """The path of every measured view count, and how it was chosen (logged and recorded)."""

    mode: str
    """``auto`` or the explicit path name given."""
    by_views: dict[int, str]
    threads: int
    cpu: dict[str, Any]
    measured: dict[int, dict[str, dict[str, float]]] = field(default_factory=dict)
    """view count -> path -> medians (``auto`` only)."""
    seconds: float = 0.0

    def path_for(self, views: int) -> str:
        """The path for a ``views``-view set (nearest measured count; ties: the smaller)."""
        if views in self.by_views:
            return self.by_views[views]
        n = min(self.by_views, key=lambda k: (abs(k - views), k))
        return self.by_views[n]

    def record(self) -> dict[str, Any]:
        """JSON-ready summary (the closed loop's ``encoder_inference``)."""
        return {
            "mode": self.mode,
            "paths": {str(k): v for k, v in sorted(self.by_views.items())},
            "threads": self.threads,
            "rule": "auto: smallest median preprocess+encode per view count; bf16 only with native bf16 "
            f"and only when > {BF16_MARGIN:.0%} faster than the fastest fp32 path"
            if self.mode == "auto"
            else f"explicit --encoder-path {self.mode}",
            "measured_ms": {
                str(k): {p: round(float(m["total_ms"]), 4) for p, m in v.items()}
                for k, v in sorted(self.measured.items())
            },
            "selection_s": round(self.seconds, 3),
            "cpu": self.cpu,
        }


def choose_paths(
    encoder: Encoder,
    view_counts: Sequence[int],
    mode: str = "auto",
    reps: int = 10,
    budget_s: float = 1.5,
    cpu: dict[str, Any] | None = None,
    prepared: dict[str, InferenceEncoder] | None = None,
) -> PathChoice:
    """The path for each of ``view_counts`` (module docstring). ``mode``: ``auto`` or a path."""
    cpu = cpu if cpu is not None else cpu_info()
    counts = sorted({int(v) for v in view_counts})
    if not counts or counts[0] < 1:
        raise ValueError(f"view counts must be >= 1, got {list(view_counts)}")
    threads = torch.get_num_threads()
    if mode != "auto":
        _check_path(mode)
        if mode.startswith("bf16") and not cpu["native_bf16"]:
            raise ValueError(
                f"--encoder-path {mode}: this CPU has no native bf16 (avx512_bf16 / amx_bf16; "
                f"{cpu['cpu']}); use fp32, fp32-cl or auto"
            )
        if mode not in allowed_paths(encoder, True):
            raise ValueError(f"--encoder-path {mode}: not available for a {encoder.config.encoder} encoder")
        return PathChoice(mode, dict.fromkeys(counts, mode), threads, cpu)
    paths = allowed_paths(encoder, bool(cpu["native_bf16"]))
    t0 = time.perf_counter()
    measured: dict[int, dict[str, dict[str, float]]] = {}
    by_views: dict[int, str] = {}
    for n in counts:
        res = measure_paths(encoder, paths, n, reps=reps, budget_s=budget_s, prepared=prepared)
        measured[n] = {p: {k: v for k, v in r.items() if k != "samples_ms"} for p, r in res.items()}
        by_views[n] = pick({p: float(r["total_ms"]) for p, r in res.items()})
    return PathChoice("auto", by_views, threads, cpu, measured, time.perf_counter() - t0)


class SensorEncoder:
    """The sensor node's encoder: a :class:`PathChoice` and the prepared encoders it names."""

    def __init__(
        self, encoder: Encoder, choice: PathChoice, prepared: dict[str, InferenceEncoder] | None = None
    ) -> None:
        self.encoder = encoder
        self.choice = choice
        prepared = prepared or {}
        self._prepared = {
            p: prepared.get(p) or InferenceEncoder(encoder, p) for p in sorted(set(choice.by_views.values()))
        }
        #: Stage times (ms) and path of the last :meth:`encode`.
        self.last_preprocess_ms = math.nan
        self.last_encode_ms = math.nan
        self.last_path = ""

    @classmethod
    def create(
        cls, encoder: Encoder, view_counts: Sequence[int], mode: str = "auto", **kw: Any
    ) -> SensorEncoder:
        """Chooses the paths (:func:`choose_paths`, keyword arguments passed on) and prepares them."""
        prepared: dict[str, InferenceEncoder] = {}
        choice = choose_paths(encoder, view_counts, mode, prepared=prepared, **kw)
        return cls(encoder, choice, prepared)

    def prepared(self, views: int) -> InferenceEncoder:
        path = self.choice.path_for(views)
        if path not in self._prepared:
            self._prepared[path] = InferenceEncoder(self.encoder, path)
        return self._prepared[path]

    def encode(
        self,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float32],
        mask: torch.Tensor | None = None,
    ) -> tuple[list[float], list[float]]:
        """(mu, logvar) of one view set as Python floats; records the stage times."""
        ie = self.prepared(int(rgb.shape[0]))
        t0 = time.perf_counter()
        obs = ie.preprocess(rgb, depth)
        t1 = time.perf_counter()
        mu, logvar = ie(obs, mask)
        out = [float(a) for a in mu[0].tolist()], [float(b) for b in logvar[0].tolist()]
        t2 = time.perf_counter()
        self.last_preprocess_ms, self.last_encode_ms = 1e3 * (t1 - t0), 1e3 * (t2 - t1)
        self.last_path = ie.path
        return out


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Sets torch's intra-op threads for the block (restored after)."""
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


__all__ = [
    "BF16_ATOL",
    "BF16_MARGIN",
    "FP32_ATOL",
    "PATHS",
    "REFERENCE",
    "InferenceEncoder",
    "PathChoice",
    "SensorEncoder",
    "allowed_paths",
    "choose_paths",
    "cpu_info",
    "fold_batchnorm",
    "measure_paths",
    "pick",
    "synthetic_views",
    "tolerance",
    "torch_threads",
]
