"""Analytic wrench tier: Rust support-function epsilon vs the exact inradius.

Prints ONE JSON line: ``rust_us_per_grasp`` (the batched binding
``outcome_bottleneck.wrench.evaluate``: contacts, wrench set, support-function
epsilon, gravity call and slip, per grasp), ``python_us_per_grasp`` (the
reference: scipy's qhull convex hull of the same wrenches in 6-D and its exact
inradius, per grasp, wrench sets taken from the bindings beforehand), their
``ratio``, and the relative-error quantiles of epsilon against the exact
inradius. Times are process CPU time (time.process_time), which a loaded
machine distorts less than wall time. Usage: ``python bench/wrench_vs_python.py [--grasps N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

from outcome_bottleneck import wrench

FArr = npt.NDArray[np.float64]


def random_rotations(rng: np.random.Generator, n: int) -> FArr:
    """Uniform random rotations as axis-angle vectors with angle < pi."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    angle = 2.0 * np.arccos(np.clip(q[:, 0], -1.0, 1.0))
    s = np.sqrt(np.maximum(1.0 - q[:, 0] ** 2, 1e-300))
    return np.asarray(q[:, 1:] / s[:, None] * angle[:, None], dtype=np.float64)


def rotation_matrices(r: FArr) -> FArr:
    """Rodrigues: axis-angle (n, 3) to matrices (n, 3, 3)."""
    th = np.linalg.norm(r, axis=1)
    k = r / np.maximum(th, 1e-300)[:, None]
    kx = np.zeros((len(r), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2] = -k[:, 2], k[:, 1]
    kx[:, 1, 0], kx[:, 1, 2] = k[:, 2], -k[:, 0]
    kx[:, 2, 0], kx[:, 2, 1] = -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    eye = np.eye(3)[None]
    return np.asarray(eye + s * kx + (1.0 - c) * (kx @ kx), dtype=np.float64)


def axis_angle(m: FArr) -> FArr:
    """Matrices (n, 3, 3) to axis-angle (n, 3) (angle < pi)."""
    tr = np.clip((np.trace(m, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(tr)
    v = np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], axis=1)
    s = np.sin(th)
    scale = np.where(s > 1e-12, th / np.maximum(2.0 * s, 1e-300), 0.5)
    return np.asarray(v * scale[:, None], dtype=np.float64)


def random_grasps(n: int, seed: int) -> tuple[FArr, FArr]:
    """Random boxes and roughly antipodal grasps on them: states (n, 14), actions (n, 7).

    Box half-extents 1.5-3.5 cm, uniform orientation, mu_f log-uniform in
    [0.2, 1], mass log-uniform in [0.05, 1] kg, centre of mass within 30 % of
    the half-extents. Each grasp closes along a random box axis, centred on
    the box within 60 % of the face, rolled at random about the closing axis
    and tilted by up to 0.15 rad, opened 1 cm wider than the box.
    """
    rng = np.random.default_rng(seed)
    e = rng.uniform(0.015, 0.035, size=(n, 3))
    r_box = random_rotations(rng, n)
    t_box = rng.uniform(-0.5, 0.5, size=(n, 3))
    mu = np.exp(rng.uniform(np.log(0.2), 0.0, size=n))
    m = np.exp(rng.uniform(np.log(0.05), 0.0, size=n))
    c = rng.uniform(-0.3, 0.3, size=(n, 3)) * e
    states = np.concatenate([t_box, r_box, np.log(e), np.log(mu)[:, None], np.log(m)[:, None], c], axis=1)
    k = rng.integers(0, 3, size=n)
    perm = np.stack([k, (k + 1) % 3, (k + 2) % 3], axis=1)
    base = np.zeros((n, 3, 3))  # box-frame columns: closing, pad width, approach
    idx = np.arange(n)
    for col in range(3):
        base[idx, perm[:, col], col] = 1.0
    flip = rng.choice([-1.0, 1.0], size=n)
    base[:, :, 0] *= flip[:, None]
    base[:, :, 2] *= flip[:, None]  # keep a right-handed frame
    roll = rotation_matrices(np.stack([rng.uniform(-np.pi, np.pi, n), np.zeros(n), np.zeros(n)], 1))
    tilt = rotation_matrices(rng.uniform(-0.15, 0.15, size=(n, 3)))
    r_box_m = rotation_matrices(r_box)
    r_grip = r_box_m @ base @ roll @ tilt
    offset = np.zeros((n, 3))
    for col in (1, 2):
        offset[idx, perm[:, col]] = rng.uniform(-0.6, 0.6, n) * e[idx, perm[:, col]]
    t_grip = t_box + np.einsum("nij,nj->ni", r_box_m, offset)
    width = np.minimum(2.0 * e[idx, k] + 0.01, 0.08)
    actions = np.concatenate([t_grip, axis_angle(r_grip), width[:, None]], axis=1)
    return np.asarray(states, dtype=np.float64), np.asarray(actions, dtype=np.float64)


def exact_inradius(w: FArr) -> float:
    """Exact signed inradius of conv(w) about the origin (qhull, 6-D); 0 if flat."""
    if len(w) < 7 or np.linalg.matrix_rank(w - w.mean(axis=0), tol=1e-10) < 6:
        return 0.0
    try:
        hull = ConvexHull(w)
    except QhullError:
        return 0.0
    return float(np.min(-hull.equations[:, -1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    g = wrench.Gripper.load(wrench.Gripper.repository_default_path())
    states, actions = random_grasps(args.grasps, args.seed)
    wrench.evaluate(states[:10], actions[:10], g)  # warm-up (direction set)
    reps = 5
    t0 = time.process_time()
    for _ in range(reps):
        out = wrench.evaluate(states, actions, g)
    rust_us = (time.process_time() - t0) / (reps * args.grasps) * 1e6
    sets = [wrench.wrenches(s, a, g) for s, a in zip(states, actions, strict=True)]
    t0 = time.process_time()
    exact = np.array([exact_inradius(w) if code == 0 else np.nan for w, code in sets])
    py_us = (time.process_time() - t0) / args.grasps * 1e6
    eps = out["margin"]
    ok = np.isfinite(eps) & (exact > 0)
    rel = (eps[ok] - exact[ok]) / exact[ok]
    q = np.quantile(rel, [0.5, 0.9, 0.99, 1.0]) if ok.any() else [np.nan] * 4
    # Error relative to the size of the wrench set (its largest |w|).
    scale = np.array([np.linalg.norm(w, axis=1).max() if len(w) else np.nan for w, _ in sets])
    qs = np.quantile((eps[ok] - exact[ok]) / scale[ok], [0.5, 0.9, 0.99]) if ok.any() else [np.nan] * 3
    touch = np.isfinite(eps) & np.isfinite(exact)
    sign_agree = float(np.mean((eps[touch] > 0) == (exact[touch] > 0))) if touch.any() else np.nan
    print(
        json.dumps(
            {
                "rust_us_per_grasp": round(rust_us, 3),
                "python_us_per_grasp": round(py_us, 1),
                "ratio": round(py_us / rust_us, 1),
                "grasps": args.grasps,
                "touching": int(np.isfinite(eps).sum()),
                "exact_positive": int(ok.sum()),
                "rel_err_p50": float(q[0]),
                "rel_err_p90": float(q[1]),
                "rel_err_p99": float(q[2]),
                "rel_err_max": float(q[3]),
                "scaled_err_p50": float(qs[0]),
                "scaled_err_p90": float(qs[1]),
                "scaled_err_p99": float(qs[2]),
                "sign_agreement": sign_agree,
            }
        )
    )


if __name__ == "__main__":
    main()
