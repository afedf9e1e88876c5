"""Cross-checks of ``outcome_bottleneck.conformal`` against an independent
pure-Python implementation written here (exact ranks with ``fractions.Fraction``
on the exact binary value of each float alpha)."""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from outcome_bottleneck import conformal as cf

# ---------------------------------------------------------------- reference


def ref_rank(n: int, alpha: float) -> int:
    """ceil((n+1)(1-alpha)) in exact rational arithmetic."""
    return math.ceil((n + 1) * (1 - Fraction(alpha)))


def ref_min_n(alpha: float) -> int:
    """ceil(1/alpha - 1), exact."""
    return math.ceil(1 / Fraction(alpha) - 1)


def ref_score(s: float, y: int) -> float:
    return 1.0 - s if y == 1 else s


def ref_q_hat(scores: list[float], alpha: float) -> float:
    k = ref_rank(len(scores), alpha)
    assert k <= len(scores)
    return sorted(scores)[k - 1]


def ref_q_at(sorted_scores: list[float], alpha_t: float) -> tuple[float, str]:
    """The fail-closed rule: alpha_t <= 0 or rank > n -> +inf, alpha_t >= 1 -> -inf."""
    if alpha_t <= 0:
        return math.inf, "full-set"
    if alpha_t >= 1:
        return -math.inf, "empty-set"
    k = ref_rank(len(sorted_scores), alpha_t)
    if k > len(sorted_scores):
        return math.inf, "full-set"
    return sorted_scores[k - 1], "order-statistic"


def ref_set(s: float, q: float) -> frozenset[int]:
    return frozenset(label for label, sc in ((1, 1.0 - s), (0, s)) if sc <= q)


def ref_singleton(s: float, q: float) -> bool:
    return ref_set(s, q) == frozenset({1})


def ref_scene_max(s_row: list[float], y_row: list[int]) -> float:
    failing = [v for v, y in zip(s_row, y_row, strict=True) if y == 0]
    return max(failing) if failing else -math.inf


def simulate(rng: np.random.Generator, n_scenes: int, n_cand: int) -> tuple[np.ndarray, np.ndarray]:
    u = rng.uniform(size=(n_scenes, 1))
    p = 0.5 * (u + rng.uniform(size=(n_scenes, n_cand)))
    y = (rng.uniform(size=p.shape) < p).astype(np.int64)
    return p, y


# ---------------------------------------------------------------- rank


def test_issue_examples() -> None:
    assert cf.conformal_rank(24, 0.44) == ref_rank(24, 0.44) == 14
    assert math.ceil(25 * (1 - 0.44)) == 15  # the float formula is one off
    assert cf.conformal_rank(19, 0.95) == ref_rank(19, 0.95) == 2
    assert cf.conformal_rank(35, 0.2) == 29
    assert cf.min_calibration_size(0.1) == 9
    assert cf.min_calibration_size(0.05) == 19


def test_rank_grid_exhaustive() -> None:
    for i in range(1, 200):
        alpha = i / 200
        need = ref_min_n(alpha)
        assert cf.min_calibration_size(alpha) == need
        for n in range(0, 2001, 7):
            if n < need:
                with pytest.raises(cf.CalibrationTooSmallError):
                    cf.conformal_rank(n, alpha)
            else:
                assert cf.conformal_rank(n, alpha) == ref_rank(n, alpha), (n, alpha)


@settings(max_examples=500, deadline=None)
@given(
    n=st.integers(min_value=0, max_value=2000),
    alpha=st.floats(min_value=1e-6, max_value=1.0, exclude_max=True),
)
def test_rank_matches_fraction(n: int, alpha: float) -> None:
    if n < ref_min_n(alpha):
        with pytest.raises(cf.CalibrationTooSmallError):
            cf.conformal_rank(n, alpha)
    else:
        assert cf.conformal_rank(n, alpha) == ref_rank(n, alpha)


# ---------------------------------------------------------------- calibration


def test_scores_and_q_hat() -> None:
    rng = np.random.default_rng(0)
    s, y = simulate(rng, 300, 1)
    got = cf.scores(s[:, 0], y[:, 0])
    want = [ref_score(float(a), int(b)) for a, b in zip(s[:, 0], y[:, 0], strict=True)]
    assert got.dtype == np.float64
    assert got.tolist() == want
    for alpha in (0.02, 0.1, 0.3, 0.77):
        cal = cf.Calibration.from_scores("one-per-scene", got, alpha)
        assert cal.q_hat == ref_q_hat(want, alpha)
        assert cal.rank == ref_rank(300, alpha)
        assert cal.scores.tolist() == sorted(want)
        assert cal.n == 300 and cal.alpha == alpha and not cal.descriptive


def test_float32_input_is_widened_exactly() -> None:
    s32 = np.array([[0.1, 0.7], [0.9, 0.3]], dtype=np.float32)
    y = np.array([[1, 0], [1, 1]], dtype=np.uint8)
    got = cf.scores(s32.ravel(), y.ravel())
    want = [ref_score(float(v), int(b)) for v, b in zip(s32.ravel(), y.ravel(), strict=True)]
    assert got.tolist() == want
    bools = y.astype(bool)
    assert cf.scores(s32.ravel(), bools.ravel()).tolist() == want


def test_one_per_scene_uses_its_choices() -> None:
    rng = np.random.default_rng(1)
    s, y = simulate(rng, 400, 8)
    choices = cf.one_per_scene_choices(400, 8, 42)
    assert choices.shape == (400,) and choices.min() >= 0 and choices.max() < 8
    assert np.array_equal(choices, cf.one_per_scene_choices(400, 8, 42))
    assert not np.array_equal(choices, cf.one_per_scene_choices(400, 8, 43))
    want = [ref_score(float(s[i, j]), int(y[i, j])) for i, j in enumerate(choices)]
    assert cf.unit_scores("one-per-scene", s, y, seed=42).tolist() == want
    cal = cf.Calibration.one_per_scene(s, y, 0.1, seed=42)
    assert cal.protocol == "one-per-scene" and cal.seed == 42
    assert cal.q_hat == ref_q_hat(want, 0.1)
    # The choice does not look at the outcomes.
    flipped = 1 - y
    assert np.array_equal(cf.one_per_scene_choices(400, 8, 42), choices)
    want_flipped = [ref_score(float(s[i, j]), int(flipped[i, j])) for i, j in enumerate(choices)]
    assert cf.unit_scores("one-per-scene", s, flipped, seed=42).tolist() == want_flipped


def test_all_pairs_is_descriptive() -> None:
    rng = np.random.default_rng(2)
    s, y = simulate(rng, 100, 8)
    cal = cf.Calibration.all_pairs(s, y, 0.1)
    want = [ref_score(float(a), int(b)) for a, b in zip(s.ravel(), y.ravel(), strict=True)]
    assert cal.descriptive and cal.protocol == "all-pairs" and cal.n == 800
    assert cal.q_hat == ref_q_hat(want, 0.1)


def test_selected_action_scores_and_rule() -> None:
    rng = np.random.default_rng(3)
    s, y = simulate(rng, 500, 8)
    want = [ref_scene_max(list(map(float, r)), list(map(int, lab))) for r, lab in zip(s, y, strict=True)]
    got = cf.unit_scores("selected-action", s, y)
    assert got.tolist() == want
    cal = cf.Calibration.selected_action(s, y, 0.1)
    assert cal.q_hat == ref_q_hat(want, 0.1)
    f = cal.filter()
    assert f.rule == "above-threshold"
    cand = np.array([0.1, cal.q_hat, np.nextafter(cal.q_hat, 2.0), 0.999])
    assert f.filter(cand).tolist() == [i for i, v in enumerate(cand) if v > cal.q_hat]


def test_prediction_sets_and_singleton_filter() -> None:
    rng = np.random.default_rng(4)
    s, y = simulate(rng, 200, 1)
    cal = cf.Calibration.one_per_scene(s, y, 0.2, seed=5)
    f = cal.filter()
    q = cal.q_hat
    grid = np.linspace(0.0, 1.0, 1001)
    for v in grid:
        assert f.prediction_set(float(v)) == ref_set(float(v), q)
        assert f.accepts(float(v)) == ref_singleton(float(v), q)
    assert f.accept_mask(grid).tolist() == [ref_singleton(float(v), q) for v in grid]
    assert f.filter(grid).tolist() == [i for i, v in enumerate(grid) if ref_singleton(float(v), q)]


def test_paper_band_q_068() -> None:
    cal = cf.Calibration.from_scores("one-per-scene", [0.05 * i for i in range(1, 10)] + [0.68], 0.1)
    f = cal.filter()
    assert f.q_hat == 0.68
    assert 1 - 0.5 <= f.q_hat  # the upper test alone would admit a coin flip
    assert f.prediction_set(0.5) == frozenset({0, 1})
    assert not f.accepts(0.5)
    assert f.filter([0.5, 0.69, 0.95]).tolist() == [1, 2]


def test_levels_fail_closed() -> None:
    rng = np.random.default_rng(5)
    s, y = simulate(rng, 100, 1)
    cal = cf.Calibration.one_per_scene(s, y, 0.1, seed=1)
    sc = sorted(cal.scores.tolist())
    for alpha_t in (-0.5, 0.0, 0.004, 0.009, 0.0099, 0.01, 0.05, 0.5, 0.999, 1.0, 1.3):
        f = cal.filter(alpha_t)
        q, regime = ref_q_at(sc, alpha_t)
        assert (f.q_hat, f.regime) == (q, regime), alpha_t
        if regime != "order-statistic":
            assert f.filter(np.linspace(0, 1, 11)).tolist() == []


# ---------------------------------------------------------------- ACI


def test_aci_matches_reference_recursion() -> None:
    rng = np.random.default_rng(6)
    s, y = simulate(rng, 300, 1)
    cal = cf.Calibration.one_per_scene(s, y, 0.1, seed=2)
    sc = sorted(cal.scores.tolist())
    gamma, target = 0.03, 0.1
    aci = cf.Aci(cal, gamma)
    alpha_t = target
    n_err = 0
    ts, ty = simulate(rng, 3000, 1)
    ty[1000:2000] = 1 - ty[1000:2000]  # a drift: the labels flip for a while
    for t, (sv, yv) in enumerate(zip(ts[:, 0], ty[:, 0], strict=True), start=1):
        q, regime = ref_q_at(sc, alpha_t)
        err = ref_score(float(sv), int(yv)) > q
        n_err += err
        nxt = alpha_t + gamma * (target - (1.0 if err else 0.0))
        step = aci.observe_pair(float(sv), int(yv))
        assert step["t"] == t
        assert step["alpha_t"] == alpha_t
        assert step["q_hat"] == q and step["regime"] == regime
        assert step["err"] == err
        assert step["alpha_next"] == nxt and not step["projected"]
        assert step["mean_err"] == n_err / t
        alpha_t = nxt
    # The anchoring identity, with the reference's own numbers.
    assert abs(n_err / 3000 - target - (target - alpha_t) / (gamma * 3000)) < 1e-9
    state = aci.state()
    assert state["t"] == 3000 and state["n_err"] == n_err and state["alpha_t"] == alpha_t


def test_aci_projection() -> None:
    cal = cf.Calibration.from_scores("one-per-scene", np.linspace(0, 1, 50), 0.1)
    aci = cf.Aci(cal, 0.05, projection=(0.05, 0.3))
    steps = [aci.update(True) for _ in range(5)]
    assert steps[1]["projected"] and steps[1]["alpha_next"] == 0.05
    assert all(0.05 <= st_["alpha_next"] <= 0.3 for st_ in steps)
    with pytest.raises(cf.InvalidProjectionError):
        cf.Aci(cal, 0.05, projection=(0.3, 0.05))


# ---------------------------------------------------------------- diagnostics


def ref_worst_window(c: list[bool], w: int) -> tuple[float, int]:
    best = min(range(len(c) - w + 1), key=lambda i: (sum(c[i : i + w]), i))
    return sum(c[best : best + w]) / w, best


def test_diagnostics_match_reference() -> None:
    rng = np.random.default_rng(7)
    c = rng.uniform(size=997) < 0.85
    cl = [bool(v) for v in c]
    assert cf.marginal_coverage(c) == sum(cl) / len(cl)
    for w in (1, 10, 50, 997):
        worst, start = cf.worst_window_coverage(c, w)
        rw, rs = ref_worst_window(cl, w)
        assert (worst, start) == (rw, rs)
    seg = cf.segment_coverage(c, 100)
    per = [sum(cl[i : i + 100]) / 100 for i in range(0, 900, 100)]
    assert seg["per_segment"].tolist() == per
    mean = sum(per) / len(per)
    assert abs(seg["mean"] - mean) < 1e-12
    assert abs(seg["std"] - math.sqrt(sum((p - mean) ** 2 for p in per) / len(per))) < 1e-12
    assert seg["dropped"] == 97
    with pytest.raises(cf.InvalidWindowError):
        cf.worst_window_coverage(c, 0)
    with pytest.raises(cf.EmptyInputError):
        cf.marginal_coverage(np.zeros(0, dtype=bool))


def test_evaluate_matches_reference() -> None:
    rng = np.random.default_rng(8)
    s, y = simulate(rng, 400, 8)
    cal = cf.Calibration.one_per_scene(s, y, 0.2, seed=3)
    ts, ty = simulate(rng, 1000, 8)
    for c in (cal, cf.Calibration.selected_action(s, y, 0.2)):
        f = c.filter()
        r = cf.evaluate(f, ts, ty)
        q = c.q_hat
        singleton = c.protocol == "one-per-scene"
        acc = [[ref_singleton(float(v), q) if singleton else float(v) > q for v in row] for row in ts]
        n_acc = sum(map(sum, acc))
        ok = sum(int(ty[i, j]) for i in range(1000) for j in range(8) if acc[i][j])
        cov = sum(int(ty[i, j]) in ref_set(float(ts[i, j]), q) for i in range(1000) for j in range(8))
        bad = sum(any(acc[i][j] and ty[i, j] == 0 for j in range(8)) for i in range(1000))
        assert r["n_scenes"] == 1000 and r["n_pairs"] == 8000
        assert r["n_accepted"] == n_acc
        assert r["pair_coverage"] == cov / 8000
        assert r["singleton_precision"] == (ok / n_acc if n_acc else None)
        assert r["abstention_rate"] == sum(not any(row) for row in acc) / 1000
        assert r["retained_fraction"] == n_acc / 8000
        assert r["accepted_failure_rate"] == bad / 1000


def test_selected_action_guarantee_empirically() -> None:
    rng = np.random.default_rng(9)
    alpha, fails = 0.1, []
    for _ in range(40):
        s, y = simulate(rng, 300, 8)
        cal = cf.Calibration.selected_action(s, y, alpha)
        ts, ty = simulate(rng, 2000, 8)
        fails.append(cf.evaluate(cal.filter(), ts, ty)["accepted_failure_rate"])
    # Mean over draws of P(some accepted candidate fails); standard error ~0.003.
    assert float(np.mean(fails)) <= alpha + 0.01


# ---------------------------------------------------------------- calibration.json


def test_calibration_json_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(10)
    s, y = simulate(rng, 200, 4)
    y[:50] = 1  # scenes without a failure: selected-action score -inf
    for cal in (
        cf.Calibration.one_per_scene(s, y, 0.1, seed=9),
        cf.Calibration.selected_action(s, y, 0.1).with_bundle_hash("sha256:beef"),
    ):
        path = tmp_path / f"{cal.protocol}.json"
        cal.write(path)
        doc = json.loads(path.read_text())
        assert set(doc) >= {"alpha", "protocol", "n", "scores", "bundle_hash"}
        assert doc["alpha"] == 0.1 and doc["protocol"] == cal.protocol and doc["n"] == 200
        values = [-math.inf if v == "-inf" else v for v in doc["scores"]]
        assert values == sorted(values) == cal.scores.tolist()
        back = cf.Calibration.read(path)
        assert back == cal
        assert back.bundle_hash == cal.bundle_hash
    with pytest.raises(cf.CalibrationFieldError, match=r"calibration\.json: field `scores\[1\]`"):
        cf.Calibration.from_json(
            '{"alpha": 0.5, "protocol": "all-pairs", "n": 2, "scores": [0.5, 0.1]}',
            "bundle/calibration.json",
        )
    with pytest.raises(cf.CalibrationIoError):
        cf.Calibration.read(tmp_path / "missing.json")
    with pytest.raises(cf.CalibrationJsonError):
        cf.Calibration.from_json("{oops")


# ---------------------------------------------------------------- errors


def test_exception_hierarchy() -> None:
    names = [n for n in cf.__all__ if n.endswith("Error") and n != "ConformalError"]
    assert len(names) == 18  # 16, + UnknownProtocolError and MissingSeedError (issue 17)
    for name in names:
        cls = getattr(cf, name)
        assert issubclass(cls, cf.ConformalError) and issubclass(cls, ValueError)
    assert issubclass(cf.ConformalError, ValueError)


def test_bad_inputs_raise_typed_errors() -> None:
    good_s = np.array([[0.2, 0.9], [0.4, 0.6]])
    good_y = np.array([[0, 1], [1, 0]])
    with pytest.raises(cf.NonFiniteScoreError):
        cf.Calibration.all_pairs(np.array([[0.2, np.nan], [0.4, 0.6]]), good_y, 0.4)
    with pytest.raises(cf.NonFiniteScoreError):
        cf.scores(np.array([np.inf]), np.array([1]))
    with pytest.raises(cf.ScoreOutOfRangeError):
        cf.scores(np.array([1.2]), np.array([1]))
    with pytest.raises(cf.InvalidLabelError):
        cf.Calibration.all_pairs(good_s, np.array([[0, 2], [1, 0]]), 0.4)
    with pytest.raises(cf.InvalidLabelError):
        cf.scores(np.array([0.5]), np.array([-1]))
    for alpha in (0.0, 1.0, -0.1, 1.5, math.nan):
        with pytest.raises(cf.InvalidAlphaError):
            cf.Calibration.all_pairs(good_s, good_y, alpha)
    cal = cf.Calibration.from_scores("one-per-scene", np.linspace(0, 1, 30), 0.1)
    for gamma in (0.0, -1.0, math.inf):
        with pytest.raises(cf.InvalidGammaError):
            cf.Aci(cal, gamma)
    with pytest.raises(cf.EmptyCalibrationError):
        cf.Calibration.one_per_scene(np.zeros((0, 8)), np.zeros((0, 8), dtype=np.int64), 0.1, 1)
    with pytest.raises(cf.EmptyCalibrationError):
        cf.Calibration.from_scores("one-per-scene", np.zeros(0), 0.1)
    with pytest.raises(cf.CalibrationTooSmallError, match="needs n >= ceil"):
        cf.Calibration.from_scores("one-per-scene", np.linspace(0, 1, 8), 0.1)
    with pytest.raises(cf.ShapeMismatchError):
        cf.Calibration.all_pairs(good_s, good_y[:, :1], 0.4)
    with pytest.raises(cf.ShapeMismatchError):
        cf.Calibration.all_pairs(good_s.ravel(), good_y.ravel(), 0.4)
    with pytest.raises(cf.InvalidLevelError):
        cal.filter(math.nan)
    with pytest.raises(cf.InadmissibleScoreError):
        cf.Calibration.from_scores("one-per-scene", [0.1] * 20 + [-math.inf], 0.1)
    with pytest.raises(TypeError):
        cf.scores(np.array(["a"]), np.array([1]))
    aci = cf.Aci(cal, 0.01)
    with pytest.raises(cf.NonFiniteScoreError):
        aci.observe_pair(math.nan, 1)
    with pytest.raises(cf.InvalidLabelError):
        aci.observe_pair(0.5, 7)
    assert aci.t == 0
