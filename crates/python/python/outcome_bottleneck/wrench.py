"""The analytic wrench tier and the finite-probe identifiability diagnostic.

Re-exports ``outcome_bottleneck._native.wrench`` (crate ``wrench``): the
parallel-jaw :class:`Gripper` of ``configs/gripper.toml``, oriented bounding
boxes (:func:`fit_obb`), batched analytic labels on the 14-D state of Eq. state
(:func:`evaluate`: margin, success logit and call, quasi-static slip, typed
miss codes), contacts and wrench sets of one grasp, the support-function
epsilon, and :func:`jacobian` / :func:`rank_kernel` / :func:`identifiability`
/ :func:`principal_angles` over any probe map (an :class:`AnalyticProbeMap` or
a Python callable). Every error is a subclass of :class:`WrenchError`.
"""

from outcome_bottleneck._native import wrench as _native

ACTION_DIM = _native.ACTION_DIM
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

MISS_CODES = {
    0: "contact",
    1: "no_contact_negative_jaw",
    2: "no_contact_positive_jaw",
    3: "pad_inside_object_negative_jaw",
    4: "pad_inside_object_positive_jaw",
    5: "palm_collision",
}
"""Meaning of the ``miss`` codes returned by :func:`evaluate`, :func:`contacts`, :func:`wrenches`."""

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
