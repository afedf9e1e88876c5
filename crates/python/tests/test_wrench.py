"""Tests of outcome_bottleneck.wrench: conversions, typed errors, and the
accuracy of the support-function epsilon against scipy's exact inradius."""

from __future__ import annotations

import importlib.util
import math
import multiprocessing
import pathlib
import sys
from types import ModuleType

import numpy as np
import numpy.typing as npt
import pytest

from outcome_bottleneck import wrench

REPO = pathlib.Path(__file__).resolve().parents[3]


def _bench() -> ModuleType:
    """The benchmark script holds the random-grasp generator and the qhull reference."""
    path = REPO / "bench" / "wrench_vs_python.py"
    spec = importlib.util.spec_from_file_location("wrench_vs_python", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["wrench_vs_python"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def gripper() -> wrench.Gripper:
    return wrench.Gripper.load(REPO / "configs" / "gripper.toml")


def state(
    e: tuple[float, float, float] = (0.03, 0.02, 0.05),
    mu: float = 0.5,
    m: float = 0.3,
    c: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> npt.NDArray[np.float64]:
    return np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *np.log(e), math.log(mu), math.log(m), *c])


SIDE = np.array([0.0, 0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.075])


def test_gripper_config(gripper: wrench.Gripper, tmp_path: pathlib.Path) -> None:
    d = gripper.to_dict()
    assert d["max_opening_m"] == 0.08 and d["patch_rows"] == 3 and d["max_grip_force_n"] == 20.0
    text = (REPO / "configs" / "gripper.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("pad_half_width_m = 0.011", "pad_half_width_m = -1.0"))
    with pytest.raises(wrench.InvalidConfigError, match=r"bad\.toml.*gripper\.pad_half_width_m"):
        wrench.Gripper.load(bad)
    with pytest.raises(wrench.ConfigReadError):
        wrench.Gripper.load(tmp_path / "missing.toml")
    assert issubclass(wrench.InvalidConfigError, wrench.WrenchError)
    assert issubclass(wrench.WrenchError, ValueError)


def test_fit_obb_box_corners() -> None:
    e = np.array([0.05, 0.02, 0.035])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * e
    c, s = math.cos(0.4), math.sin(0.4)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pts = corners @ rot.T + np.array([0.1, 0.2, 0.3])
    for method in ("best", "pca", "refined"):
        box = wrench.fit_obb(pts, method)
        assert box["volume"] == pytest.approx(8 * e.prod(), rel=1e-9)
        np.testing.assert_allclose(box["center"], [0.1, 0.2, 0.3], atol=1e-12)
        np.testing.assert_allclose(np.sort(box["half_extents"]), np.sort(e), rtol=1e-9)
        r = box["rotation"]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        local = (pts - box["center"]) @ r
        assert np.all(np.abs(local) <= box["half_extents"] + 1e-12)
    with pytest.raises(wrench.EmptyPointSetError):
        wrench.fit_obb(np.zeros((0, 3)))
    with pytest.raises(wrench.NonFinitePointError):
        wrench.fit_obb(np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(wrench.ShapeMismatchError):
        wrench.fit_obb(np.zeros((4, 2)))


def test_evaluate_batch_labels_and_misses(gripper: wrench.Gripper) -> None:
    x = state()
    far = SIDE.copy()
    far[0] = 1.0
    states = np.stack([x, x])
    actions = np.stack([np.stack([SIDE, far, SIDE]), np.stack([far, SIDE, SIDE])])
    out = wrench.evaluate(states, actions, gripper)
    assert out["margin"].shape == (2, 3)
    assert out["margin"][0, 0] > 0.05 and bool(out["success"][0, 0])
    assert out["slip_m"][0, 0] == 0.0
    assert math.isnan(out["margin"][0, 1]) and out["miss"][0, 1] in (1, 2)
    assert wrench.MISS_CODES[int(out["miss"][0, 1])].startswith("no_contact")
    assert out["margin"][1, 1] == out["margin"][0, 0]
    flat = wrench.evaluate(states, np.stack([SIDE, SIDE]).astype(np.float32), gripper)
    assert flat["margin"].shape == (2,)
    heavy = state(m=40.0)
    h = wrench.evaluate(heavy[None], SIDE[None], gripper)
    assert h["margin"][0] == pytest.approx(out["margin"][0, 0], abs=1e-12)
    assert not h["success"][0] and 0 < h["slip_m"][0] <= gripper.to_dict()["lift_height_m"]


def test_two_jaw_not_degenerate(gripper: wrench.Gripper) -> None:
    """Regression two_jaw_not_degenerate, through the bindings (paper section
    "A Two-Tier Physics Stack that Measures the Reconstruction Gap"): patch
    contacts give epsilon > 0; one hard point per jaw cannot resist torsion."""
    x = state()[None]
    patch = wrench.evaluate(x, SIDE[None], gripper)["margin"][0]
    point = wrench.evaluate(x, SIDE[None], gripper.with_patch(1, 1))["margin"][0]
    assert patch > 0.05
    assert point <= 1e-12


def test_contacts_and_wrenches(gripper: wrench.Gripper) -> None:
    c = wrench.contacts(state(), SIDE, gripper)
    assert c["miss"] == 0
    k = len(c["weights"])
    assert k == 8  # flat faces: the 4 corners of each 3x3 patch
    np.testing.assert_allclose(np.abs(c["normals"][:, 0]), 1.0)
    np.testing.assert_allclose(np.abs(c["points"][:, 0]), 0.03)
    w, code = wrench.wrenches(state(), SIDE, gripper)
    assert code == 0 and w.shape == (8 * k, 6)
    eps = float(wrench.epsilon_of_wrenches(w))
    assert eps == pytest.approx(wrench.evaluate(state()[None], SIDE[None], gripper)["margin"][0])
    batch = wrench.epsilon_of_wrenches(np.stack([w, w]))
    np.testing.assert_allclose(np.asarray(batch), [eps, eps])
    d = wrench.directions()
    assert d.shape == (wrench.N_DIRECTIONS, 6)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)


def test_bad_input_is_typed(gripper: wrench.Gripper) -> None:
    x = state()
    for i, exc in ((3, wrench.NonFiniteStateError),):
        xb = x.copy()
        xb[i] = np.nan
        with pytest.raises(exc):
            wrench.evaluate(xb[None], SIDE[None], gripper)
    ab = SIDE.copy()
    ab[2] = np.inf
    with pytest.raises(wrench.NonFiniteActionError):
        wrench.evaluate(x[None], ab[None], gripper)
    ab = SIDE.copy()
    ab[6] = -0.01
    with pytest.raises(wrench.NegativeWidthError):
        wrench.evaluate(x[None], ab[None], gripper)
    ab[6] = 0.5
    with pytest.raises(wrench.WidthAboveMaximumError):
        wrench.evaluate(x[None], ab[None], gripper)
    xb = x.copy()
    xb[6] = 1000.0
    with pytest.raises(wrench.NonPositiveExtentError):
        wrench.evaluate(xb[None], SIDE[None], gripper)
    xb = x.copy()
    xb[9] = -1000.0
    with pytest.raises(wrench.NonPositiveFrictionError):
        wrench.evaluate(xb[None], SIDE[None], gripper)
    with pytest.raises(wrench.ShapeMismatchError):
        wrench.evaluate(x[None], SIDE[None, None, :6], gripper)
    with pytest.raises(TypeError):
        wrench.evaluate(x[None].astype(np.int64), SIDE[None], gripper)  # type: ignore[arg-type]


def test_identifiability_with_python_callable() -> None:
    """A Python probe map runs through the one Rust J_N / rank / kernel."""
    a = np.array([[1.0, 2.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    x = np.array([0.3, -2.0, 5.0, 1.0])
    res = wrench.identifiability(lambda v: a @ v, x)
    np.testing.assert_allclose(res["jacobian"], a, atol=1e-8)
    assert res["rank"] == 2 and res["kernel"].shape == (4, 2)
    expected = np.array([[2.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]).T
    assert np.all(wrench.principal_angles(res["kernel"], expected) < 1e-7)
    rk = wrench.rank_kernel(a)
    assert rk["rank"] == 2
    # Nonlinear: f = (x0^2 + x1^2) is blind to rotations about the origin.
    j = wrench.jacobian(lambda v: [v[0] ** 2 + v[1] ** 2], np.array([0.6, 0.8]))
    np.testing.assert_allclose(j, [[1.2, 1.6]], atol=1e-8)
    ang = wrench.principal_angles(wrench.rank_kernel(j)["kernel"], np.array([[-0.8], [0.6]]))
    assert ang[0] < 1e-8

    class Boom(RuntimeError):
        pass

    def bad(v: npt.NDArray[np.float64]) -> list[float]:
        raise Boom("probe failed")

    with pytest.raises(Boom):
        wrench.jacobian(bad, x)
    with pytest.raises(wrench.NonFiniteProbeOutputError):
        wrench.jacobian(lambda v: [np.nan], x)
    with pytest.raises(wrench.InvalidOptionError):
        wrench.jacobian(lambda v: v, x, relative_step=0.0)
    with pytest.raises(wrench.InvalidOptionError):
        wrench.rank_kernel(a, relative_tolerance=0.0)


def test_analytic_probe_map(gripper: wrench.Gripper) -> None:
    probes = np.stack([SIDE, SIDE + np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0])])
    pm = wrench.AnalyticProbeMap(gripper, probes)
    x = state(c=(0.004, 0.0, 0.0))
    phi = pm(x)
    assert phi.shape == (6,)
    assert phi.tolist() == pm(np.stack([x, x]))[1].tolist()
    res = wrench.identifiability(pm, x)
    assert res["jacobian"].shape == (6, 14)
    # Translation along the closing axis (world x here) is in the kernel.
    tx = np.zeros((14, 1))
    tx[0] = 1.0
    assert wrench.principal_angles(res["kernel"], tx)[0] < 1e-6
    # Same numbers from a Python callable wrapping the same map.
    res2 = wrench.identifiability(lambda v: pm(v), x)
    np.testing.assert_array_equal(res["jacobian"], res2["jacobian"])


def _exact_batch(args: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]) -> list[float]:
    states, actions = args
    bench = _bench()
    g = wrench.Gripper.load(REPO / "configs" / "gripper.toml")
    out = []
    for x, a in zip(states, actions, strict=True):
        w, code = wrench.wrenches(x, a, g)
        out.append(bench.exact_inradius(w) if code == 0 else math.nan)
    return out


def test_accuracy_against_exact_inradius(gripper: wrench.Gripper) -> None:
    """10,000 random grasps: the support-function epsilon against qhull's
    exact 6-D inradius of the same wrenches. It is an upper bound where the
    origin is inside, positive wherever the exact value is, and its error
    quantiles are bounded at the values measured in docs/wrench.md."""
    bench = _bench()
    states, actions = bench.random_grasps(10_000, seed=11)
    eps = wrench.evaluate(states, actions, gripper)["margin"]
    touching = np.isfinite(eps)
    assert touching.mean() > 0.8
    chunks = [(states[i::2], actions[i::2]) for i in range(2)]
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        parts = pool.map(_exact_batch, chunks)
    exact = np.empty(len(eps))
    for i, part in enumerate(parts):
        exact[i::2] = part
    assert np.array_equal(np.isfinite(exact), touching)
    scale = np.full(len(eps), np.nan)
    for j in np.flatnonzero(touching):
        scale[j] = np.linalg.norm(wrench.wrenches(states[j], actions[j], gripper)[0], axis=1).max()
    pos = touching & (exact > 1e-9)
    assert pos.sum() > 4000
    assert np.all(eps[pos] >= exact[pos] - 1e-9), "a subset of directions cannot undercut the inradius"
    assert np.all(eps[pos] > 0)
    rel = (eps[pos] - exact[pos]) / exact[pos]
    scaled = (eps[pos] - exact[pos]) / scale[pos]
    r50, r90, r99 = np.quantile(rel, [0.5, 0.9, 0.99])
    s50, s90, s99 = np.quantile(scaled, [0.5, 0.9, 0.99])
    neg = touching & (exact < -1e-9)
    neg_caught = float(np.mean(eps[neg] < 0))
    print(
        f"n+ {pos.sum()} rel p50 {r50:.3f} p90 {r90:.3f} p99 {r99:.3f}; "
        f"scaled p50 {s50:.4f} p90 {s90:.4f} p99 {s99:.4f}; "
        f"n- {neg.sum()} negative epsilon on {neg_caught:.3f}"
    )
    assert r50 < 8.0 and r90 < 50.0 and r99 < 700.0
    assert s50 < 0.1 and s90 < 0.2 and s99 < 0.25
    assert neg_caught > 0.25
