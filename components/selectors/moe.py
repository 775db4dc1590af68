"""MoE Selection baseline (paper section V-B): a softmax MLP gate predicting the generating expert.

The gate is trained with cross-entropy on ``k``, ignoring rewards, and selects
``argmax_k p(k | phi)`` (rule 'greedy' on the probabilities). Features are z-scored as for every selector
when ``StandardizationParams.features`` is set; the gate has no reward head, so the reward part is unused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from components.experts.experts import K
from components.selectors.base import Standardizer, check_features, check_training_data
from components.selectors.mlp import NetworkSelector
from components.selectors.network import MLPNet, init_network, train_network
from params.selectors import MLPSelectorParams, StandardizationParams


@dataclass(frozen=True, eq=False)
class MoEGate(NetworkSelector):
    """Fitted softmax gate; the network outputs logits, the standardizer's reward fields are unused."""

    name: ClassVar[str] = "moe"

    def predict(self, phi: np.ndarray) -> tuple[np.ndarray, None]:
        """Class probabilities ``(B, K)`` for ``phi (B, D)``, and no width."""
        phi = check_features(phi, self.net.fc1.in_features)
        with torch.no_grad():
            logits = self.net(torch.from_numpy(self.standardizer.features(phi)))
        return torch.softmax(logits.double(), dim=1).numpy(), None


def fit_moe_gate(
    phi: np.ndarray,
    r: np.ndarray,
    k: np.ndarray,
    p: MLPSelectorParams,
    seed: int,
    *,
    standardization: StandardizationParams,
    n_experts: int = K,
) -> MoEGate:
    """Fit the gate by cross-entropy on the generating expert ``k (N,)``; ``r`` is checked but unused.

    Reads only ``standardization.features`` (the gate predicts no reward).
    """
    phi, r, k = check_training_data(phi, r, k, n_experts)
    std = Standardizer.fit(phi, r, k, n_experts, "none", standardization.features)
    k_t = torch.as_tensor(k)
    gen = torch.Generator().manual_seed(seed)
    net = MLPNet(phi.shape[1], p.hidden, n_experts)
    init_network(net, gen)
    train_network(net, std.features(phi), lambda out, idx: F.cross_entropy(out, k_t[idx]), p, gen)
    return MoEGate(net, std)
