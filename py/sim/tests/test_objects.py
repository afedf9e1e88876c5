"""The procedural corpus: 13 objects, 6 single boxes, distinct textures; proposal densities."""

from __future__ import annotations

import math

import numpy as np

from obsim.config import SimConfig
from obsim.objects import procedural_corpus
from obsim.proposal import focus_modes, log_focus, sample_nu, support, weights


def test_procedural_corpus_shape() -> None:
    specs = procedural_corpus()
    assert len(specs) == 13
    assert [s.single_box for s in specs] == [True] * 6 + [False] * 7
    assert len({s.name for s in specs}) == 13
    assert len({s.texture_png for s in specs}) == 13
    for s in specs[:6]:
        assert len(s.collision) == 1 and s.collision[0].kind == "box"
    for s in specs[6:]:
        assert any(g.kind != "box" for g in s.collision) or len(s.collision) > 1
    # every object fits the 80 mm opening across at least one horizontal axis
    for s in specs:
        assert 2 * min(s.half_extents()[:2]) < 0.08, s.name


def test_focus_density_normalised(tiny_config: SimConfig) -> None:
    """The focused component f integrates to 1 over U (importance estimate on 80,000 points, tol 0.02)."""
    p = tiny_config.proposal
    sup = support(p, 0.08)
    modes = focus_modes(np.array([0.01, -0.02, 0.03]), np.eye(3), np.array([0.03, 0.02, 0.03]), 0.045)
    rng = np.random.default_rng(3)
    # draw half the points from rho and half from nu, weight by 1 / (the 50/50 mixture density)
    n = 40000
    u_rho = sup.lo + (sup.hi - sup.lo) * rng.random((n, 6))
    u_nu = sample_nu(rng, n, modes, p, sup)
    u = np.concatenate([u_rho, u_nu])
    from obsim.proposal import log_nu, log_rho

    q = 0.5 * np.exp(log_rho(u, sup)) + 0.5 * np.exp(log_nu(u, modes, p, sup))
    integral = float(np.mean(np.exp(log_focus(u, modes, p, sup)) / q))
    assert abs(integral - 1.0) < 0.02, integral
    assert math.isclose(float(np.exp(log_rho(u_rho[:1], sup))[0]) * sup.volume(), 1.0, rel_tol=1e-12)


def test_weights_are_rho_over_nu(tiny_config: SimConfig) -> None:
    """Self-normalised importance weights recover rho-expectations (E_rho[p_x] = 0, E_rho[w_open])."""
    p = tiny_config.proposal
    sup = support(p, 0.08)
    modes = focus_modes(np.array([0.02, 0.0, 0.03]), np.eye(3), np.array([0.03, 0.02, 0.03]), 0.045)
    rng = np.random.default_rng(0)
    u = sample_nu(rng, 20000, modes, p, sup)
    assert np.all(u >= sup.lo - 1e-12) and np.all(u <= sup.hi + 1e-12)
    w = weights(u, modes, p, sup)
    assert np.all(np.isfinite(w)) and np.all(w > 0)
    # E_nu[w] = 1 (rho is a probability measure): Monte Carlo tolerance 0.05
    assert abs(w.mean() - 1.0) < 0.05
    est = (w * u[:, 0]).sum() / w.sum()
    assert abs(est - 0.0) < 0.01
    est_w = (w * u[:, 5]).sum() / w.sum()
    assert abs(est_w - 0.5 * (sup.lo[5] + sup.hi[5])) < 0.004
