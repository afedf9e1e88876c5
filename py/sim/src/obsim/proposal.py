"""Candidate grasps: the target measure rho, the boundary-focused proposal nu, and w = d rho / d nu.

Both measures live on the grasp parameters ``u = (p_x, p_y, p_z, yaw, pitch, w)``
mapped to an action of Eq. action by :func:`action_from_params`: grasp centre
``t_a = (p_x, p_y, p_z)`` (world, ``p_z`` above the table), orientation
``world_from_gripper = Rz(yaw) Rx(pi) Rx(pitch)`` (approach from above, tilted
by ``pitch`` about the closing axis), opening ``w``. The map is injective on the
support, so the density ratio on ``u`` is the Radon-Nikodym derivative on the
actions (the Jacobian cancels).

Target rho (independent of the scene, Eq. gen): uniform on the box
``U = [-X, X]^2 x [z_lo, z_hi] x [-pi/2, pi/2) x [-P, P] x [w_lo, w_max]``
with ``X = workspace_xy_half_m``, ``P = pitch_max_rad``, ``w_max`` the gripper's
largest opening; density ``rho(u) = 1 / vol(U)`` on U.

Proposal nu(u | x) = ``rho_mix`` rho(u) + (1 - ``rho_mix``) f(u | x), where the
boundary-focused component f is a two-mode mixture over the two most
horizontal axes ``k`` of the fitted box (weights 1/2): with the box centre
``c`` and the half-extent ``e_k`` across which the jaws close,

* ``p_x, p_y ~ TN(c_x, sigma_xy), TN(c_y, sigma_xy)``, ``p_z ~ TN(c_z, sigma_z)``,
* ``yaw ~ vM_pi(yaw_k, kappa)``: von Mises of period pi centred on the yaw of
  the closing direction ``k``, density ``exp(kappa cos(2 (yaw - yaw_k))) / (pi I0(kappa))``,
* ``pitch ~ TN(0, sigma_pitch)``,
* ``w ~ TN(2 e_k + width_clearance_m, sigma_width)``,

each TN a normal truncated to the corresponding interval of U (closed-form
density with the normal CDF), so nu and rho share the support U and
``w(u) = rho(u) / nu(u | x)`` is finite everywhere. The focused component puts
mass where grasps straddle the object's edges and just clear its width: the
boundary between success and failure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation
from scipy.special import ndtr

from obsim.config import ProposalConfig

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Support:
    """The box U of grasp parameters (lower and upper bounds of the six coordinates)."""

    lo: FloatArray
    hi: FloatArray

    def volume(self) -> float:
        """Lebesgue volume of U."""
        return float(np.prod(self.hi - self.lo))


def support(p: ProposalConfig, max_opening_m: float) -> Support:
    """U for a configuration and the gripper's largest opening."""
    x = p.workspace_xy_half_m
    lo = np.array([-x, -x, p.height_min_m, -math.pi / 2, -p.pitch_max_rad, p.width_min_m])
    hi = np.array([x, x, p.height_max_m, math.pi / 2, p.pitch_max_rad, max_opening_m])
    return Support(lo, hi)


def action_from_params(u: FloatArray) -> FloatArray:
    """Actions (..., 7) of Eq. action from parameters (..., 6)."""
    u = np.asarray(u, dtype=np.float64)
    flat = u.reshape(-1, 6)
    rot = (
        Rotation.from_euler("z", flat[:, 3:4])
        * Rotation.from_rotvec(np.tile([math.pi, 0.0, 0.0], (len(flat), 1)))
        * Rotation.from_euler("x", flat[:, 4:5])
    )
    out = np.concatenate([flat[:, :3], rot.as_rotvec(), flat[:, 5:6]], axis=1)
    return np.asarray(out.reshape(*u.shape[:-1], 7), dtype=np.float64)


@dataclass(frozen=True)
class FocusModes:
    """The two modes of the focused component, from the fitted box."""

    centre: FloatArray
    yaws: FloatArray
    half_widths: FloatArray


def focus_modes(
    box_centre: FloatArray, box_rotation: FloatArray, half_extents: FloatArray, jaw_depth_m: float
) -> FocusModes:
    """Modes from the fitted box: yaw and half-extent of its two most horizontal axes.

    The height mean is the box centre's, raised where needed so that the palm
    (``jaw_depth_m`` behind the pads) clears the box top by 40 % of the jaw depth.
    """
    rot = np.asarray(box_rotation, dtype=np.float64)
    e = np.asarray(half_extents, dtype=np.float64)
    tilt = np.abs(rot[2, :])
    order = np.argsort(tilt, kind="stable")[:2]
    yaws = np.array([math.atan2(rot[1, k], rot[0, k]) for k in order])
    top = float(box_centre[2] + np.abs(rot[2, :]) @ e)
    centre = np.array(box_centre, dtype=np.float64)
    centre[2] = max(centre[2], top - 0.6 * jaw_depth_m)
    return FocusModes(centre, yaws, e[order])


def _tn_logpdf(v: FloatArray, mean: FloatArray | float, sd: float, lo: float, hi: float) -> FloatArray:
    z = (v - mean) / sd
    mass = ndtr((hi - mean) / sd) - ndtr((lo - mean) / sd)
    out: FloatArray = -0.5 * z * z - math.log(sd * math.sqrt(2 * math.pi)) - np.log(np.maximum(mass, 1e-300))
    return out


def _tn_sample(rng: np.random.Generator, mean: float, sd: float, lo: float, hi: float) -> float:
    """Inverse-CDF draw from a truncated normal (one uniform per draw)."""
    from scipy.special import ndtri

    a, b = float(ndtr((lo - mean) / sd)), float(ndtr((hi - mean) / sd))
    if b - a < 1e-12:
        return float(np.clip(mean, lo, hi))
    u = a + (b - a) * rng.random()
    return float(np.clip(mean + sd * float(ndtri(u)), lo, hi))


def _vm_pi_logpdf(yaw: FloatArray, centre: float, kappa: float) -> FloatArray:
    out: FloatArray = kappa * np.cos(2 * (yaw - centre)) - math.log(math.pi * float(np.i0(kappa)))
    return out


def _wrap_half_pi(a: float) -> float:
    return (a + math.pi / 2) % math.pi - math.pi / 2


def _width_mean(p: ProposalConfig, half_width: float) -> float:
    return 2 * float(half_width) + p.width_clearance_m


def log_rho(u: FloatArray, sup: Support) -> FloatArray:
    """log rho(u): ``-log vol(U)`` inside U, ``-inf`` outside."""
    inside = np.all((u >= sup.lo - 1e-12) & (u <= sup.hi + 1e-12), axis=-1)
    return np.where(inside, -math.log(sup.volume()), -np.inf)


def log_focus(u: FloatArray, modes: FocusModes, p: ProposalConfig, sup: Support) -> FloatArray:
    """log f(u | x) of the focused component (on U)."""
    u = np.atleast_2d(u)
    c = modes.centre
    base = (
        _tn_logpdf(u[:, 0], c[0], p.sigma_xy_m, sup.lo[0], sup.hi[0])
        + _tn_logpdf(u[:, 1], c[1], p.sigma_xy_m, sup.lo[1], sup.hi[1])
        + _tn_logpdf(u[:, 2], c[2], p.sigma_z_m, sup.lo[2], sup.hi[2])
        + _tn_logpdf(u[:, 4], 0.0, p.sigma_pitch_rad, sup.lo[4], sup.hi[4])
    )
    per_mode = []
    for yaw_k, e_k in zip(modes.yaws, modes.half_widths, strict=True):
        per_mode.append(
            math.log(0.5)
            + _vm_pi_logpdf(u[:, 3], float(yaw_k), p.yaw_kappa)
            + _tn_logpdf(u[:, 5], _width_mean(p, e_k), p.sigma_width_m, sup.lo[5], sup.hi[5])
        )
    out: FloatArray = base + np.logaddexp(per_mode[0], per_mode[1])
    return out


def log_nu(u: FloatArray, modes: FocusModes, p: ProposalConfig, sup: Support) -> FloatArray:
    """log nu(u | x) = log(rho_mix rho + (1 - rho_mix) f)."""
    lr = log_rho(u, sup)
    lf = log_focus(u, modes, p, sup)
    with np.errstate(divide="ignore"):
        a = math.log(p.rho_mix) + lr if p.rho_mix > 0 else np.full_like(lr, -np.inf)
        b = math.log(1 - p.rho_mix) + lf if p.rho_mix < 1 else np.full_like(lf, -np.inf)
    out: FloatArray = np.logaddexp(a, b)
    return out


def sample_nu(
    rng: np.random.Generator, n: int, modes: FocusModes, p: ProposalConfig, sup: Support
) -> FloatArray:
    """n draws of u from nu(. | x) (in order: mixture choice, then each coordinate)."""
    out = np.empty((n, 6))
    c = modes.centre
    for i in range(n):
        if rng.random() < p.rho_mix:
            out[i] = sup.lo + (sup.hi - sup.lo) * rng.random(6)
            continue
        k = int(rng.random() < 0.5)
        yaw = _wrap_half_pi(float(modes.yaws[k]) + 0.5 * float(rng.vonmises(0.0, p.yaw_kappa)))
        out[i] = [
            _tn_sample(rng, float(c[0]), p.sigma_xy_m, sup.lo[0], sup.hi[0]),
            _tn_sample(rng, float(c[1]), p.sigma_xy_m, sup.lo[1], sup.hi[1]),
            _tn_sample(rng, float(c[2]), p.sigma_z_m, sup.lo[2], sup.hi[2]),
            yaw,
            _tn_sample(rng, 0.0, p.sigma_pitch_rad, sup.lo[4], sup.hi[4]),
            _tn_sample(
                rng, _width_mean(p, float(modes.half_widths[k])), p.sigma_width_m, sup.lo[5], sup.hi[5]
            ),
        ]
    return out


def weights(u: FloatArray, modes: FocusModes, p: ProposalConfig, sup: Support) -> FloatArray:
    """w = d rho / d nu at each u (0 outside U)."""
    out: FloatArray = np.exp(log_rho(u, sup) - log_nu(u, modes, p, sup))
    return out
