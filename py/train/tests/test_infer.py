"""The encoder's inference path (obtrain.infer, issue 20): every path equals the eager fp32
encoder within its documented tolerance, the choice rule, and what is recorded. No test
asserts a time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from obtrain.config import ModelConfig
from obtrain.encoder import POINT_LOGVAR, Encoder, load_encoder, view_set_mask
from obtrain.infer import (
    BF16_ATOL,
    COMPILED,
    FP32_ATOL,
    PATHS,
    REFERENCE,
    InferenceEncoder,
    PathChoice,
    SensorEncoder,
    allowed_paths,
    choose_paths,
    cpu_info,
    fold_batchnorm,
    pick,
    synthetic_views,
    tolerance,
)

FIXTURE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "bundle-tiny"

AVX2_ONLY = "model name\t: AMD EPYC\nflags\t\t: fpu sse2 avx avx2 fma\n"
AMX = "model name\t: Intel Xeon\nflags\t\t: avx2 fma avx512f avx512_bf16 amx_tile amx_bf16\n"


def _resnet(seed: int = 0) -> Encoder:
    """A seeded ResNet-18 encoder with non-trivial batch-norm statistics (so folding matters)."""
    torch.manual_seed(seed)
    enc = Encoder(ModelConfig(encoder="resnet18", latent_dim=16, features=32), (4, 64, 64)).eval()
    gen = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for m in enc.modules():
            if isinstance(m, nn.BatchNorm2d):
                n = m.num_features
                m.running_mean.copy_(0.2 * torch.rand(n, generator=gen) - 0.1)
                m.running_var.copy_(0.5 + 1.5 * torch.rand(n, generator=gen))
                m.weight.copy_(0.5 + torch.rand(n, generator=gen))
                m.bias.copy_(0.2 * torch.rand(n, generator=gen) - 0.1)
    return enc


def _latents(ie: InferenceEncoder, views: int, cams: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    rgb, depth = synthetic_views(ie.reference.input_shape, views, seed=views)
    return ie(ie.preprocess(rgb, depth), view_set_mask([cams]))


@pytest.fixture(scope="module")
def fixture_encoder() -> Encoder:
    return load_encoder(FIXTURE)


@pytest.fixture(scope="module")
def prepared(fixture_encoder: Encoder) -> dict[str, InferenceEncoder]:
    """One prepared encoder per path, shared (a compiled path compiles once per view count)."""
    return {p: InferenceEncoder(fixture_encoder, p) for p in PATHS}


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("cams", [[0], [0, 5], [0, 3, 0], list(range(8))])
def test_fast_paths_equal_fp32_within_tolerance(
    prepared: dict[str, InferenceEncoder], path: str, cams: list[int]
) -> None:
    # The fixture bundle's small CNN; [0, 3, 0] repeats a camera (fused once, view_set_mask).
    mu0, lv0 = _latents(prepared[REFERENCE], len(cams), cams)
    mu, lv = _latents(prepared[path], len(cams), cams)
    assert mu.dtype == lv.dtype == torch.float32 and mu.shape == mu0.shape == (1, 64)
    tol = tolerance(path)
    assert float((mu - mu0).abs().max()) <= tol
    assert float((lv - lv0).abs().max()) <= tol
    if path != REFERENCE:
        assert tol == (BF16_ATOL if path.startswith("bf16") else FP32_ATOL)


@pytest.mark.parametrize("views", [1, 3])
def test_resnet18_paths_equal_fp32_within_tolerance(views: int) -> None:
    enc = _resnet()
    ref = InferenceEncoder(enc, REFERENCE)
    cams = list(range(views))
    mu0, lv0 = _latents(ref, views, cams)
    for path in PATHS[1:]:
        if path in COMPILED and views > 1:
            continue  # compiling ResNet-18 is the slow part: once, at one view
        mu, lv = _latents(InferenceEncoder(enc, path), views, cams)
        err = max(float((mu - mu0).abs().max()), float((lv - lv0).abs().max()))
        assert err <= tolerance(path), (path, err)


def test_eager_is_the_encoder_bit_for_bit(fixture_encoder: Encoder) -> None:
    # eager = what the closed loop ran before: Encoder.forward on the NCHW input.
    ie = InferenceEncoder(fixture_encoder, "eager")
    assert ie.module is fixture_encoder
    rgb, depth = synthetic_views(fixture_encoder.input_shape, 2, seed=4)
    x = torch.from_numpy(rgb).float().div(255.0).permute(0, 3, 1, 2)
    obs = torch.cat([x, torch.from_numpy(depth)[:, None]], dim=1)[None]
    mask = view_set_mask([[0, 1]])
    with torch.no_grad():
        mu0, lv0 = fixture_encoder(obs, mask)
    mu, lv = ie(ie.preprocess(rgb, depth), mask)
    assert torch.equal(mu, mu0) and torch.equal(lv, lv0)


def test_preprocess_layouts_hold_the_same_values(fixture_encoder: Encoder) -> None:
    # Every fast path normalises in the preprocessing with the encoder's own fp32 operations,
    # so its input equals what the encoder computes from eager's input, bit for bit.
    rgb, depth = synthetic_views(fixture_encoder.input_shape, 3, seed=7)
    raw = InferenceEncoder(fixture_encoder, "eager").preprocess(rgb, depth)
    np.testing.assert_array_equal(raw[0, :, 3].numpy(), depth)
    mean, std = fixture_encoder.in_mean, fixture_encoder.in_std
    expected = (raw - mean[None, None, :, None, None]) / std[None, None, :, None, None]
    a = InferenceEncoder(fixture_encoder, "fp32").preprocess(rgb, depth)
    b = InferenceEncoder(fixture_encoder, "fp32-cl").preprocess(rgb, depth)
    assert a.shape == b.shape == (1, 3, 4, 96, 96)
    assert torch.equal(a, expected) and torch.equal(b, expected)
    assert a.is_contiguous()
    assert b[0].is_contiguous(memory_format=torch.channels_last)


def test_prepared_paths_leave_the_encoder_alone() -> None:
    enc = _resnet()
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    for path in PATHS[1:]:
        InferenceEncoder(enc, path)
    after = enc.state_dict()
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert all(p.is_contiguous() for p in enc.parameters())
    assert any(isinstance(m, nn.BatchNorm2d) for m in enc.modules())


def test_fold_batchnorm_removes_every_batchnorm() -> None:
    enc = _resnet()
    folded = fold_batchnorm(enc.backbone)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
    x = torch.rand(2, 4, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(folded(x), enc.backbone(x), rtol=0, atol=FP32_ATOL)
    # The small CNN has no batch norm: a plain copy.
    small = Encoder(ModelConfig(encoder="small_cnn", latent_dim=8, features=16), (4, 32, 32))
    copy = fold_batchnorm(small.backbone)
    assert copy is not small.backbone and type(copy) is type(small.backbone)


def test_point_estimate_logvar(fixture_encoder: Encoder) -> None:
    enc = load_encoder(FIXTURE)
    enc.point_estimate = True
    for path in ("eager", "fp32-cl"):
        _, lv = _latents(InferenceEncoder(enc, path), 1, [0])
        assert bool((lv == POINT_LOGVAR).all())


def test_vector_encoders_have_no_layout_paths() -> None:
    enc = Encoder(ModelConfig(encoder="mlp", latent_dim=8, features=16, mlp_hidden=(16,)), (12,))
    assert allowed_paths(enc, True) == ["eager", "fp32"]
    with pytest.raises(ValueError, match="needs an image encoder"):
        InferenceEncoder(enc, "fp32-cl")
    with pytest.raises(ValueError, match="not available"):
        # A native-bf16 CPU whatever this machine's oneDNN reports (an AVX2-only CI machine's says no).
        choose_paths(enc, [1], "bf16", cpu=cpu_info(AMX) | {"native_bf16": True})


def test_pick_prefers_exact_unless_bf16_is_clearly_faster() -> None:
    assert pick({"eager": 10.0, "fp32": 9.0, "fp32-cl": 8.0, "bf16": 9.5, "bf16-cl": 7.8}) == "fp32-cl"
    assert pick({"eager": 10.0, "fp32": 9.0, "fp32-cl": 8.0, "bf16": 9.5, "bf16-cl": 6.0}) == "bf16-cl"
    assert pick({"eager": 10.0, "fp32": 9.0}) == "fp32"
    assert pick({"fp32": 5.0, "fp32-cl": 5.0}) == "fp32"  # ties: the earlier path
    assert pick({"bf16": 1.0}) == "bf16"
    with pytest.raises(ValueError):
        pick({})


def test_cpu_info_reads_native_bf16() -> None:
    avx2 = cpu_info(AVX2_ONLY)
    assert avx2["cpu"] == "AMD EPYC" and avx2["native_bf16"] is False and avx2["amx"] is False
    assert avx2["isa_flags"] == ["avx2", "fma"]
    amx = cpu_info(AMX)
    assert amx["isa_flags"] == ["avx2", "fma", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16"]
    assert amx["native_bf16"] is amx["onednn_bf16"]
    here = cpu_info()
    assert {"torch_cpu_capability", "isa_flags", "native_bf16", "cpu"} <= here.keys()


def test_explicit_and_refused_paths(fixture_encoder: Encoder) -> None:
    c = choose_paths(fixture_encoder, [2, 1], "fp32-cl", cpu=cpu_info(AVX2_ONLY))
    assert c.by_views == {1: "fp32-cl", 2: "fp32-cl"} and c.measured == {}
    assert c.record()["rule"] == "explicit --encoder-path fp32-cl"
    with pytest.raises(ValueError, match="no native bf16"):
        choose_paths(fixture_encoder, [1], "bf16-cl", cpu=cpu_info(AVX2_ONLY))
    with pytest.raises(ValueError, match="unknown encoder path"):
        choose_paths(fixture_encoder, [1], "fp16")
    with pytest.raises(ValueError, match="view counts"):
        choose_paths(fixture_encoder, [0], "auto")


def test_auto_measures_every_allowed_path(fixture_encoder: Encoder) -> None:
    # Without native bf16 auto never picks (or measures) a bf16 path; the record says what ran.
    c = choose_paths(fixture_encoder, [1, 2], "auto", reps=3, budget_s=0.0, cpu=cpu_info(AVX2_ONLY))
    assert set(c.by_views) == {1, 2}
    for n in (1, 2):
        assert set(c.measured[n]) == {"eager", "fp32", "fp32-cl", "fp32-cl-compiled"}
        assert c.by_views[n] in c.measured[n]
        assert all(c.measured[n][p]["n"] == 3 for p in c.measured[n])
    rec = c.record()
    assert rec["mode"] == "auto" and set(rec["paths"]) == {"1", "2"} and rec["threads"] >= 1
    assert rec["cpu"]["native_bf16"] is False and "bf16" in rec["rule"]
    # With native bf16 the bf16 paths are measured too.
    c2 = choose_paths(
        fixture_encoder, [1], "auto", reps=3, budget_s=0.0, cpu=cpu_info(AMX) | {"native_bf16": True}
    )
    assert set(c2.measured[1]) == set(PATHS)


def test_path_for_an_unmeasured_view_count() -> None:
    c = PathChoice("auto", {1: "fp32", 2: "fp32-cl"}, 1, {})
    assert [c.path_for(n) for n in (1, 2, 3, 8)] == ["fp32", "fp32-cl", "fp32-cl", "fp32-cl"]
    c = PathChoice("auto", {2: "fp32", 4: "bf16-cl"}, 1, {})
    assert [c.path_for(n) for n in (1, 3, 5)] == ["fp32", "fp32", "bf16-cl"]
    # A compiled path has graphs for its measured counts only: elsewhere its uncompiled twin.
    c = PathChoice("auto", {1: "bf16-cl-compiled", 2: "fp32-cl-compiled"}, 1, {})
    assert [c.path_for(n) for n in (1, 2, 3)] == ["bf16-cl-compiled", "fp32-cl-compiled", "fp32-cl"]


def test_a_failing_compilation_is_left_out(fixture_encoder: Encoder, monkeypatch: pytest.MonkeyPatch) -> None:
    def no_compiler(*args: object, **kwargs: object) -> None:
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(torch, "compile", no_compiler)
    c = choose_paths(fixture_encoder, [1], "auto", reps=3, budget_s=0.0, cpu=cpu_info(AVX2_ONLY))
    assert set(c.measured[1]) == {"eager", "fp32", "fp32-cl"}
    assert c.unavailable == {"fp32-cl-compiled": "RuntimeError: no C++ compiler"}
    assert c.record()["unavailable"] == c.unavailable


def test_sensor_encoder_records_stages_and_path(fixture_encoder: Encoder) -> None:
    s = SensorEncoder.create(fixture_encoder, [1, 2], "fp32-cl")
    rgb, depth = synthetic_views(fixture_encoder.input_shape, 2, seed=1)
    mu, lv = s.encode(rgb, depth, view_set_mask([[0, 4]]))
    assert len(mu) == len(lv) == 64 and all(isinstance(x, float) for x in mu + lv)
    assert s.last_path == "fp32-cl" and s.last_preprocess_ms >= 0 and s.last_encode_ms >= 0
    ref = InferenceEncoder(fixture_encoder, REFERENCE)
    mu0, _ = ref(ref.preprocess(rgb, depth), view_set_mask([[0, 4]]))
    assert float(np.max(np.abs(np.array(mu) - mu0[0].numpy()))) <= FP32_ATOL
