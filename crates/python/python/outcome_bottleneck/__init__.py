"""Python bindings of the outcome-bottleneck Rust crates.

- :class:`Head` (crate ``outcome-head``): load a bundle's outcome head, run it on
  the K x N_a cross product, draw reproducible latent samples, mixture s and v.
- :class:`Acquisition` (crate ``outcome-head``): the bundle's acquisition
  regressor alpha_omega(mu, logvar, b) over all viewpoints (docs/sensing.md).
- :mod:`outcome_bottleneck.conformal` (crate ``conformal``) and
  :mod:`outcome_bottleneck.wrench` (crate ``wrench``).

The bindings only convert types and errors; each Rust error variant is one
exception class here. Every exception derives from :class:`OutcomeBottleneckError`
(a :class:`ValueError`) through its area's base: :class:`HeadError`,
:class:`outcome_bottleneck.conformal.ConformalError` and
:class:`outcome_bottleneck.wrench.WrenchError`.
"""

# BEGIN gen_surface reexports (generated from crates/python/surface.toml: do not edit)
from outcome_bottleneck._native import (
    Acquisition,
    BundleIoError,
    BundleJsonError,
    DtypeMismatchError,
    GripperError,
    GripperOutOfRangeError,
    HashMismatchError,
    Head,
    HeadError,
    InputShapeError,
    InvalidArgumentError,
    InvalidFieldError,
    MissingTensorError,
    Mixture,
    NonFiniteInputError,
    NonFiniteWeightError,
    OutcomeBottleneckError,
    ProbeDivergedError,
    SafetensorsError,
    SchemaVersionError,
    ShapeMismatchError,
    UnexpectedTensorError,
    d_marg,
    d_post,
    fma_peak_gflops,
    log_lik,
    sample_latents,
    sample_rho,
)

__all__ = [
    "Acquisition",
    "BundleIoError",
    "BundleJsonError",
    "DtypeMismatchError",
    "GripperError",
    "GripperOutOfRangeError",
    "HashMismatchError",
    "Head",
    "HeadError",
    "InputShapeError",
    "InvalidArgumentError",
    "InvalidFieldError",
    "MissingTensorError",
    "Mixture",
    "NonFiniteInputError",
    "NonFiniteWeightError",
    "OutcomeBottleneckError",
    "ProbeDivergedError",
    "SafetensorsError",
    "SchemaVersionError",
    "ShapeMismatchError",
    "UnexpectedTensorError",
    "d_marg",
    "d_post",
    "fma_peak_gflops",
    "log_lik",
    "sample_latents",
    "sample_rho",
]
# END gen_surface reexports
