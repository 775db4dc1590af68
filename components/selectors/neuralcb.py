"""NeuraLCB baseline (Nguyen-Tang et al. 2021, "Offline Neural Contextual Bandits: Pessimism,
Optimization and Generalization", https://arxiv.org/abs/2111.13807; paper section V-B).

A reward network f(phi)_k (the MLP Regression network, masked MSE) plus a confidence width

    width_k(phi) = beta * sqrt(g_k^T Lambda^-1 g_k),   g_k = d f_k / d theta_last / sqrt(m),
    Lambda = reg * I + sum_n g_{k_n}(phi_n) g_{k_n}(phi_n)^T,

with theta_last the last layer's weights and biases (K (m + 1) numbers) and m the hidden width; the
score is LCB = f - width (rule 'lcb', lambda = 1 [P]). For output k the gradient is ``[h(phi), 1] /
sqrt(m)`` in the block of row k and zero elsewhere, so Lambda is block diagonal and exactly
``Lambda_k = reg * I + sum_{n in N_k} h~_n h~_n^T`` per expert. # DEVIATION [R]: the original
algorithm uses full-network gradients and accumulates Lambda with the parameters of each online
iteration; we use the last layer at the final parameters (DESIGN.md section 6). ``std`` is the width
in nats (the network is fitted in globally standardized reward units).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import torch

from components.experts.experts import K
from components.selectors.base import check_features, check_training_data
from components.selectors.mlp import NetworkSelector, fit_reward_network, network_from_state
from components.selectors.network import MLPNet
from params.selectors import MLPSelectorParams


def last_layer_gradient(h: torch.Tensor) -> torch.Tensor:
    """Nonzero block of d f_k / d theta_last, over sqrt(m): ``h (B, m) -> [h, 1] / sqrt(m) (B, m + 1)``."""
    m = h.shape[1]
    return torch.cat([h, torch.ones_like(h[:, :1])], dim=1) / math.sqrt(m)


@dataclass(frozen=True, eq=False)
class NeuraLCB(NetworkSelector):
    """Fitted reward network with its per-expert design matrices."""

    Lambda: torch.Tensor
    """(K, m + 1, m + 1) float64 blocks Lambda_k."""
    beta: float
    """Width multiplier beta."""

    name: ClassVar[str] = "neuralcb"

    @cached_property
    def _Lambda_inv_factor(self) -> np.ndarray:
        """(K, m + 1, m + 1) C_k with C_k C_k^T = Lambda_k^-1, so g^T Lambda^-1 g = |C_k^T g|^2."""
        chol = np.linalg.cholesky(self.Lambda.numpy())
        eye = np.broadcast_to(np.eye(chol.shape[-1]), chol.shape)
        return np.linalg.solve(chol, eye).transpose(0, 2, 1).copy()

    def predict(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reward ``f (B, K)`` nats and width ``beta sqrt(g^T Lambda^-1 g) (B, K)`` nats, ``phi (B, D)``."""
        phi = check_features(phi, self.net.fc1.in_features)
        with torch.no_grad():
            x = torch.from_numpy(self.standardizer.features(phi))
            h = self.net.hidden_features(x)
            mean_s = self.net.out(h).double().numpy()
            g = last_layer_gradient(h).double().numpy()
        quad = ((g[None] @ self._Lambda_inv_factor) ** 2).sum(-1).T
        return self.standardizer.to_reward_units(mean_s, self.beta * np.sqrt(quad))

    def config(self) -> dict[str, Any]:
        """Network shape and beta."""
        return {**super().config(), "beta": self.beta}

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Network weights, standardizer and Lambda."""
        state = super().state_dict()
        state["Lambda"] = self.Lambda.clone()
        return state

    @classmethod
    def from_state(cls, config: dict[str, Any], state: dict[str, torch.Tensor]) -> NeuraLCB:
        """Rebuild from ``config()`` and ``state_dict()``."""
        net, std = network_from_state(config, state)
        return cls(net, std, state["Lambda"].clone(), float(config["beta"]))


def design_matrices(
    net: MLPNet, phi_s: np.ndarray, k: np.ndarray, n_experts: int, reg: float
) -> torch.Tensor:
    """``Lambda_k = reg * I + sum_{n in N_k} g_n g_n^T``, ``(K, m + 1, m + 1)`` float64.

    Args:
        net: trained network.
        phi_s: (N, D) standardized training features.
        k: (N,) experts.
        n_experts: K.
        reg: ridge regularizer.
    """
    with torch.no_grad():
        g = last_layer_gradient(net.hidden_features(torch.from_numpy(phi_s))).double()
    k_t = torch.as_tensor(k)
    eye = torch.eye(g.shape[1], dtype=torch.float64)
    return torch.stack([reg * eye + g[k_t == j].T @ g[k_t == j] for j in range(n_experts)])


def fit_neuralcb(
    phi: np.ndarray, r: np.ndarray, k: np.ndarray, p: MLPSelectorParams, seed: int, *, n_experts: int = K
) -> NeuraLCB:
    """Fit the reward network (masked MSE), then Lambda from its last-layer gradients on the training set."""
    phi, r, k = check_training_data(phi, r, k, n_experts)
    net, std = fit_reward_network(phi, r, k, p, seed, n_experts)
    Lambda = design_matrices(net, std.features(phi), k, n_experts, p.neuralcb_reg)
    return NeuraLCB(net, std, Lambda, p.neuralcb_beta)
