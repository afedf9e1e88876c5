"""The outcome head p_psi(y | z, a): the PyTorch reference of the trainable head.

Layout (paper, "Corpus, Architecture, and Training"; the Rust crate
``outcome-head`` implements the same function for inference)::

    x     = ((phi(a) - action_mean) / action_std,         phi: the action chart
             (g - gripper_mean) / gripper_std)            g: the gripper descriptor (optional)
    e     = silu(A_L ... silu(A_1 x + a_1) ... + a_L)      action MLP
    gamma = 1 + W_g z + b_g,  beta = W_b z + b_b           FiLM on z
    h     = gamma * e + beta                               applied once
    h     = silu(T_i h + t_i) for each trunk layer
    out   = W_o h + b_o                                    6 outputs

The action chart phi (``HeadConfig.action_features``, ``head.json``
``action_features``): ``axis_angle`` is the identity on a = (t_a, r_a, w);
``rot6d`` maps it to (t_a, R e_1, R e_3, w), 10 features, R = exp([r_a]_x).
Axis-angle jumps at rotation angle pi (+pi n and -pi n are one rotation, and
every top-down grasp has angle pi); the two columns of R do not.
:func:`action_features` is the one implementation in Python, the Rust crate's
``features.rs`` evaluates the same expressions in f32.

The gripper descriptor g (``HeadConfig.gripper_names``, issue 19): a head conditioned on the gripper
reads the normalised g after the action's features, the same g for every candidate of a decision;
the family's ranges (``gripper_min``/``gripper_max``) are exported so that a loader refuses a g
outside them. A head without ``gripper_names`` is the head of the one gripper it was trained on.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from obtrain.config import ACTION_FEATURES, HeadConfig

#: Below this squared angle the Rodrigues coefficients use their series (as in the Rust crate).
SMALL_ANGLE_SQ = 1e-6


def rotation_columns(r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The first and third columns of R = exp([r]_x) for axis-angle vectors r (..., 3).

    Rodrigues in the dtype of ``r``: R = cos(t) I + A [r]_x + B r r^T with t = |r|,
    A = sin(t) / t, B = 2 (sin(t/2) / t)^2, cos(t) = 1 - B t^2; for t^2 < 1e-6 the
    series A = 1 - t^2/6, B = 1/2 - t^2/24.
    """
    x, y, z = r.unbind(-1)
    t2 = x * x + y * y + z * z
    small = t2 < SMALL_ANGLE_SQ
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    half = torch.sin(0.5 * t) / t
    a = torch.where(small, 1.0 - t2 / 6.0, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24.0, 2.0 * half * half)
    c = 1.0 - b * t2
    col1 = torch.stack((c + b * x * x, a * z + b * x * y, -a * y + b * x * z), dim=-1)
    col3 = torch.stack((a * y + b * x * z, -a * x + b * y * z, c + b * z * z), dim=-1)
    return col1, col3


def action_features(a: torch.Tensor, chart: str) -> torch.Tensor:
    """The chart's features of actions a (..., 7): (..., 7) for axis_angle, (..., 10) for rot6d."""
    if chart == "axis_angle":
        return a
    if chart == "rot6d":
        col1, col3 = rotation_columns(a[..., 3:6])
        return torch.cat((a[..., :3], col1, col3, a[..., 6:7]), dim=-1)
    raise ValueError(f"action_features must be one of {tuple(ACTION_FEATURES)}, got {chart!r}")


class Film(nn.Module):
    """Feature-wise linear modulation parameters from the latent z."""

    def __init__(self, latent_dim: int, width: int) -> None:
        super().__init__()
        self.gamma = nn.Linear(latent_dim, width)
        self.beta = nn.Linear(latent_dim, width)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return 1.0 + self.gamma(z), self.beta(z)


class OutcomeHead(nn.Module):
    """p_psi(y | z, a) with the six outputs of docs/ARCHITECTURE.md ("The outcome head").

    The action normalisation ``action_mean``/``action_std`` are buffers of the
    model, one value per action feature of the chart (set them with
    :meth:`set_action_normalisation`, or from training actions with
    :meth:`fit_action_normalisation`); export writes them to ``head.json``.
    """

    action_mean: torch.Tensor
    action_std: torch.Tensor
    gripper_mean: torch.Tensor
    gripper_std: torch.Tensor
    gripper_min: torch.Tensor
    gripper_max: torch.Tensor

    def __init__(self, config: HeadConfig | None = None) -> None:
        super().__init__()
        self.config = config or HeadConfig()
        c = self.config
        self.register_buffer("action_mean", torch.zeros(c.feature_dim))
        self.register_buffer("action_std", torch.ones(c.feature_dim))
        g = c.gripper_dim
        # buffers only for a head conditioned on the gripper, so that a head of one gripper has the
        # state dict (and the checkpoints) it had before the descriptor existed
        for name, value in (
            ("gripper_mean", torch.zeros(g)),
            ("gripper_std", torch.ones(g)),
            ("gripper_min", torch.full((g,), -math.inf)),
            ("gripper_max", torch.full((g,), math.inf)),
        ):
            if g:
                self.register_buffer(name, value)
            else:
                setattr(self, name, value)
        layers: list[nn.Module] = []
        n_in = c.input_dim
        for w in c.action_layers:
            layers.append(nn.Linear(n_in, w))
            n_in = w
        self.action = nn.ModuleList(layers)
        self.film = Film(c.latent_dim, n_in)
        trunk: list[nn.Module] = []
        for w in c.trunk_layers:
            trunk.append(nn.Linear(n_in, w))
            n_in = w
        self.trunk = nn.ModuleList(trunk)
        self.out = nn.Linear(n_in, 6)
        self.act = nn.SiLU()

    def set_action_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Sets the per-feature mean/std (``config.feature_dim`` values each)."""
        n = self.config.feature_dim
        if mean.shape != (n,) or std.shape != (n,):
            raise ValueError(
                f"action_mean/action_std need {n} values ({self.config.action_features!r} features), "
                f"got {tuple(mean.shape)} and {tuple(std.shape)}"
            )
        if torch.any(std <= 0):
            raise ValueError("action_std must be positive")
        self.action_mean.copy_(mean.to(self.action_mean))
        self.action_std.copy_(std.to(self.action_std))

    @torch.no_grad()
    def fit_action_normalisation(self, actions: torch.Tensor, min_std: float = 1e-3) -> None:
        """Mean/std of the chart's features of training actions (N, 7), std clamped at ``min_std``."""
        f = self.features(actions.reshape(-1, actions.shape[-1]).double())
        std = f.std(dim=0, correction=0).float().clamp(min=min_std)
        self.set_action_normalisation(f.mean(dim=0).float(), std)

    def set_gripper_family(
        self, mean: torch.Tensor, std: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
    ) -> None:
        """Sets the gripper normalisation (mean, std > 0) and the family's ranges [lo, hi], G values each."""
        n = self.config.gripper_dim
        for name, t in (("mean", mean), ("std", std), ("min", lo), ("max", hi)):
            if t.shape != (n,):
                raise ValueError(
                    f"gripper {name} needs {n} values ({self.config.gripper_names}), got {t.shape}"
                )
        if torch.any(std <= 0) or torch.any(lo > hi):
            raise ValueError("gripper std must be positive and min <= max")
        self.gripper_mean.copy_(mean.to(self.gripper_mean))
        self.gripper_std.copy_(std.to(self.gripper_std))
        self.gripper_min.copy_(lo.to(self.gripper_min))
        self.gripper_max.copy_(hi.to(self.gripper_max))

    def gripper_input(self, g: torch.Tensor | None, batch: tuple[int, ...]) -> torch.Tensor | None:
        """The normalised descriptor broadcast to ``batch`` + (G,), or None for a head of one gripper."""
        if self.config.gripper_dim == 0:
            if g is not None:
                raise ValueError("this head has no gripper descriptor (it is the head of one gripper)")
            return None
        if g is None:
            raise ValueError(f"this head is conditioned on the gripper: pass g ({self.config.gripper_names})")
        return ((g - self.gripper_mean) / self.gripper_std).expand(*batch, self.config.gripper_dim)

    def features(self, a: torch.Tensor) -> torch.Tensor:
        """The chart's features of actions a (..., 7), in the dtype of ``a``."""
        return action_features(a, self.config.action_features)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def embed_actions(self, a: torch.Tensor, g: torch.Tensor | None = None) -> torch.Tensor:
        """Action embedding e(a, g), once per action: (..., 7) -> (..., E); g (G,) or (..., G)."""
        h = (self.features(a) - self.action_mean) / self.action_std
        gn = self.gripper_input(g, tuple(a.shape[:-1]))
        if gn is not None:
            h = torch.cat((h, gn.to(h.dtype)), dim=-1)
        for layer in self.action:
            h = self.act(layer(h))
        return h

    def head_from_film(self, gamma: torch.Tensor, beta: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        h = gamma * e + beta
        for layer in self.trunk:
            h = self.act(layer(h))
        out: torch.Tensor = self.out(h)
        return out

    def forward(self, z: torch.Tensor, a: torch.Tensor, g: torch.Tensor | None = None) -> torch.Tensor:
        """Outputs for matching pairs: z (..., d) and a (..., 7) broadcast to (..., 6); g the gripper
        descriptor of each pair's scene ((..., G) or (G,)) for a head conditioned on it."""
        gamma, beta = self.film(z)
        return self.head_from_film(gamma, beta, self.embed_actions(a, g))

    def cross(self, z: torch.Tensor, a: torch.Tensor, g: torch.Tensor | None = None) -> torch.Tensor:
        """The K x N_a cross product: z (K, d), a (N_a, 7) -> (K, N_a, 6); g (G,) the gripper.

        FiLM parameters are computed once per z and the embedding once per a,
        as in the Rust crate.
        """
        gamma, beta = self.film(z)
        e = self.embed_actions(a, g)
        return self.head_from_film(gamma[:, None, :], beta[:, None, :], e[None, :, :])
