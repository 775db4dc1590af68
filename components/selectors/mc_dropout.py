"""MC Dropout baseline (Gal & Ghahramani 2016, https://arxiv.org/abs/1506.02142; paper section V-B).

The MLP Regression network trained with dropout; at test time T = ``mc_passes`` stochastic forward
passes give the predictive mean and std of each expert's reward, scored with LCB (lambda = 1 [P]).
The std is the spread of the passes only (epistemic part; no observation-noise term) [R].
By default the T dropout masks are drawn once from the fit seed and kept in the state dict, so every
decision uses the same T thinned networks and the scores are a deterministic function of phi [R];
pass a generator to draw fresh masks instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from components.experts.experts import K
from components.selectors.base import check_features
from components.selectors.mlp import NetworkSelector, fit_reward_network, network_from_state
from components.selectors.network import DropoutMasks, dropout_masks
from params.selectors import MLPSelectorParams, StandardizationParams


@dataclass(frozen=True, eq=False)
class MCDropoutRegressor(NetworkSelector):
    """Fitted dropout network with its T test-time masks."""

    masks: DropoutMasks
    """Two ``(T, m)`` inverted-dropout masks, one row per MC pass."""
    dropout: float
    """Dropout rate the masks were drawn with."""

    name: ClassVar[str] = "mc_dropout"

    @property
    def mc_passes(self) -> int:
        """T."""
        return self.masks[0].shape[0]

    def predict(
        self, phi: np.ndarray, generator: torch.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std over T passes, ``(B, K)`` nats each, for ``phi (B, D)``.

        Args:
            phi: (B, D) features.
            generator: draw T fresh masks per context from it; None uses the stored masks.
        """
        phi = check_features(phi, self.net.fc1.in_features)
        B, T, m = phi.shape[0], self.mc_passes, self.net.fc1.out_features
        x = torch.from_numpy(self.standardizer.features(phi)).repeat(T, 1)
        if generator is None:
            masks = tuple(mask.repeat_interleave(B, dim=0) for mask in self.masks)
        else:
            masks = dropout_masks(T * B, m, self.dropout, generator)
        with torch.no_grad():
            out = self.net(x, masks).double().reshape(T, B, -1).numpy()
        return self.standardizer.to_reward_units(out.mean(0), out.std(0, ddof=1))

    def config(self) -> dict[str, Any]:
        """Network shape, dropout rate and T."""
        return {**super().config(), "dropout": self.dropout, "mc_passes": self.mc_passes}

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Network weights, standardizer and the two mask tables."""
        state = super().state_dict()
        state["masks.0"], state["masks.1"] = (mask.clone() for mask in self.masks)
        return state

    @classmethod
    def from_state(cls, config: dict[str, Any], state: dict[str, torch.Tensor]) -> MCDropoutRegressor:
        """Rebuild from ``config()`` and ``state_dict()``."""
        net, std = network_from_state(config, state)
        masks = (state["masks.0"].clone(), state["masks.1"].clone())
        for layer, table in enumerate(masks):
            if table.shape[0] != config["mc_passes"]:
                raise ValueError(
                    f"mask table {layer} has {table.shape[0]} passes, config says {config['mc_passes']}"
                )
        return cls(net, std, masks, float(config["dropout"]))


def fit_mc_dropout(
    phi: np.ndarray,
    r: np.ndarray,
    k: np.ndarray,
    p: MLPSelectorParams,
    seed: int,
    *,
    standardization: StandardizationParams,
    n_experts: int = K,
) -> MCDropoutRegressor:
    """Fit the dropout regressor (masked MSE, rate ``p.dropout``) and draw its ``p.mc_passes`` masks."""
    if p.dropout <= 0.0:
        raise ValueError("MC dropout needs p.dropout > 0")
    net, std = fit_reward_network(phi, r, k, p, seed, n_experts, standardization, dropout=p.dropout)
    masks = dropout_masks(p.mc_passes, p.hidden, p.dropout, torch.Generator().manual_seed(seed + 1))
    return MCDropoutRegressor(net, std, masks, p.dropout)
