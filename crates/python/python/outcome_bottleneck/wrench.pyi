"""Type stubs of outcome_bottleneck.wrench (re-exports of _native.wrench)."""

import os
from collections.abc import Callable
from typing import Any, final

import numpy as np
import numpy.typing as npt

from outcome_bottleneck import OutcomeBottleneckError

STATE_DIM: int
ACTION_DIM: int
N_DIRECTIONS: int
MISS_CODES: dict[int, str]

_ArrayF = npt.NDArray[np.float64]
_FloatArray = npt.NDArray[np.float64] | npt.NDArray[np.float32]

# BEGIN gen_surface exceptions (generated from crates/python/surface.toml: do not edit)
class WrenchError(OutcomeBottleneckError):
    """Base class of every wrench error."""

class NonFiniteStateError(WrenchError):
    """A state coordinate is NaN or infinite."""

class NonFiniteActionError(WrenchError):
    """An action coordinate is NaN or infinite."""

class NonPositiveExtentError(WrenchError):
    """A box half-extent is not positive and finite."""

class NonPositiveFrictionError(WrenchError):
    """The friction coefficient is not positive and finite."""

class NonPositiveMassError(WrenchError):
    """The mass is not positive and finite."""

class NegativeWidthError(WrenchError):
    """The gripper opening is negative."""

class WidthAboveMaximumError(WrenchError):
    """The gripper opening exceeds the maximum opening."""

class EmptyPointSetError(WrenchError):
    """A bounding box was asked of no points."""

class NonFinitePointError(WrenchError):
    """A point of the point set is NaN or infinite."""

class ShapeMismatchError(WrenchError):
    """Array lengths or shapes of wrench inputs do not agree (outcome_bottleneck.wrench.ShapeMismatchError,
    a WrenchError)."""

class ConfigReadError(WrenchError):
    """The gripper config file cannot be read."""

class InvalidConfigError(WrenchError):
    """A gripper config field is missing, mistyped or out of range."""

class InvalidOptionError(WrenchError):
    """A step or tolerance is not positive and finite."""

class UnknownObbFitError(WrenchError):
    """fit_obb was given a method other than best, pca or refined."""

class NonFiniteProbeOutputError(WrenchError):
    """A probe map returned a NaN or infinite value."""

class ProbeMapFailedError(WrenchError):
    """A probe map failed."""

# END gen_surface exceptions

@final
class Gripper:
    @staticmethod
    def load(path: str | os.PathLike[str]) -> Gripper: ...
    @staticmethod
    def repository_default_path() -> str: ...
    def to_dict(self) -> dict[str, Any]: ...
    def with_patch(self, patch_rows: int | None = None, patch_cols: int | None = None) -> Gripper: ...

@final
class AnalyticProbeMap:
    outputs_per_probe: int
    def __new__(cls, gripper: Gripper, actions: _FloatArray) -> AnalyticProbeMap: ...
    def __call__(self, x: _FloatArray) -> _ArrayF: ...

_ProbeMapLike = AnalyticProbeMap | Callable[[_ArrayF], npt.ArrayLike]

def fit_obb(points: _FloatArray, method: str = "best") -> dict[str, Any]: ...
def evaluate(states: _FloatArray, actions: _FloatArray, gripper: Gripper) -> dict[str, npt.NDArray[Any]]: ...
def contacts(state: _FloatArray, action: _FloatArray, gripper: Gripper) -> dict[str, Any]: ...
def wrenches(state: _FloatArray, action: _FloatArray, gripper: Gripper) -> tuple[_ArrayF, int]: ...
def epsilon_of_wrenches(wrenches: _FloatArray) -> float | _ArrayF: ...
def directions() -> _ArrayF: ...
def jacobian(probe_map: _ProbeMapLike, x: _FloatArray, relative_step: float = 1e-6) -> _ArrayF: ...
def rank_kernel(j: _FloatArray, relative_tolerance: float = 1e-6) -> dict[str, Any]: ...
def identifiability(
    probe_map: _ProbeMapLike,
    x: _FloatArray,
    relative_step: float = 1e-6,
    relative_tolerance: float = 1e-6,
) -> dict[str, Any]: ...
def principal_angles(a: _FloatArray, b: _FloatArray) -> _ArrayF: ...

# BEGIN gen_surface all (generated from crates/python/surface.toml: do not edit)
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
# END gen_surface all
