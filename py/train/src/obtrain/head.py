"""The outcome head p_psi(y | z, a): the PyTorch reference of the trainable head.

Layout (paper, "Corpus, Architecture, and Training"; the Rust crate
``outcome-head`` implements the same function for inference)::

    x     = (a - action_mean) / action_std
    e     = silu(A_L ... silu(A_1 x + a_1) ... + a_L)      action MLP
    gamma = 1 + W_g z + b_g,  beta = W_b z + b_b           FiLM on z
    h     = gamma * e + beta                               applied once
    h     = silu(T_i h + t_i) for each trunk layer
    out   = W_o h + b_o                                    6 outputs
"""

from __future__ import annotations

import torch
from torch import nn

from obtrain.config import HeadConfig


class Film(nn.Module):
    """Feature-wise linear modulation parameters from the latent z."""

    def __init__(self, latent_dim: int, width: int) -> None:
        super().__init__()
        self.gamma = nn.Linear(latent_dim, width)
        self.beta = nn.Linear(latent_dim, width)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return 1.0 + self.gamma(z), self.beta(z)


class OutcomeHead(nn.Module):
    """p_psi(y | z, a) with the six outputs of DESIGN §3.

    The action normalisation ``action_mean``/``action_std`` are buffers of the
    model (set them with :meth:`set_action_normalisation` from training data);
    export writes them to ``head.json``.
    """

    action_mean: torch.Tensor
    action_std: torch.Tensor

    def __init__(self, config: HeadConfig | None = None) -> None:
        super().__init__()
        self.config = config or HeadConfig()
        c = self.config
        self.register_buffer("action_mean", torch.zeros(c.action_dim))
        self.register_buffer("action_std", torch.ones(c.action_dim))
        layers: list[nn.Module] = []
        n_in = c.action_dim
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
        if torch.any(std <= 0):
            raise ValueError("action_std must be positive")
        self.action_mean.copy_(mean.to(self.action_mean))
        self.action_std.copy_(std.to(self.action_std))

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def embed_actions(self, a: torch.Tensor) -> torch.Tensor:
        """Action embedding e(a), once per action: (..., 7) -> (..., E)."""
        h = (a - self.action_mean) / self.action_std
        for layer in self.action:
            h = self.act(layer(h))
        return h

    def head_from_film(self, gamma: torch.Tensor, beta: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        h = gamma * e + beta
        for layer in self.trunk:
            h = self.act(layer(h))
        out: torch.Tensor = self.out(h)
        return out

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Outputs for matching pairs: z (..., d) and a (..., 7) broadcast to (..., 6)."""
        gamma, beta = self.film(z)
        return self.head_from_film(gamma, beta, self.embed_actions(a))

    def cross(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """The K x N_a cross product: z (K, d), a (N_a, 7) -> (K, N_a, 6).

        FiLM parameters are computed once per z and the embedding once per a,
        as in the Rust crate.
        """
        gamma, beta = self.film(z)
        e = self.embed_actions(a)
        return self.head_from_film(gamma[:, None, :], beta[:, None, :], e[None, :, :])
