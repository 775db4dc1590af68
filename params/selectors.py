"""Expert selector parameters (paper section IV; DESIGN.md section 6)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from params.base import Section


class VBLLParams(Section):
    """Multi-head VBLL, eq. (9)-(15) [P]."""

    sigma_beta2: float = Field(1.0, gt=0.0)
    """Prior variance sigma_beta^2 of each head's weights, eq. (9) [P]."""
    sigma_eta2_init: float = Field(1.0, gt=0.0)
    """Initial noise variance sigma_eta,k^2, in standardized reward units if standardized [R]."""
    learn_noise: bool = True
    """Learn sigma_eta,k^2 as part of Theta_k, eq. (11) [P]; False keeps it at sigma_eta2_init [R]."""
    reward_standardization: Literal["global", "per_head", "none"] = "per_head"
    """Centre and scale rewards per head, over all heads, or not; predictions are in nats [R]."""
    feature_standardization: bool = True
    """Z-score each feature dimension with its training mean and std before fitting [R]."""
    epochs: int = Field(200, ge=1)
    """Passes over the features [R]."""
    batch_size: int = Field(256, ge=1)
    """Mini-batch size B of eq. (12) [R]."""
    lr: float = Field(1e-2, gt=0.0)
    """Adam learning rate, cosine-annealed to zero over training [R]."""
    adam_beta2: float = Field(0.99, gt=0.0, lt=1.0)
    """Adam second-moment decay; below the usual 0.999 so the log-diagonal of L keeps moving as its
    gradient decays geometrically towards the optimum [R]."""


class MLPSelectorParams(Section):
    """Shared settings of the MoE gate, the MLP regressor, MC dropout and NeuraLCB networks [R]."""

    hidden: int = Field(128, ge=1)
    """Hidden width m of the two hidden layers [R]."""
    epochs: int = Field(100, ge=1)
    """Passes over the features [R]."""
    batch_size: int = Field(256, ge=1)
    """Mini-batch size [R]."""
    lr: float = Field(1e-3, gt=0.0)
    """Adam learning rate [R]."""
    weight_decay: float = Field(0.0, ge=0.0)
    """Adam L2 weight decay [R]."""
    dropout: float = Field(0.1, ge=0.0, lt=1.0)
    """Dropout rate of the MC-dropout network [R]."""
    mc_passes: int = Field(20, ge=2)
    """MC-dropout forward passes [P]."""
    neuralcb_beta: float = Field(1.0, gt=0.0)
    """NeuraLCB confidence width multiplier beta [R]."""
    neuralcb_reg: float = Field(1.0, gt=0.0)
    """NeuraLCB ridge regularizer of Lambda [R]."""


class SelectorParams(Section):
    """Every trained selector."""

    vbll: VBLLParams = VBLLParams()
    mlp: MLPSelectorParams = MLPSelectorParams()
    seed: int = Field(0, ge=0)
    """Initialization and batch-order seed [R]."""
    heldout_episodes: int = Field(1, ge=0)
    """Demonstration episodes per (plan, expert), the last by index, kept out of every selector's training
    and scored by `selector_diagnostics` (the encoder still sees them) [R]."""
    counterfactual_standardization: Literal["global", "per_head", "none"] = "per_head"
    """Reward standardization of VBLL-CF (ours), replacing vbll.reward_standardization: with counterfactual
    labels every head sees the same states, so a per-head mean is an expert effect, not episode luck [R]."""
    counterfactual_label: Literal["short", "long"] = "long"
    """Window of the counterfactual labels VBLL-CF (ours) is fitted on: T_act steps (the paper's eq. (8)
    window) or data.counterfactual_horizon steps [R]."""
