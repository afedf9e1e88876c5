"""The analytic wrench tier and the finite-probe identifiability diagnostic.

Re-exports ``outcome_bottleneck._native.wrench`` (crate ``wrench``): the
parallel-jaw :class:`Gripper` of ``configs/gripper.toml``, oriented bounding
boxes (:func:`fit_obb`), batched analytic labels on the 14-D state of Eq. state
(:func:`evaluate`: margin, success logit and call, quasi-static slip, typed
miss codes), contacts and wrench sets of one grasp, the support-function
epsilon, and :func:`jacobian` / :func:`rank_kernel` / :func:`identifiability`
/ :func:`principal_angles` over any probe map (an :class:`AnalyticProbeMap` or
a Python callable). Every error is a subclass of :class:`WrenchError`.

``MISS_CODES`` maps each ``miss`` code returned by :func:`evaluate`,
:func:`contacts` and :func:`wrenches` to its name (0 is ``"contact"``); the
crate owns both (``wrench::MISS_CODE_NAMES``, ``wrench::Miss::code``).
"""

from outcome_bottleneck._native import wrench as _native

# BEGIN gen_surface reexports (generated from crates/python/surface.toml: do not edit)
ACTION_DIM = _native.ACTION_DIM
MISS_CODES = _native.MISS_CODES
N_DIRECTIONS = _native.N_DIRECTIONS
STATE_DIM = _native.STATE_DIM
AnalyticProbeMap = _native.AnalyticProbeMap
ConfigReadError = _native.ConfigReadError
EmptyPointSetError = _native.EmptyPointSetError
Gripper = _native.Gripper
InvalidConfigError = _native.InvalidConfigError
InvalidOptionError = _native.InvalidOptionError
NegativeWidthError = _native.NegativeWidthError
NonFiniteActionError = _native.NonFiniteActionError
NonFinitePointError = _native.NonFinitePointError
NonFiniteProbeOutputError = _native.NonFiniteProbeOutputError
NonFiniteStateError = _native.NonFiniteStateError
NonPositiveExtentError = _native.NonPositiveExtentError
NonPositiveFrictionError = _native.NonPositiveFrictionError
NonPositiveMassError = _native.NonPositiveMassError
ProbeMapFailedError = _native.ProbeMapFailedError
ShapeMismatchError = _native.ShapeMismatchError
UnknownObbFitError = _native.UnknownObbFitError
WidthAboveMaximumError = _native.WidthAboveMaximumError
WrenchError = _native.WrenchError
contacts = _native.contacts
directions = _native.directions
epsilon_of_wrenches = _native.epsilon_of_wrenches
evaluate = _native.evaluate
fit_obb = _native.fit_obb
identifiability = _native.identifiability
jacobian = _native.jacobian
principal_angles = _native.principal_angles
rank_kernel = _native.rank_kernel
wrenches = _native.wrenches

__all__ = [
    "ACTION_DIM",
    "MISS_CODES",
    "N_DIRECTIONS",
    "STATE_DIM",
    "AnalyticProbeMap",
    "ConfigReadError",
    "EmptyPointSetError",
    "Gripper",
    "InvalidConfigError",
    "InvalidOptionError",
    "NegativeWidthError",
    "NonFiniteActionError",
    "NonFinitePointError",
    "NonFiniteProbeOutputError",
    "NonFiniteStateError",
    "NonPositiveExtentError",
    "NonPositiveFrictionError",
    "NonPositiveMassError",
    "ProbeMapFailedError",
    "ShapeMismatchError",
    "UnknownObbFitError",
    "WidthAboveMaximumError",
    "WrenchError",
    "contacts",
    "directions",
    "epsilon_of_wrenches",
    "evaluate",
    "fit_obb",
    "identifiability",
    "jacobian",
    "principal_angles",
    "rank_kernel",
    "wrenches",
]
# END gen_surface reexports
