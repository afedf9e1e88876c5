from collections.abc import Sequence
from os import PathLike
from typing import final

import numpy as np
import numpy.typing as npt

# BEGIN gen_surface exceptions (generated from crates/python/surface.toml: do not edit)
class OutcomeBottleneckError(ValueError):
    """Root of every outcome_bottleneck exception (a ValueError)."""

class HeadError(OutcomeBottleneckError):
    """Base class of every outcome-head error."""

class BundleIoError(HeadError):
    """A bundle file could not be read."""

class BundleJsonError(HeadError):
    """A bundle JSON file is invalid."""

class SchemaVersionError(HeadError):
    """head.json has an unknown schema_version."""

class InvalidFieldError(HeadError):
    """A head.json field holds an unusable value."""

class SafetensorsError(HeadError):
    """head.safetensors is truncated or malformed."""

class MissingTensorError(HeadError):
    """A tensor the head needs is absent."""

class UnexpectedTensorError(HeadError):
    """head.safetensors holds an unknown tensor."""

class ShapeMismatchError(HeadError):
    """A bundle tensor has the wrong shape (outcome_bottleneck.ShapeMismatchError, a HeadError; input
    arrays raise InputShapeError)."""

class DtypeMismatchError(HeadError):
    """A tensor is not float32."""

class NonFiniteWeightError(HeadError):
    """A weight is NaN or infinite."""

class HashMismatchError(HeadError):
    """A file differs from its manifest.json hash."""

class InputShapeError(HeadError):
    """An input array has the wrong shape."""

class InvalidArgumentError(HeadError):
    """A scalar argument is out of range."""

class NonFiniteInputError(HeadError):
    """An input array holds NaN or infinity."""

class GripperOutOfRangeError(HeadError):
    """A gripper descriptor component lies outside the family the head was trained on."""

class GripperError(HeadError):
    """A gripper-conditioned head was used without its gripper, or a one-gripper head was given one."""

class ProbeDivergedError(HeadError):
    """A probe update left the finite range."""

# END gen_surface exceptions

_F32 = npt.NDArray[np.float32]
_Float = npt.NDArray[np.float32] | npt.NDArray[np.float64]

@final
class Mixture:
    @property
    def z(self) -> _F32: ...
    @property
    def outputs(self) -> _F32: ...
    @property
    def s(self) -> _F32: ...
    @property
    def v(self) -> _F32: ...

@final
class Head:
    @staticmethod
    def load(dir: str | PathLike[str]) -> Head: ...
    @property
    def latent_dim(self) -> int: ...
    def with_gripper(self, g: Sequence[float]) -> Head: ...
    @property
    def gripper(self) -> list[float] | None: ...
    @property
    def gripper_names(self) -> list[str] | None: ...
    @property
    def n_parameters(self) -> int: ...
    def flops(self, k: int, n_a: int) -> float: ...
    def forward(self, z: _Float, a: _Float) -> _F32: ...
    def mixture(
        self, mu: _Float, logvar: _Float, actions: _Float, k: int, seed: int, stream: int = 0
    ) -> Mixture: ...
    def probe_gradient(
        self,
        prior_mu: _Float,
        prior_logvar: _Float,
        q_mu: _Float,
        q_logvar: _Float,
        eps: _Float,
        action: _Float,
        success: bool,
        margin: float,
        slip: float,
        lambda_: float = 1.0,
    ) -> tuple[float, _F32, _F32]: ...
    def assimilate_probe(
        self,
        mu: _Float,
        logvar: _Float,
        action: _Float,
        success: bool,
        margin: float,
        slip: float,
        steps: int = 5,
        samples: int = 16,
        step_size: float = 0.05,
        trust_radius: float = 0.5,
        lambda_: float = 1.0,
        seed: int = 0,
        stream: int = 0,
    ) -> tuple[_F32, _F32, list[float]]: ...

@final
class Acquisition:
    @staticmethod
    def load(dir: str | PathLike[str]) -> Acquisition: ...
    @property
    def latent_dim(self) -> int: ...
    @property
    def n_viewpoints(self) -> int: ...
    @property
    def hidden(self) -> list[int]: ...
    @property
    def n_parameters(self) -> int: ...
    def scores(self, mu: _Float, logvar: _Float) -> _F32: ...
    def best_viewpoint(self, mu: _Float, logvar: _Float) -> int: ...

def sample_latents(mu: _Float, logvar: _Float, k: int, seed: int, stream: int = 0) -> _F32: ...
def sample_rho(
    n: int,
    seed: int,
    seq: int,
    translation_min_m: Sequence[float] | None = None,
    translation_max_m: Sequence[float] | None = None,
    rotation: str = "top-down",
    width_min_m: float | None = None,
    width_max_m: float | None = None,
) -> _F32: ...
def log_lik(
    outputs: _Float, success: npt.NDArray[np.bool_], margin: _Float, slip: _Float
) -> npt.NDArray[np.float64]: ...
def d_marg(log_p: list[float]) -> float: ...
def d_post(log_p: list[float]) -> float: ...
def fma_peak_gflops() -> tuple[float, int] | None: ...

# BEGIN gen_surface all (generated from crates/python/surface.toml: do not edit)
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
# END gen_surface all
