"""Pairwise split-conformal filtering, anchored ACI, diagnostics and the
selected-action calibrator (Rust crate ``conformal``).

Re-exports ``outcome_bottleneck._native.conformal``; every computation lives in
Rust. Each Rust error variant is one exception class below, all subclasses of
:class:`ConformalError` (a :class:`ValueError`).
"""

from outcome_bottleneck._native import conformal as _native

# BEGIN gen_surface reexports (generated from crates/python/surface.toml: do not edit)
Aci = _native.Aci
Calibration = _native.Calibration
CalibrationFieldError = _native.CalibrationFieldError
CalibrationIoError = _native.CalibrationIoError
CalibrationJsonError = _native.CalibrationJsonError
CalibrationTooSmallError = _native.CalibrationTooSmallError
ConformalError = _native.ConformalError
EmptyCalibrationError = _native.EmptyCalibrationError
EmptyInputError = _native.EmptyInputError
Filter = _native.Filter
InadmissibleScoreError = _native.InadmissibleScoreError
InvalidAlphaError = _native.InvalidAlphaError
InvalidGammaError = _native.InvalidGammaError
InvalidLabelError = _native.InvalidLabelError
InvalidLevelError = _native.InvalidLevelError
InvalidProjectionError = _native.InvalidProjectionError
InvalidWindowError = _native.InvalidWindowError
MissingSeedError = _native.MissingSeedError
NonFiniteScoreError = _native.NonFiniteScoreError
ScoreOutOfRangeError = _native.ScoreOutOfRangeError
ShapeMismatchError = _native.ShapeMismatchError
UnknownProtocolError = _native.UnknownProtocolError
conformal_rank = _native.conformal_rank
evaluate = _native.evaluate
marginal_coverage = _native.marginal_coverage
min_calibration_size = _native.min_calibration_size
one_per_scene_choices = _native.one_per_scene_choices
scores = _native.scores
segment_coverage = _native.segment_coverage
unit_scores = _native.unit_scores
worst_window_coverage = _native.worst_window_coverage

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
# END gen_surface reexports
