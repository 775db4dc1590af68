"""MLP Regression baseline (paper section V-B): deterministic multi-head reward MLP.

Output k predicts the reward of eq. (8) for expert k; the loss is the squared error of the observed
expert's output only (masked MSE). Selection is the best predicted reward (rule 'greedy'), i.e. the
lowest predicted NLL. Rewards and features are fitted in the units of the one ``Standardizer`` every
reward selector shares (``base.py``: by default one mean and std for all heads), exactly as for VBLL;
predictions come back in nats. The fitting helpers here are reused by the MC-dropout and NeuraLCB
selectors, which share the network.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from components.experts.experts import K
from components.selectors.base import Standardizer, check_features, check_training_data
from components.selectors.network import MLPNet, init_network, train_network
from params.selectors import MLPSelectorParams, StandardizationParams


def masked_mse(out: torch.Tensor, r: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of ``(out[n, k_n] - r_n)^2``: ``out (B, K)``, ``r (B,)``, ``k (B,)`` int64."""
    return ((out.gather(1, k[:, None]).squeeze(1) - r) ** 2).mean()


def fit_reward_network(
    phi: np.ndarray,
    r: np.ndarray,
    k: np.ndarray,
    p: MLPSelectorParams,
    seed: int,
    n_experts: int,
    standardization: StandardizationParams,
    dropout: float = 0.0,
) -> tuple[MLPNet, Standardizer]:
    """Train a K-output reward MLP on masked MSE in standardized units.

    Args:
        phi: (N, D) frozen features.
        r: (N,) rewards of eq. (8), nats.
        k: (N,) experts.
        p: network settings.
        seed: initialization, batch order and dropout-mask seed.
        n_experts: K.
        standardization: the reward and feature standardization shared by every selector.
        dropout: training dropout rate.

    Returns:
        The trained network (eval mode) and the standardizer it was fitted in.
    """
    phi, r, k = check_training_data(phi, r, k, n_experts)
    std = Standardizer.from_params(phi, r, k, n_experts, standardization)
    r_s = torch.as_tensor(std.rewards(r, k), dtype=torch.float32)
    k_t = torch.as_tensor(k)
    gen = torch.Generator().manual_seed(seed)
    net = MLPNet(phi.shape[1], p.hidden, n_experts)
    init_network(net, gen)
    train_network(
        net, std.features(phi), lambda out, idx: masked_mse(out, r_s[idx], k_t[idx]), p, gen, dropout
    )
    return net, std


def network_state(net: MLPNet, std: Standardizer) -> dict[str, torch.Tensor]:
    """Network weights under ``net.`` and standardizer arrays under ``std.``."""
    state = {"net." + n: t.detach().clone() for n, t in net.state_dict().items()}
    state.update(std.state_dict("std."))
    return state


def network_from_state(config: dict[str, Any], state: dict[str, torch.Tensor]) -> tuple[MLPNet, Standardizer]:
    """Inverse of ``network_state`` given ``config`` with 'd', 'hidden', 'n_experts'."""
    net = MLPNet(config["d"], config["hidden"], config["n_experts"])
    net.load_state_dict({n[4:]: t for n, t in state.items() if n.startswith("net.")})
    net.eval()
    return net, Standardizer.from_state_dict(state, "std.")


@dataclass(frozen=True, eq=False)
class NetworkSelector:
    """The shell every MLP-based selector shares: a network, its standardizer, ``scores = predict`` and the
    ``(config, state_dict)`` round trip. Subclasses define ``predict`` and extend config and state."""

    net: MLPNet
    """Trained network, standardized units."""
    standardizer: Standardizer
    """Feature (and reward) standardization."""

    name: ClassVar[str] = ""

    def scores(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``predict(phi)``."""
        return self.predict(phi)

    def config(self) -> dict[str, Any]:
        """Network shape."""
        return {
            "name": self.name,
            "d": self.net.fc1.in_features,
            "hidden": self.net.fc1.out_features,
            "n_experts": self.net.out.out_features,
        }

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Network weights and standardizer."""
        return network_state(self.net, self.standardizer)

    @classmethod
    def from_state(cls, config: dict[str, Any], state: dict[str, torch.Tensor]) -> NetworkSelector:
        """Rebuild from ``config()`` and ``state_dict()``."""
        return cls(*network_from_state(config, state))


@dataclass(frozen=True, eq=False)
class MLPRegressor(NetworkSelector):
    """Fitted deterministic reward MLP."""

    name: ClassVar[str] = "mlp"

    def predict(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted rewards ``mean (B, K)`` nats for ``phi (B, D)``; ``std (B, K)`` = 0 (point estimate)."""
        phi = check_features(phi, self.net.fc1.in_features)
        with torch.no_grad():
            mean_s = self.net(torch.from_numpy(self.standardizer.features(phi))).double().numpy()
        return self.standardizer.to_reward_units(mean_s, np.zeros_like(mean_s))


def fit_mlp_regressor(
    phi: np.ndarray,
    r: np.ndarray,
    k: np.ndarray,
    p: MLPSelectorParams,
    seed: int,
    *,
    standardization: StandardizationParams,
    n_experts: int = K,
) -> MLPRegressor:
    """Fit the MLP Regression baseline (masked MSE); deterministic given ``seed``."""
    return MLPRegressor(*fit_reward_network(phi, r, k, p, seed, n_experts, standardization))
