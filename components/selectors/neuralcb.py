"""NeuraLCB baseline (Nguyen-Tang et al. 2021, "Offline Neural Contextual Bandits: Pessimism,
Optimization and Generalization", https://arxiv.org/abs/2111.13807; paper section V-B).

A reward network f(phi)_k (the MLP Regression network, masked MSE) plus a confidence width

    width_k(phi) = beta * sqrt(g_k^T Lambda_k^-1 g_k),   g_k = d f_k(phi) / d theta / sqrt(m),
    Lambda_k = lambda_0 I + sum_{n: k_n = k} g_k(phi_n) g_k(phi_n)^T,

with m the hidden width; the score is LCB = f - width (rule 'lcb', lambda = 1 [P]). Which parameters
theta are differentiated is ``MLPSelectorParams.neuralcb_gradient``:

* 'network' (default): every parameter of the network, P = D m + m + m^2 + m + K m + K numbers, the
  NTK-based width the paper credits for Neuralbandit's "conservative confidence widths". With P in the
  tens of thousands Lambda_k is kept diagonal, as in the authors' ``ApproxNeuraLCBV2``
  (https://github.com/thanhnguyentang/offline_neural_bandits, ``algorithms/neural_offline_bandit.py``).
  Both the diagonal and g^T Lambda^-1 g are computed layer by layer from backpropagated signals (a
  weight's gradient is ``delta a^T``, so its square is ``delta^2 (a^2)^T``): no per-sample P-vector is
  formed.
* 'last_layer': theta is the last layer's weights and biases. For output k the gradient is
  ``[h(phi), 1] / sqrt(m)`` in the block of row k and zero elsewhere, so Lambda is block diagonal and
  exact, ``Lambda_k = lambda_0 I + sum_{n in N_k} h~_n h~_n^T``. DEVIATION [R]: it drops the hidden layers'
  gradients, which carry most of the NTK; on the smoke profile's demonstration states its width is a
  fifth of the network one (0.33 vs 1.73 nats) and nearly the same for every expert, so LCB changes the
  greedy choice at 2 % of the states (network: 24 %).

# DEVIATION [R]: the original algorithm accumulates Lambda with the parameters of each online iteration;
we use the final parameters on the whole offline set (DESIGN.md section 6). ``std`` is the width in nats:
the network is fitted in the shared standardized reward units (``base.py``), and beta is in those units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar, get_args

import numpy as np
import torch

from components.experts.experts import K
from components.selectors.base import check_features, check_training_data
from components.selectors.mlp import NetworkSelector, fit_reward_network, network_from_state
from components.selectors.network import MLPNet
from params.selectors import MLPSelectorParams, NeuraLCBGradient, StandardizationParams

GRADIENTS: tuple[str, ...] = get_args(NeuraLCBGradient)


def last_layer_gradient(h: torch.Tensor) -> torch.Tensor:
    """Nonzero block of d f_k / d theta_last, over sqrt(m): ``h (B, m) -> [h, 1] / sqrt(m) (B, m + 1)``."""
    m = h.shape[1]
    return torch.cat([h, torch.ones_like(h[:, :1])], dim=1) / math.sqrt(m)


def layer_signals(net: MLPNet, x: torch.Tensor, k: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Backpropagated signals of output ``f_{k_n}(x_n)``, one ``(delta (B, out), a (B, in))`` per layer.

    For each Linear layer (fc1, fc2, out) the gradient of f_{k_n} is ``delta_n a_n^T`` for the weight and
    ``delta_n`` for the bias, with ``a`` the layer's input: for ``out``, delta is the one-hot of k_n and a
    the last hidden layer h2; then ``delta_2 = W_out[k_n] * 1[z_2 > 0]`` with a = h1, and
    ``delta_1 = (W_2^T delta_2) * 1[z_1 > 0]`` with a = x (ReLU derivative, no dropout).

    Args:
        net: the reward network.
        x: (B, D) standardized features.
        k: (B,) int64 output of each row.
    """
    with torch.no_grad():
        z1 = net.fc1(x)
        h1 = torch.relu(z1)
        z2 = net.fc2(h1)
        h2 = torch.relu(z2)
        d_out = torch.nn.functional.one_hot(k, net.out.out_features).to(x.dtype)
        d2 = net.out.weight[k] * (z2 > 0)
        d1 = (d2 @ net.fc2.weight) * (z1 > 0)
    return [(d1.double(), x.double()), (d2.double(), h1.double()), (d_out.double(), h2.double())]


def _layers(net: MLPNet) -> list[tuple[int, int]]:
    """(out, in) of fc1, fc2, out: the weight then bias blocks of a flat parameter vector, in
    ``net.named_parameters()`` order."""
    return [(layer.out_features, layer.in_features) for layer in (net.fc1, net.fc2, net.out)]


def _split(flat: torch.Tensor, net: MLPNet) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``flat (K, P)`` -> per layer ``(weight (K, out, in), bias (K, out))`` views (writes reach ``flat``)."""
    if flat.shape[1] != sum(o * i + o for o, i in _layers(net)):
        raise ValueError(f"flat must be (K, P) with P the network's parameter count, got {tuple(flat.shape)}")
    blocks, start = [], 0
    for n_out, n_in in _layers(net):
        W = flat[:, start : start + n_out * n_in].view(flat.shape[0], n_out, n_in)
        start += n_out * n_in
        b = flat[:, start : start + n_out]
        start += n_out
        blocks.append((W, b))
    return blocks


@dataclass(frozen=True, eq=False)
class NeuraLCB(NetworkSelector):
    """Fitted reward network with its per-expert design matrices."""

    Lambda: torch.Tensor
    """float64 Lambda_k per expert: diagonals ``(K, P)`` ('network') or blocks ``(K, m + 1, m + 1)``
    ('last_layer')."""
    beta: float
    """Width multiplier beta, standardized reward units."""
    gradient: NeuraLCBGradient = "network"
    """'network' or 'last_layer' (module docstring)."""

    name: ClassVar[str] = "neuralcb"

    def __post_init__(self) -> None:
        if self.gradient not in GRADIENTS:
            raise ValueError(f"gradient must be one of {GRADIENTS}, got {self.gradient!r}")
        K, m = self.net.out.out_features, self.net.fc1.out_features
        P = sum(t.numel() for t in self.net.parameters())
        want = (K, P) if self.gradient == "network" else (K, m + 1, m + 1)
        if tuple(self.Lambda.shape) != want:
            got = tuple(self.Lambda.shape)
            raise ValueError(f"Lambda must be {want} for gradient {self.gradient!r}, got {got}")

    @cached_property
    def _Lambda_inv_factor(self) -> np.ndarray:
        """(K, m + 1, m + 1) C_k with C_k C_k^T = Lambda_k^-1, so g^T Lambda^-1 g = |C_k^T g|^2."""
        chol = np.linalg.cholesky(self.Lambda.numpy())
        eye = np.broadcast_to(np.eye(chol.shape[-1]), chol.shape)
        return np.linalg.solve(chol, eye).transpose(0, 2, 1).copy()

    @cached_property
    def _Lambda_inverse_blocks(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """'network': ``1 / Lambda_k`` split per layer into weight ``(K, out, in)`` and bias ``(K, out)``."""
        return _split(1.0 / self.Lambda, self.net)

    def _quadratic_form(self, x: torch.Tensor, h: torch.Tensor) -> np.ndarray:
        """``g_k^T Lambda_k^-1 g_k (B, K)`` for standardized ``x (B, D)``, hidden features ``h (B, m)``."""
        if self.gradient == "last_layer":
            g = last_layer_gradient(h).double().numpy()
            return ((g[None] @ self._Lambda_inv_factor) ** 2).sum(-1).T
        # Diagonal Lambda: g^T Lambda^-1 g = sum over layers of (delta^2)^T (1 / Lambda_W) a^2
        # + delta^2 . (1 / Lambda_b), over m for the 1 / sqrt(m) of g; no (B, P) gradient is formed.
        B, K = x.shape[0], self.net.out.out_features
        inverse = self._Lambda_inverse_blocks
        quad = torch.zeros(B, K, dtype=torch.float64)
        for j in range(K):
            signals = layer_signals(self.net, x, torch.full((B,), j, dtype=torch.int64))
            for (delta, a), (W_inv, b_inv) in zip(signals, inverse, strict=True):
                d2 = delta**2
                quad[:, j] += ((d2 @ W_inv[j]) * a**2).sum(1) + d2 @ b_inv[j]
        return (quad / self.net.fc1.out_features).numpy()

    def predict(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reward ``f (B, K)`` nats and width ``beta sqrt(g^T Lambda^-1 g) (B, K)`` nats, ``phi (B, D)``."""
        phi = check_features(phi, self.net.fc1.in_features)
        x = torch.from_numpy(self.standardizer.features(phi))
        with torch.no_grad():
            h = self.net.hidden_features(x)
            mean_s = self.net.out(h).double().numpy()
        quad = self._quadratic_form(x, h)
        return self.standardizer.to_reward_units(mean_s, self.beta * np.sqrt(quad))

    def config(self) -> dict[str, Any]:
        """Network shape, beta and the gradient choice."""
        return {**super().config(), "beta": self.beta, "gradient": self.gradient}

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Network weights, standardizer and Lambda."""
        state = super().state_dict()
        state["Lambda"] = self.Lambda.clone()
        return state

    @classmethod
    def from_state(cls, config: dict[str, Any], state: dict[str, torch.Tensor]) -> NeuraLCB:
        """Rebuild from ``config()`` and ``state_dict()``."""
        net, std = network_from_state(config, state)
        return cls(net, std, state["Lambda"].clone(), float(config["beta"]), str(config["gradient"]))


def design_matrices(
    net: MLPNet, phi_s: np.ndarray, k: np.ndarray, n_experts: int, reg: float, gradient: NeuraLCBGradient
) -> torch.Tensor:
    """``Lambda_k = reg * I + sum_{n in N_k} g_n g_n^T`` per expert, float64.

    Args:
        net: trained network.
        phi_s: (N, D) standardized training features.
        k: (N,) experts.
        n_experts: K.
        reg: regularizer lambda_0.
        gradient: 'network' (returns the diagonals, ``(K, P)``) or 'last_layer' (exact blocks,
            ``(K, m + 1, m + 1)``).
    """
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    x = torch.from_numpy(np.ascontiguousarray(phi_s, dtype=np.float32))
    k_t = torch.as_tensor(k)
    if gradient == "last_layer":
        with torch.no_grad():
            g = last_layer_gradient(net.hidden_features(x)).double()
        eye = torch.eye(g.shape[1], dtype=torch.float64)
        return torch.stack([reg * eye + g[k_t == j].T @ g[k_t == j] for j in range(n_experts)])
    Lambda = torch.full(
        (n_experts, sum(t.numel() for t in net.parameters())), float(reg), dtype=torch.float64
    )
    blocks = _split(Lambda, net)
    m = net.fc1.out_features
    for j in range(n_experts):
        rows = k_t == j
        signals = layer_signals(net, x[rows], k_t[rows])
        for (delta, a), (W, b) in zip(signals, blocks, strict=True):
            # sum_n (delta_n a_n^T)^2 elementwise = (delta^2)^T a^2, over m for g = gradient / sqrt(m).
            W[j] += (delta**2).T @ a**2 / m
            b[j] += (delta**2).sum(0) / m
    return Lambda


def fit_neuralcb(
    phi: np.ndarray,
    r: np.ndarray,
    k: np.ndarray,
    p: MLPSelectorParams,
    seed: int,
    *,
    standardization: StandardizationParams,
    n_experts: int = K,
) -> NeuraLCB:
    """Fit the reward network (masked MSE), then Lambda from its gradients on the training set."""
    phi, r, k = check_training_data(phi, r, k, n_experts)
    net, std = fit_reward_network(phi, r, k, p, seed, n_experts, standardization)
    Lambda = design_matrices(net, std.features(phi), k, n_experts, p.neuralcb_reg, p.neuralcb_gradient)
    return NeuraLCB(net, std, Lambda, p.neuralcb_beta, p.neuralcb_gradient)
