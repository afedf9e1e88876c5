"""The encoder's inference path on the sensor side (issue 20; docs/sensing.md, "The encoder's
inference path and the cycle").

Training and the experiments use :class:`obtrain.encoder.Encoder` as it is. The sensor node
(``obtrain closed-loop``, ``bench/cycle.py``) encodes one view set at a time, where layout and
precision decide the latency; it runs the encoder through one of these **paths**:

==================== ================================================= ==================
path                 what                                              tolerance vs eager
==================== ================================================= ==================
``eager``            the module as loaded, NCHW fp32 (what the closed  0 (the reference)
                     loop ran before), inference mode
``fp32``             a copy with every Conv2d -> BatchNorm2d pair      :data:`FP32_ATOL`
                     folded into the convolution (``torch.fx`` conv-bn
                     fusion), NCHW fp32
``fp32-cl``          ``fp32`` with weights and input channels-last     :data:`FP32_ATOL`
                     (NHWC: the rendered HWC images fill the input
                     without a permute copy)
``bf16``             ``fp32`` with the per-view backbone under CPU     :data:`BF16_ATOL`
                     bf16 autocast; its features return to fp32 before
                     the fusion mean and the linear layer to
                     (mu, logvar)
``bf16-cl``          ``bf16`` channels-last                            :data:`BF16_ATOL`
``fp32-cl-compiled`` ``fp32-cl`` with the backbone through             :data:`FP32_ATOL`
                     ``torch.compile`` (inductor, ``freezing``: weights
                     pre-packed for oneDNN, conv + pointwise fused),
                     one static graph per view count, compiled at the
                     warm-up
``bf16-cl-compiled`` ``bf16-cl`` compiled the same way (bf16 weights   :data:`BF16_ATOL`
                     pre-packed, AMX where present)
==================== ================================================= ==================

Every path but ``eager`` also takes the input normalisation (``in_mean``/``in_std``) out of the
module into the preprocessing, where it runs on the contiguous rows of the buffer (the same
fp32 operations, so the same values: in a channels-last tensor the channel axis is innermost
and only 4 wide, where torch's broadcasting is slow), and fuses a view set without duplicates
by the plain mean (no gather; a set with a repeated camera keeps the masked mean).

Choosing (:func:`choose_paths`): ``auto`` measures every allowed path at start on synthetic
views of the encoder's shape, for each view count the sensor will encode (the first view set
and the set after one sensed view), interleaved round-robin after two warm-up calls each, and
takes the smallest median of preprocess + encode (the first warm-up call of a compiled path
compiles its graph for that view count). bf16 paths are allowed only on a CPU with native bf16
(``avx512_bf16`` or ``amx_bf16`` in /proc/cpuinfo, and oneDNN reporting bf16 support); a bf16
path is kept only when it beats the fastest fp32 path by more than :data:`BF16_MARGIN`
(otherwise the exact path wins). A compiled path that cannot be built (no C++ compiler, a
process that rendered before importing torch's compiler: :func:`compiler_status`) is left out
and recorded. A view count that was not measured uses the path of the nearest measured count,
uncompiled. An explicit path name skips the measurement (a compiled one still compiles its
graphs at start).
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import shutil
import statistics
import sys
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

PATHS: tuple[str, ...] = (
    "eager",
    "fp32",
    "fp32-cl",
    "bf16",
    "bf16-cl",
    "fp32-cl-compiled",
    "bf16-cl-compiled",
)
#: The paths that compile the backbone with inductor (need a C++ compiler; compiled per view count).
COMPILED: tuple[str, ...] = ("fp32-cl-compiled", "bf16-cl-compiled")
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

#: The flags that make bf16 native (with oneDNN reporting bf16 support).
NATIVE_BF16_FLAGS: tuple[str, ...] = ("avx512_bf16", "amx_bf16")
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
    native = bool(set(NATIVE_BF16_FLAGS) & flags) and onednn_bf16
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


def compiler_status() -> str | None:
    """None when this process can build the compiled paths, else why not.

    torch's compiler imports triton, whose bundled LLVM crashes the process (a segmentation
    fault, not an exception) when mesa's ``libLLVM`` is already loaded, as it is once MuJoCo has
    rendered with EGL on llvmpipe; the other order is fine. So a process that renders imports the
    compiler first (:func:`preload_compiler`, the closed loop does it before its first scene)."""
    if "torch._dynamo" not in sys.modules:
        try:
            with open("/proc/self/maps") as f:
                llvm = any("libLLVM" in line for line in f)
        except OSError:
            llvm = False
        if llvm:
            return (
                "mesa's libLLVM is loaded (this process rendered before torch's compiler was imported; "
                "importing it now would crash): call obtrain.infer.preload_compiler() before rendering"
            )
    cxx = os.environ.get("CXX") or next((c for c in ("g++", "c++", "clang++") if shutil.which(c)), None)
    if cxx is None or shutil.which(cxx) is None:
        return "no C++ compiler for torch inductor (g++, c++, clang++ or $CXX)"
    return None


def preload_compiler() -> str | None:
    """Imports torch's compiler now (call it before anything renders); returns
    :func:`compiler_status` (None: the compiled paths can be built)."""
    status = compiler_status()
    if status is None:
        import torch._dynamo
        import torch._inductor.config  # noqa: F401
    return status


class _PrenormalisedEncoder(Encoder):
    """A fast path's prepared copy: its input arrives normalised (:meth:`InferenceEncoder.preprocess`)."""

    def per_view(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.backbone(x)
        return out


@contextlib.contextmanager
def _compiled_call() -> Iterator[None]:
    """The inductor settings every call of a compiled path runs under (a new view count compiles
    there): freezing (weights folded and pre-packed), the current thread count baked into the
    generated kernels (and into the compile cache key), and room for one graph per view count,
    path and thread count in one process."""
    import torch._dynamo.config as dynamo_config
    import torch._inductor.config as inductor_config

    with (
        inductor_config.patch({"freezing": True, "cpp.threads": torch.get_num_threads()}),
        dynamo_config.patch(recompile_limit=256, accumulated_recompile_limit=4096),
    ):
        yield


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
        self.compiled = path in COMPILED
        self.channels_last = self.channels_last or self.compiled
        if path == REFERENCE:
            self.module: Encoder = encoder
        else:
            m = copy.deepcopy(encoder).eval()
            m.__class__ = _PrenormalisedEncoder
            m.backbone = fold_batchnorm(m.backbone)
            if path.startswith("bf16"):
                m.backbone = _Bf16Backbone(m.backbone)
            if self.channels_last:
                m = m.to(memory_format=torch.channels_last)
            if self.compiled:
                status = preload_compiler()
                if status is not None:
                    raise RuntimeError(status)
                m.backbone = torch.compile(m.backbone, dynamic=False)  # type: ignore[assignment]
            self.module = m
        self.module.eval()
        mean = encoder.in_mean.detach().float()
        std = encoder.in_std.detach().float()
        #: Per-channel (r, g, b, depth) divisor, mean and std of the preprocessing.
        self._scale = torch.tensor([255.0, 255.0, 255.0, 1.0]) if image else torch.ones(0)
        self._mean, self._std = mean, std
        self._rows: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    def preprocess(self, rgb: npt.NDArray[np.uint8], depth: npt.NDArray[np.float32]) -> torch.Tensor:
        """(1, V, 4, H, W) float observation of one view set: rgb (V, H, W, 3) u8, depth (V, H, W)
        metres; RGB in [0, 1] (``eager``) or already normalised by the encoder's
        ``in_mean``/``in_std`` (every other path; same fp32 operations, same values).
        Channels-last paths fill an NHWC buffer (the rendered layout) and hand the encoder its
        NCHW view, so no permute copy is made; the normalisation then runs on rows of W x 4
        values."""
        if self.channels_last:
            v, h, w = depth.shape
            buf = torch.empty((v, h, w, 4), dtype=torch.float32)
            buf[..., :3] = torch.from_numpy(np.ascontiguousarray(rgb))
            buf[..., 3] = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))
            scale, mean, std = self._row_constants(w)
            rows = buf.view(v * h, w * 4)
            rows.div_(scale).sub_(mean).div_(std)
            return buf.permute(0, 3, 1, 2)[None]
        x = torch.from_numpy(np.ascontiguousarray(rgb)).float().div_(255.0).permute(0, 3, 1, 2)
        d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[:, None]
        obs = torch.cat([x, d], dim=1)
        if self.path != REFERENCE:
            obs = (obs - self._mean[None, :, None, None]) / self._std[None, :, None, None]
        return obs[None]

    def _row_constants(self, w: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(W * 4,) divisor, mean and std rows of an NHWC image row."""
        if w not in self._rows:
            self._rows[w] = (self._scale.repeat(w), self._mean.repeat(w), self._std.repeat(w))
        return self._rows[w]

    def __call__(
        self, obs: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, logvar), each (B, d) fp32, as :meth:`Encoder.forward` (inference mode) on the
        output of :meth:`preprocess`."""
        if self.path != REFERENCE and mask is not None and bool(mask.all()):
            mask = None  # every view selected: the plain mean, no gather
        ctx = _compiled_call() if self.compiled else contextlib.nullcontext()
        with torch.inference_mode(), ctx:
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
    failures: dict[str, str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Preprocess + encode of one ``views``-view set on each path, interleaved round-robin
    (so load from other processes hits all paths alike) after ``warmup`` calls each.

    Stops after ``reps`` rounds or once ``budget_s`` has passed (at least 3 rounds). Returns per
    path ``{"n", "preprocess_ms", "encode_ms", "total_ms"}`` (medians) and the raw totals
    (``samples_ms``). ``extra(path, mu, logvar)`` runs after each timed encode, untimed here
    (the cycle benchmark times its IPC through it). A compiled path whose compilation fails
    (no C++ compiler, an inductor error) is left out and its error kept in ``failures``."""
    rgb, depth = synthetic_views(encoder.input_shape, views)
    cams = list(range(views))
    from obtrain.encoder import view_set_mask

    mask = view_set_mask([cams])
    prepared = prepared if prepared is not None else {}
    ok: list[str] = []
    for p in paths:
        try:
            if p not in prepared:
                prepared[p] = InferenceEncoder(encoder, p)
            for _ in range(warmup):
                prepared[p](prepared[p].preprocess(rgb, depth), mask)
        except Exception as e:
            if p not in COMPILED:
                raise
            prepared.pop(p, None)
            if failures is not None:
                failures[p] = f"{type(e).__name__}: {str(e).strip().splitlines()[0][:200] if str(e) else ''}"
            continue
        ok.append(p)
    paths = ok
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
    unavailable: dict[str, str] = field(default_factory=dict)
    """Compiled paths left out of the measurement, with the error of their compilation."""

    def path_for(self, views: int) -> str:
        """The path for a ``views``-view set: its own, or for a count that was not measured the
        nearest measured count's (ties: the smaller), uncompiled (a compiled path's graphs are
        built at start for the measured counts only, so no frame waits for a compilation)."""
        if views in self.by_views:
            return self.by_views[views]
        n = min(self.by_views, key=lambda k: (abs(k - views), k))
        return self.by_views[n].removesuffix("-compiled")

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
            "unavailable": dict(self.unavailable),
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
    failures: dict[str, str] = {}
    for n in counts:
        res = measure_paths(
            encoder, paths, n, reps=reps, budget_s=budget_s, prepared=prepared, failures=failures
        )
        paths = [p for p in paths if p not in failures]
        measured[n] = {p: {k: v for k, v in r.items() if k != "samples_ms"} for p, r in res.items()}
        by_views[n] = pick({p: float(r["total_ms"]) for p, r in res.items()})
    return PathChoice("auto", by_views, threads, cpu, measured, time.perf_counter() - t0, failures)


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
        # Compiled paths build their graph for every chosen view count now, not at a frame.
        for n, p in choice.by_views.items():
            if p in COMPILED and len(encoder.input_shape) == 3:
                from obtrain.encoder import view_set_mask

                ie = self._prepared[p]
                rgb, depth = synthetic_views(encoder.input_shape, n)
                ie(ie.preprocess(rgb, depth), view_set_mask([list(range(n))]))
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
    "COMPILED",
    "FP32_ATOL",
    "PATHS",
    "REFERENCE",
    "InferenceEncoder",
    "PathChoice",
    "SensorEncoder",
    "allowed_paths",
    "choose_paths",
    "compiler_status",
    "cpu_info",
    "fold_batchnorm",
    "measure_paths",
    "pick",
    "preload_compiler",
    "synthetic_views",
    "tolerance",
    "torch_threads",
]
