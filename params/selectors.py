"""Expert selector parameters (paper section IV; DESIGN.md section 6)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from params.base import Section

VBLLSolver = Literal["closed_form", "adam"]
"""How the VBLL heads maximize eq. (12) (``VBLLParams.solver``)."""
RewardStandardization = Literal["shared", "per_head", "none"]
"""How reward heads are standardized (``StandardizationParams.rewards``)."""
NeuraLCBGradient = Literal["network", "last_layer"]
"""Which parameters the NeuraLCB width differentiates (``MLPSelectorParams.neuralcb_gradient``)."""


class VBLLParams(Section):
    """Multi-head VBLL, eq. (9)-(15) [P]."""

    sigma_beta2: float = Field(1.0, gt=0.0)
    """Prior variance sigma_beta^2 of each head's weights, eq. (9) [P]."""
    sigma_eta2_init: float = Field(1.0, gt=0.0)
    """Initial noise variance sigma_eta,k^2, in the standardized reward units of ``selectors.standardization``
    [R]."""
    learn_noise: bool = True
    """Learn sigma_eta,k^2 as part of Theta_k, eq. (11) [P]; False keeps it at sigma_eta2_init [R]."""
    solver: VBLLSolver = "closed_form"
    """'closed_form': maximize eq. (12) exactly, per head, by coordinate ascent between the conjugate
    posterior q and sigma_eta,k^2 (one conjugate step when the noise is not learned); 'adam': the mini-batch
    gradient fit of the same objective, kept to check the closed form and as the paper-like training [R]."""
    closed_form_iterations: int = Field(200, ge=1)
    """Most coordinate-ascent iterations per head of solver 'closed_form' [R]."""
    closed_form_tol: float = Field(1e-10, gt=0.0)
    """Solver 'closed_form' stops when an iteration changes sigma_eta,k^2 by less than this, relative [R]."""
    epochs: int = Field(200, ge=1)
    """Passes over the features, solver 'adam' [R]."""
    batch_size: int = Field(256, ge=1)
    """Mini-batch size B of eq. (12), solver 'adam' [R]."""
    lr: float = Field(1e-2, gt=0.0)
    """Adam learning rate, cosine-annealed to zero over training, solver 'adam' [R]."""
    adam_beta2: float = Field(0.99, gt=0.0, lt=1.0)
    """Adam second-moment decay, solver 'adam'; below the usual 0.999 so the log-diagonal of L keeps moving
    as its gradient decays geometrically towards the optimum [R]."""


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
    """NeuraLCB confidence width multiplier beta, in standardized reward units [R]."""
    neuralcb_reg: float = Field(1.0, gt=0.0)
    """NeuraLCB regularizer lambda_0 of Lambda = lambda_0 I + sum g g^T, g = gradient / sqrt(m) [R]."""
    neuralcb_gradient: NeuraLCBGradient = "network"
    """Gradients of the NeuraLCB width: 'network', every parameter with a diagonal Lambda (the NTK-based
    width of Nguyen-Tang et al. 2021 and of the paper's section V-B); 'last_layer', the last layer only
    with an exact Lambda, a DEVIATION [R] (its width is a small fraction of the network one and almost
    never changes the greedy choice) [P][R]."""


class StandardizationParams(Section):
    """The reward and feature standardization every reward head of every selector is fitted in
    (components/selectors/base.py; DESIGN.md section 6, "Reward scale") [R]."""

    rewards: RewardStandardization = "shared"
    """'shared': one mean and std over all samples, the same for every head; 'per_head': each expert's own
    mean and std, a DEVIATION [R] kept for comparison only (it turns the mean reward of an expert's
    demonstration worlds into a fixed preference for that expert); 'none': raw nats, eq. (9) as printed
    (its zero-mean prior then pulls every head towards 0 nats) [R]."""
    features: bool = True
    """Z-score each feature dimension with the mean and std of all training samples [R]."""


OnlineRule = Literal["lcb", "ucb", "ts"]
"""Exploration rule of the online VBLL deployment rounds (``OnlineVBLLParams.rule``)."""


class OnlineVBLLParams(Section):
    """Online VBLL (ours, the paper's future work; issue 23): the offline VBLL heads deployed under rule
    execution for rounds of episodes on their own seeds, each head's posterior updated in closed form from the
    eq. (8) rewards of the decisions it made (bandit feedback: no branching) [R]."""

    rounds: int = Field(3, ge=1)
    """Deployment rounds; round r deploys the heads after round r - 1 (round 1: the offline heads) [R]."""
    episodes_per_round: int = Field(5, ge=1)
    """Deployment episodes per round, on seeds disjoint from every evaluation seed (``seed``) [R]."""
    rule: OnlineRule = "ucb"
    """Rule choosing the expert during deployment: 'ucb' (optimism, the textbook online choice: LinUCB),
    'lcb' (the paper's pessimism) or 'ts' (Thompson sampling), each on the heads' epistemic width
    sqrt(phi^T Sigma_k phi) (the noise variance never shrinks: components/evaluation/online.py). The
    evaluation of the updated heads always uses the paper's LCB, eq. (16), with ``evaluation.lam`` [R]."""
    weight: float = Field(1.0, ge=0.0)
    """lambda of the deployment rule for 'ucb' / 'lcb' (not ``evaluation.lam``, so editing that re-runs only
    the evaluations of the learned heads, never the deployment); ignored by 'ts' [R]."""
    seed: int = Field(2000, ge=0)
    """Root of the deployment episodes' seeds; must differ from ``data.seed`` and ``evaluation.seed`` [R]."""
    curve_episodes: int = Field(5, ge=1)
    """Paired evaluation episodes per round of the learning curve (``online_vbll_curve``; the first ones of
    the paired seeds) [R]."""


class SelectorParams(Section):
    """Every trained selector."""

    vbll: VBLLParams = VBLLParams()
    mlp: MLPSelectorParams = MLPSelectorParams()
    standardization: StandardizationParams = StandardizationParams()
    """Shared by VBLL, MLP regression, MC dropout and NeuraLCB (MoE reads only ``features``)."""
    seed: int = Field(0, ge=0)
    """Initialization and batch-order seed [R]."""
    heldout_episodes: int = Field(1, ge=0)
    """Demonstration episodes per (plan, expert), the last by index, kept out of every selector's training
    and scored by `selector_diagnostics` (the encoder still sees them) [R]."""
    counterfactual_standardization: RewardStandardization = "per_head"
    """Reward standardization of VBLL-CF (ours), in place of standardization.rewards: with counterfactual
    labels every head sees the same states, so a per-head mean is the expert's effect on those states, not
    the luck of its own demonstration worlds [R]."""
    online: OnlineVBLLParams = OnlineVBLLParams()
    """Online VBLL under rule execution (ours) [R]."""
    counterfactual_label: Literal["short", "long"] = "long"
    """Window of the counterfactual labels VBLL-CF (ours) is fitted on: T_act steps (the paper's eq. (8)
    window) or data.counterfactual_horizon steps [R]."""
