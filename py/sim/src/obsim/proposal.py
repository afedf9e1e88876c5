"""Candidate grasps: the target measure rho on the admissible set, the proposal nu, and w = d rho / d nu.

Paper, "Learning Problem": rho is "supported on the admissible set" and has
"full support on the admissible action set of every scene" (A3); training may
draw from a boundary-focused proposal nu with ``w = d rho / d nu``
(Algorithm 1, self-normalised per scene in ``obtrain fit``).

**The admissible set** ``A(x)`` is defined from what the analytic tier sees:
the fitted box (centre ``c``, axes ``R``, half-extents ``e``) and the gripper
file, never the outcomes. A grasp is antipodal across one of the box's two
most horizontal axes ``k`` (closing axis horizontal, yaw within
``yaw_tolerance_rad`` of the axis), in one of three *families*: ``top``
(approach from above, tilted about the closing axis by ``|pitch| <= P``) and
``side+`` / ``side-`` (approach horizontal from either side along the pad
width direction, tilted down by ``0 <= t <= T``). Within a family a grasp is
the image of ``tau in [0, 1]^6`` under a fixed map (:meth:`Admissible.action`):

1. yaw offset ``delta = delta_max (2 tau_0 - 1)``;
2. pitch ``p = P (2 tau_1 - 1)`` (top) or ``p = +-(pi/2 - T tau_1)`` (side);
3. clearance ``C = c_lo + (c_hi - c_lo) tau_2``, opening ``w = 2 h_x + C`` with
   ``h_x`` the box's half-width across the closing axis (its support function)
   and ``c_hi = min(clearance_max_m, max_opening - 2 h_x)``;
4. offset along the closing axis ``(C - c_lo) / 2 (2 tau_3 - 1)`` (each pad
   still clears the box by ``c_lo / 2``);
5. offset ``s`` of the pad centre along the pad width, inside the box face
   (less ``face_margin_m``), and for the side families also far enough out
   that the palm clears the box by ``palm_clearance_m``;
6. height ``h`` of the pad centre, inside the box's vertical extent (less
   ``height_margin_m``), every gripper part ``table_clearance_m`` above the
   table, and for ``top`` the palm ``palm_clearance_m`` above the box top.

Each coordinate is uniform between bounds that depend on the box and the
coordinates before it; ``delta_max``, ``P`` and ``T`` are the largest values
(up to the configured ones) for which every later interval is non-empty.
Families whose bounds are empty are not admissible for the scene.

**rho** picks a family uniformly among the admissible ones and draws ``tau``
uniformly: ``rho`` is the image of the uniform law on ``families x [0, 1]^6``,
so its support is all of ``A(x)`` (A3).

**nu** = ``lambda rho + (1 - lambda) f`` (``lambda = rho_mix``). ``f`` picks
the family as rho does and draws ``tau`` from the product density
``g(tau_0) g(tau_1) g(tau_4) g(tau_5)`` (``tau_2``, ``tau_3`` uniform) with
``g(t) = (1 - kappa) + kappa 3 (2 t - 1)^2`` (``kappa = focus_share``): mass
moves towards the boundary of the admissible set (the yaw tolerance, large
tilts, the face edges, the lowest and highest pad heights), where grasps turn
from success to failure. Both measures are laws of ``(family, tau)`` pushed
through the same map, so the density ratio is taken there, in closed form:

    w = d rho / d nu = 1 / (lambda + (1 - lambda) g(tau_0) g(tau_1) g(tau_4) g(tau_5))  <=  1 / lambda.

(Importance weighting on ``(family, tau)`` is exact for every function of the
action.) The action of Eq. action is ``(t_a, r_a, w)`` with ``r_a`` the axis
angle of ``world_from_gripper = [x, z x x, z]`` (``x`` the closing axis,
``z`` the approach), the closing axis' yaw canonicalised to ``[-pi/2, pi/2)``
by the gripper's symmetry (a turn by pi about the approach swaps the jaws).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from obsim.config import GripperGeometry, ProposalConfig
from obsim.gripper import palm_geometry

FloatArray = npt.NDArray[np.float64]

FOCUSED = (0, 1, 4, 5)
"""The coordinates of tau whose f-density is the boundary-focused g."""
_GRID = 33
"""Points per bound search (delta_max, P, T are the largest grid values whose intervals are non-empty)."""


class ProposalError(ValueError):
    """A scene whose fitted box admits no grasp of the gripper (every family is empty)."""


@dataclass(frozen=True)
class Family:
    """One family of the admissible set of a scene."""

    axis: int
    """Box axis across which the jaws close."""
    kind: str
    """``top`` or ``side``."""
    sign: int
    """Side families: +1 approaches along +j, -1 along -j (0 for ``top``)."""
    yaw_axis: float
    """Yaw of the box axis (world)."""
    delta_max: float
    tilt_max: float
    """P (top) or T (side)."""

    @property
    def name(self) -> str:
        """``top``, ``side+`` or ``side-`` with the axis, e.g. ``top/0``."""
        tag = self.kind if self.kind == "top" else f"side{'+' if self.sign > 0 else '-'}"
        return f"{tag}/{self.axis}"


def _g(t: FloatArray, kappa: float) -> FloatArray:
    out: FloatArray = (1.0 - kappa) + kappa * 3.0 * (2.0 * t - 1.0) ** 2
    return out


def _g_inverse_cdf(u: FloatArray, kappa: float) -> FloatArray:
    """Inverse CDF of g on [0, 1] by bisection (G is strictly increasing)."""
    lo = np.zeros_like(u)
    hi = np.ones_like(u)
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        cdf = (1.0 - kappa) * mid + kappa * ((2.0 * mid - 1.0) ** 3 + 1.0) / 2.0
        below = cdf < u
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    out: FloatArray = 0.5 * (lo + hi)
    return out


def focus_density(tau: FloatArray, p: ProposalConfig) -> FloatArray:
    """f's density on tau (..., 6) relative to the uniform law (the family choice is shared)."""
    tau = np.asarray(tau, dtype=np.float64)
    out = np.ones(tau.shape[:-1])
    for i in FOCUSED:
        out = out * _g(tau[..., i], p.focus_share)
    return out


def weights_from_tau(tau: FloatArray, p: ProposalConfig) -> FloatArray:
    """w = d rho / d nu at tau (closed form, module docstring); in (0, 1 / rho_mix]."""
    out: FloatArray = 1.0 / (p.rho_mix + (1.0 - p.rho_mix) * focus_density(tau, p))
    return out


class Admissible:
    """The admissible set of one scene: its families and the map tau -> action."""

    def __init__(
        self,
        box_centre: FloatArray,
        box_rotation: FloatArray,
        half_extents: FloatArray,
        grip: GripperGeometry,
        p: ProposalConfig,
    ) -> None:
        self.c = np.asarray(box_centre, dtype=np.float64)
        self.rot = np.asarray(box_rotation, dtype=np.float64)
        self.e = np.asarray(half_extents, dtype=np.float64)
        self.grip = grip
        self.p = p
        self.palm_d, self.palm_y, self.palm_t = palm_geometry(grip)
        vert = float(np.abs(self.rot[2, :]) @ self.e)
        self.z_bottom = float(self.c[2]) - vert
        self.z_top = float(self.c[2]) + vert
        order = np.argsort(np.abs(self.rot[2, :]), kind="stable")[:2]
        self.horizontal = (int(order[0]), int(order[1]))
        fams: list[Family] = []
        for k in self.horizontal:
            ax = self.rot[:, k]
            yaw_axis = math.atan2(float(ax[1]), float(ax[0]))
            dmax = self._largest(p.yaw_tolerance_rad, partial(self._opening_ok, yaw_axis))
            if dmax is None:
                continue
            ptop = self._largest(
                p.topdown_pitch_max_rad, lambda q: self._height_bounds("top", q)[0] is not None
            )
            if ptop is not None:
                fams.append(Family(k, "top", 0, yaw_axis, dmax, ptop))
            for sign in (1, -1):
                tmax = self._largest(
                    p.side_tilt_max_rad,
                    partial(self._side_ok, k, yaw_axis, dmax, sign),
                )
                if tmax is not None:
                    fams.append(Family(k, "side", sign, yaw_axis, dmax, tmax))
        self.families = fams

    # -- bounds ------------------------------------------------------------

    @staticmethod
    def _largest(limit: float, ok: Callable[[float], bool]) -> float | None:
        """The largest grid value v in [0, limit] with ok(u) for every grid u <= v (None if not ok(0))."""
        best = None
        for v in np.linspace(0.0, limit, _GRID):
            if not (ok(float(v)) and ok(-float(v))):
                break
            best = float(v)
        return best

    def _frame(self, yaw: float) -> tuple[FloatArray, FloatArray, float, float]:
        """Closing axis x, pad-width axis j (both horizontal), the box's half-widths along them."""
        x = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        j = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        return x, j, float(np.abs(x @ self.rot) @ self.e), float(np.abs(j @ self.rot) @ self.e)

    def _opening_ok(self, yaw_axis: float, delta: float) -> bool:
        _, _, hx, _ = self._frame(yaw_axis + delta)
        return 2 * hx + self.p.clearance_min_m <= self.grip.max_opening_m

    def _face(self, family_axis: int, delta: float) -> float:
        """Half-extent of the pad-centre offset along the pad width (inside the box face)."""
        k = family_axis
        other = self.horizontal[1] if k == self.horizontal[0] else self.horizontal[0]
        e_other = float(self.e[other])
        face = e_other * math.cos(delta) - float(self.e[k]) * abs(math.sin(delta))
        return max(0.0, face - self.p.face_margin_m)

    def _height_bounds(self, kind: str, pitch_or_tilt: float) -> tuple[float | None, float]:
        """[lo, hi] of the pad-centre height, or (None, hi) when empty."""
        g, p = self.grip, self.p
        hi = self.z_top - p.height_margin_m
        lo = self.z_bottom + p.height_margin_m
        if kind == "top":
            q = abs(pitch_or_tilt)
            pad_low = g.pad_half_height_m * math.cos(q) + g.pad_half_width_m * math.sin(q)
            palm_half_z = self.palm_y * math.sin(q) + self.palm_t * math.cos(q)
            lo = max(
                lo,
                p.table_clearance_m + pad_low,
                self.z_top + p.palm_clearance_m + palm_half_z - self.palm_d * math.cos(q),
            )
        else:
            t = abs(pitch_or_tilt)
            pad_low = g.pad_half_height_m * math.sin(t) + g.pad_half_width_m * math.cos(t)
            palm_low = self.palm_y * math.cos(t) + self.palm_t * math.sin(t) - self.palm_d * math.sin(t)
            lo = max(lo, p.table_clearance_m + pad_low, p.table_clearance_m + palm_low)
        return (lo if lo <= hi else None), hi

    def _side_s_bounds(self, family: Family, delta: float, t: float) -> tuple[float, float] | None:
        """Bounds of sign * s for a side family: on the face, palm beside the box."""
        _, _, _, hj = self._frame(family.yaw_axis + delta)
        face = self._face(family.axis, delta)
        s_hi = (
            self.palm_d * math.cos(t)
            - self.palm_y * math.sin(t)
            - self.palm_t * math.cos(t)
            - hj
            - self.p.palm_clearance_m
        )
        hi = min(face, s_hi)
        return (-face, hi) if hi >= -face else None

    def _side_ok(self, axis: int, yaw_axis: float, delta_max: float, sign: int, t: float) -> bool:
        if t < 0:
            return True
        if self._height_bounds("side", t)[0] is None:
            return False
        fam = Family(axis, "side", sign, yaw_axis, delta_max, 0.0)
        return all(
            self._side_s_bounds(fam, float(d), t) is not None for d in np.linspace(-delta_max, delta_max, 5)
        )

    # -- the map -----------------------------------------------------------

    def action(self, family: Family, tau: FloatArray) -> FloatArray:
        """The action (7,) of Eq. action for ``tau`` in [0, 1]^6 (module docstring)."""
        p, g = self.p, self.grip
        tau = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
        delta = family.delta_max * (2 * tau[0] - 1)
        yaw = family.yaw_axis + delta
        x, j, hx, _ = self._frame(yaw)
        if family.kind == "top":
            pitch = family.tilt_max * (2 * tau[1] - 1)
            t_or_p = pitch
        else:
            t_or_p = family.tilt_max * tau[1]
            pitch = family.sign * (math.pi / 2 - t_or_p)
        approach = math.sin(pitch) * j - math.cos(pitch) * np.array([0.0, 0.0, 1.0])
        c_hi = min(p.clearance_max_m, g.max_opening_m - 2 * hx)
        clear = p.clearance_min_m + (c_hi - p.clearance_min_m) * tau[2]
        width = 2 * hx + clear
        x_off = 0.5 * (clear - p.clearance_min_m) * (2 * tau[3] - 1)
        if family.kind == "top":
            face = self._face(family.axis, delta)
            s = face * (2 * tau[4] - 1)
        else:
            bounds = self._side_s_bounds(family, delta, t_or_p)
            assert bounds is not None, "side family bounds checked at construction"
            s = family.sign * (bounds[0] + (bounds[1] - bounds[0]) * tau[4])
        lo, hi = self._height_bounds(family.kind, t_or_p)
        assert lo is not None, "height bounds checked at construction"
        h = lo + (hi - lo) * tau[5]
        centre = np.array([self.c[0], self.c[1], 0.0]) + x_off * x + s * j + np.array([0.0, 0.0, h])
        if not (-math.pi / 2 <= math.atan2(x[1], x[0]) < math.pi / 2):
            x = -x
        rot = np.column_stack([x, np.cross(approach, x), approach])
        r = Rotation.from_matrix(rot).as_rotvec()
        return np.concatenate([centre, r, [width]])


@dataclass(frozen=True)
class Draws:
    """Candidates of one scene: actions (n, 7), w (n,), tau (n, 6), family index (n,), from rho (n,)."""

    actions: FloatArray
    weight: FloatArray
    tau: FloatArray
    family: npt.NDArray[np.int64]
    from_rho: npt.NDArray[np.bool_]


def _draw(rng: np.random.Generator, n: int, adm: Admissible, rho_only: bool) -> Draws:
    """n draws; per draw, in order: the mixture uniform (nu only), the family, six uniforms."""
    if not adm.families:
        raise ProposalError("the fitted box admits no grasp of this gripper (every family is empty)")
    p = adm.p
    tau = np.empty((n, 6))
    fam = np.empty(n, dtype=np.int64)
    from_rho = np.ones(n, dtype=bool)
    for i in range(n):
        if not rho_only:
            from_rho[i] = rng.random() < p.rho_mix
        fam[i] = int(rng.integers(len(adm.families)))
        u = rng.random(6)
        if not from_rho[i]:
            idx = list(FOCUSED)
            u[idx] = _g_inverse_cdf(u[idx], p.focus_share)
        tau[i] = u
    actions = np.stack([adm.action(adm.families[int(f)], t) for f, t in zip(fam, tau, strict=True)])
    w = np.ones(n) if rho_only else weights_from_tau(tau, p)
    return Draws(actions.reshape(n, 7), w, tau, fam, from_rho)


def sample_nu(rng: np.random.Generator, n: int, adm: Admissible) -> Draws:
    """n candidates from nu with their weights w = d rho / d nu."""
    return _draw(rng, n, adm, rho_only=False)


def sample_rho(rng: np.random.Generator, n: int, adm: Admissible) -> Draws:
    """n candidates from rho (weights 1)."""
    return _draw(rng, n, adm, rho_only=True)


def admissible_from_box(box: dict[str, object], grip: GripperGeometry, p: ProposalConfig) -> Admissible:
    """The admissible set of a scene from ``wrench.fit_obb``'s box."""
    return Admissible(
        np.asarray(box["center"], dtype=np.float64),
        np.asarray(box["rotation"], dtype=np.float64),
        np.asarray(box["half_extents"], dtype=np.float64),
        grip,
        p,
    )
