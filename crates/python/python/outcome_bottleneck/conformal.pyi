from os import PathLike
from typing import Literal, TypedDict, final

import numpy as np
import numpy.typing as npt

from outcome_bottleneck import OutcomeBottleneckError

_Float = npt.NDArray[np.float64] | npt.NDArray[np.float32] | list[float]
_Labels = npt.NDArray[np.bool_] | npt.NDArray[np.integer] | list[int]
_Bools = npt.NDArray[np.bool_] | list[bool]
_Protocol = Literal["one-per-scene", "all-pairs", "selected-action"]
_Regime = Literal["order-statistic", "full-set", "empty-set"]
_Rule = Literal["singleton", "above-threshold"]

# BEGIN gen_surface exceptions (generated from crates/python/surface.toml: do not edit)
class ConformalError(OutcomeBottleneckError):
    """Base class of every conformal error."""

class NonFiniteScoreError(ConformalError):
    """A predicted probability s is NaN or infinite."""

class ScoreOutOfRangeError(ConformalError):
    """A predicted probability s lies outside [0, 1]."""

class InvalidLabelError(ConformalError):
    """A success label is neither 0 nor 1."""

class InvalidAlphaError(ConformalError):
    """alpha is not inside (0, 1)."""

class InvalidLevelError(ConformalError):
    """An ACI level alpha_t is not finite."""

class InvalidGammaError(ConformalError):
    """The ACI step size gamma is not a finite number > 0."""

class InvalidProjectionError(ConformalError):
    """The ACI projection interval is not finite with lower < upper."""

class EmptyCalibrationError(ConformalError):
    """The calibration set is empty."""

class EmptyInputError(ConformalError):
    """A diagnostic was asked of an empty input."""

class CalibrationTooSmallError(ConformalError):
    """n < ceil(1/alpha - 1): refused rather than clamped."""

class ShapeMismatchError(ConformalError):
    """Array lengths or shapes of conformal inputs do not agree
    (outcome_bottleneck.conformal.ShapeMismatchError, a ConformalError)."""

class InvalidWindowError(ConformalError):
    """A window or segment length is 0 or longer than the sequence."""

class InadmissibleScoreError(ConformalError):
    """A calibration score is not admissible for its protocol."""

class CalibrationIoError(ConformalError):
    """calibration.json could not be read or written."""

class CalibrationJsonError(ConformalError):
    """calibration.json is not JSON."""

class CalibrationFieldError(ConformalError):
    """A calibration.json field is missing, mistyped or inconsistent."""

class UnknownProtocolError(ConformalError):
    """A protocol name is not one-per-scene, all-pairs or selected-action."""

class MissingSeedError(ConformalError):
    """The one-per-scene protocol was asked for without a seed."""

# END gen_surface exceptions

class _AciStep(TypedDict):
    t: int
    alpha_t: float
    q_hat: float
    regime: _Regime
    err: bool
    alpha_next_unprojected: float
    alpha_next: float
    projected: bool
    mean_err: float
    anchor_gap: float

class _AciState(TypedDict):
    t: int
    alpha_t: float
    n_err: int
    target: float
    gamma: float
    alpha_1: float
    projection: tuple[float, float] | None

class _SegmentCoverage(TypedDict):
    per_segment: npt.NDArray[np.float64]
    mean: float
    std: float
    dropped: int

class _FilterReport(TypedDict):
    n_scenes: int
    n_pairs: int
    pair_coverage: float
    n_accepted: int
    singleton_precision: float | None
    abstention_rate: float
    retained_fraction: float
    accepted_failure_rate: float

@final
class Filter:
    @property
    def alpha_t(self) -> float: ...
    @property
    def q_hat(self) -> float: ...
    @property
    def regime(self) -> _Regime: ...
    @property
    def rule(self) -> _Rule: ...
    def prediction_set(self, s: float) -> frozenset[int]: ...
    def accepts(self, s: float) -> bool: ...
    def accept_mask(self, s: _Float) -> npt.NDArray[np.bool_]: ...
    def filter(self, s: _Float) -> npt.NDArray[np.int64]: ...
    def covers(self, unit_score: float) -> bool: ...

@final
class Calibration:
    @staticmethod
    def from_scores(protocol: _Protocol, scores: _Float, alpha: float) -> Calibration: ...
    @staticmethod
    def one_per_scene(s: _Float, success: _Labels, alpha: float, seed: int) -> Calibration: ...
    @staticmethod
    def all_pairs(s: _Float, success: _Labels, alpha: float) -> Calibration: ...
    @staticmethod
    def selected_action(s: _Float, success: _Labels, alpha: float) -> Calibration: ...
    @staticmethod
    def read(path: str | PathLike[str]) -> Calibration: ...
    @staticmethod
    def from_json(text: str, path: str = "<string>") -> Calibration: ...
    def write(self, path: str | PathLike[str]) -> None: ...
    def to_json(self) -> str: ...
    def with_bundle_hash(self, bundle_hash: str | None) -> Calibration: ...
    @property
    def alpha(self) -> float: ...
    @property
    def protocol(self) -> _Protocol: ...
    @property
    def descriptive(self) -> bool: ...
    @property
    def n(self) -> int: ...
    @property
    def rank(self) -> int: ...
    @property
    def q_hat(self) -> float: ...
    @property
    def scores(self) -> npt.NDArray[np.float64]: ...
    @property
    def seed(self) -> int | None: ...
    @property
    def bundle_hash(self) -> str | None: ...
    def filter(self, alpha_t: float | None = None) -> Filter: ...

@final
class Aci:
    def __new__(
        cls,
        calibration: Calibration,
        gamma: float,
        target: float | None = None,
        alpha_1: float | None = None,
        projection: tuple[float, float] | None = None,
    ) -> Aci: ...
    @property
    def alpha_t(self) -> float: ...
    @property
    def t(self) -> int: ...
    def filter(self) -> Filter: ...
    def update(self, err: bool) -> _AciStep: ...
    def observe_score(self, score: float) -> _AciStep: ...
    def observe_pair(self, s: float, success: int) -> _AciStep: ...
    def state(self) -> _AciState: ...

def conformal_rank(n: int, alpha: float) -> int: ...
def min_calibration_size(alpha: float) -> int: ...
def scores(s: _Float, success: _Labels) -> npt.NDArray[np.float64]: ...
def unit_scores(
    protocol: _Protocol, s: _Float, success: _Labels, seed: int | None = None
) -> npt.NDArray[np.float64]: ...
def one_per_scene_choices(n_scenes: int, n_cand: int, seed: int) -> npt.NDArray[np.int64]: ...
def marginal_coverage(covered: _Bools) -> float: ...
def worst_window_coverage(covered: _Bools, window: int) -> tuple[float, int]: ...
def segment_coverage(covered: _Bools, segment_len: int) -> _SegmentCoverage: ...
def evaluate(filter: Filter, s: _Float, success: _Labels) -> _FilterReport: ...

# BEGIN gen_surface all (generated from crates/python/surface.toml: do not edit)
__all__ = [
    "Aci",
    "Calibration",
    "CalibrationFieldError",
    "CalibrationIoError",
    "CalibrationJsonError",
    "CalibrationTooSmallError",
    "ConformalError",
    "EmptyCalibrationError",
    "EmptyInputError",
    "Filter",
    "InadmissibleScoreError",
    "InvalidAlphaError",
    "InvalidGammaError",
    "InvalidLabelError",
    "InvalidLevelError",
    "InvalidProjectionError",
    "InvalidWindowError",
    "MissingSeedError",
    "NonFiniteScoreError",
    "ScoreOutOfRangeError",
    "ShapeMismatchError",
    "UnknownProtocolError",
    "conformal_rank",
    "evaluate",
    "marginal_coverage",
    "min_calibration_size",
    "one_per_scene_choices",
    "scores",
    "segment_coverage",
    "unit_scores",
    "worst_window_coverage",
]
# END gen_surface all
