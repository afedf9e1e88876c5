"""Pairwise split-conformal filtering, anchored ACI, diagnostics and the
selected-action calibrator (Rust crate ``conformal``).

Re-exports ``outcome_bottleneck._native.conformal``; every computation lives in
Rust. Each Rust error variant is one exception class below, all subclasses of
:class:`ConformalError` (a :class:`ValueError`).
"""

from outcome_bottleneck._native import conformal as _native

Calibration = _native.Calibration
Filter = _native.Filter
Aci = _native.Aci
conformal_rank = _native.conformal_rank
min_calibration_size = _native.min_calibration_size
scores = _native.scores
unit_scores = _native.unit_scores
one_per_scene_choices = _native.one_per_scene_choices
marginal_coverage = _native.marginal_coverage
worst_window_coverage = _native.worst_window_coverage
segment_coverage = _native.segment_coverage
evaluate = _native.evaluate

ConformalError = _native.ConformalError
NonFiniteScoreError = _native.NonFiniteScoreError
ScoreOutOfRangeError = _native.ScoreOutOfRangeError
InvalidLabelError = _native.InvalidLabelError
InvalidAlphaError = _native.InvalidAlphaError
InvalidLevelError = _native.InvalidLevelError
InvalidGammaError = _native.InvalidGammaError
InvalidProjectionError = _native.InvalidProjectionError
EmptyCalibrationError = _native.EmptyCalibrationError
EmptyInputError = _native.EmptyInputError
CalibrationTooSmallError = _native.CalibrationTooSmallError
ShapeMismatchError = _native.ShapeMismatchError
InvalidWindowError = _native.InvalidWindowError
InadmissibleScoreError = _native.InadmissibleScoreError
CalibrationIoError = _native.CalibrationIoError
CalibrationJsonError = _native.CalibrationJsonError
CalibrationFieldError = _native.CalibrationFieldError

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
    "NonFiniteScoreError",
    "ScoreOutOfRangeError",
    "ShapeMismatchError",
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
