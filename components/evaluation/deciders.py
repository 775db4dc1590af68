"""Deciders: how each registered method chooses k and its actions at a re-planning step (Algorithm 1, s2-s3).

`make_decider(spec, models)` turns a `MethodSpec` and the loaded models it needs into an object with
`decide(obs, rng) -> Decision`. Lines 4-9 of Algorithm 1 (encode, score every expert, LCB, argmax) are
`SelectorChooser`; lines 10-15 (condition and denoise) are `LearnedDecider`. Every chooser returns the
expert and whether its rule changed Greedy's choice (None where no selector scores the experts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from components.evaluation.branching import OracleDecider
from components.evaluation.registry import MethodSpec
from components.evaluation.rollout import Decision
from components.experts.experts import K
from components.models.policy import ExpertConditionedPolicy
from components.selectors.base import Selector
from components.selectors.registry import choose_expert_and_change
from components.world.observation import Observation
from params.models import DiffusionParams


def obs_batch(obs: Observation, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Batch of one: map (1, T_obs, 4, S, S), targets (1, T_obs, J, F), mask (1, T_obs, J)."""
    return {
        "map": torch.from_numpy(np.ascontiguousarray(obs.map))[None].to(device),
        "targets": torch.from_numpy(np.ascontiguousarray(obs.targets))[None].to(device),
        "target_mask": torch.from_numpy(np.ascontiguousarray(obs.target_mask))[None].to(device),
    }


def torch_generator(rng: np.random.Generator, device: torch.device | str = "cpu") -> torch.Generator:
    """A torch Generator seeded from the method's numpy stream (one per decision, reproducible)."""
    g = torch.Generator(device=device)
    g.manual_seed(int(rng.integers(0, 2**63 - 1)))
    return g


@dataclass(frozen=True)
class Models:
    """What the evaluation of one method may read; fields it does not need stay None."""

    conditioned: ExpertConditionedPolicy | None = None
    """Expert-conditioned EMA checkpoint (actions, and the frozen features every selector reads)."""
    mattdiff: ExpertConditionedPolicy | None = None
    """Unconditioned MATT-Diff EMA checkpoint."""
    selector: Selector | None = None
    """The trained selector of the method's chooser."""


class FixedChooser:
    """Always expert k (Track/Reacq/Explore rows)."""

    def __init__(self, k: int) -> None:
        self.k = k

    def choose(self, phi_fn, rng: np.random.Generator) -> tuple[int, None]:
        return self.k, None


class RandomChooser:
    """Uniform over the experts at every re-planning step (Random rows)."""

    def choose(self, phi_fn, rng: np.random.Generator) -> tuple[int, None]:
        return int(rng.integers(K)), None


class SelectorChooser:
    """Score every expert on phi_W(o) and apply the method's rule (LCB eq. (16)-(17), UCB, TS, Greedy).

    The MoE gate's scores are class probabilities, so its Greedy rule is the argmax of the gate.
    """

    def __init__(self, selector: Selector, rule: str, lam: float | None) -> None:
        self.selector, self.rule, self.lam = selector, rule, lam

    def choose(self, phi_fn, rng: np.random.Generator) -> tuple[int, bool]:
        """k and whether the rule chose another expert than argmax of the predicted mean."""
        phi = phi_fn().detach().cpu().numpy()
        k, changed = choose_expert_and_change(self.selector, self.rule, self.lam or 0.0, phi, rng)
        return int(k[0]), bool(changed[0])


class RuleDecider:
    """Rule-based execution: choose k, then expert k's planner acts for T_act steps."""

    def __init__(self, chooser, policy: ExpertConditionedPolicy | None) -> None:
        self.chooser, self.policy = chooser, policy

    def decide(self, obs: Observation, rng: np.random.Generator) -> Decision:
        def phi_fn() -> torch.Tensor:
            with torch.no_grad():
                return self.policy.features(obs_batch(obs, self.policy.device))

        k, changed = self.chooser.choose(phi_fn, rng)
        return Decision(k, None, changed)


class LearnedDecider:
    """Learning-based execution: choose k (or none, for MATT-Diff), then denoise T_pred actions (eq. 7)."""

    def __init__(self, chooser, policy: ExpertConditionedPolicy, sampler: str, ddim_steps: int) -> None:
        self.chooser, self.policy, self.sampler, self.ddim_steps = chooser, policy, sampler, ddim_steps

    def decide(self, obs: Observation, rng: np.random.Generator) -> Decision:
        with torch.no_grad():
            phi = self.policy.features(obs_batch(obs, self.policy.device))
            k, changed = (None, None) if self.chooser is None else self.chooser.choose(lambda: phi, rng)
            actions = self.policy.sample_from_features(
                phi,
                k,
                torch_generator(rng, self.policy.device),
                self.sampler,
                self.ddim_steps,
            )
        return Decision(k, actions[0].cpu().numpy().astype(np.float64), changed)


def make_decider(spec: MethodSpec, models: Models, sampling: DiffusionParams | None):
    """The decider of one registered method; raises naming the model the method lacks.

    Args:
        sampling: the deployment sampler (`sampler`, `ddim_steps`) for learned execution; only those two
            fields are read (the decider keeps them as plain values, so it pickles without the params).
            Rule-based execution never samples and may pass None.
    """
    if spec.chooser == "oracle":
        return OracleDecider(spec.horizon)
    if spec.chooser == "fixed":
        chooser = FixedChooser(spec.fixed_k)
    elif spec.chooser == "random":
        chooser = RandomChooser()
    elif spec.chooser == "implicit":
        chooser = None
    else:
        if models.selector is None:
            raise ValueError(f"{spec.name}: needs the trained selector {spec.selector_asset!r}")
        if models.selector.name != spec.chooser:
            raise ValueError(f"{spec.name}: got a {models.selector.name!r} selector, needs {spec.chooser!r}")
        chooser = SelectorChooser(models.selector, spec.rule, spec.lam)
    if spec.execution == "rule":
        needs_features = isinstance(chooser, SelectorChooser)
        if needs_features and models.conditioned is None:
            raise ValueError(f"{spec.name}: needs the conditioned checkpoint for its encoder features")
        return RuleDecider(chooser, models.conditioned)
    policy = models.mattdiff if spec.chooser == "implicit" else models.conditioned
    if policy is None:
        which = "mattdiff_checkpoint" if spec.chooser == "implicit" else "diffusion_checkpoint"
        raise ValueError(f"{spec.name}: needs the {which} model")
    if spec.chooser == "implicit" and policy.conditioned:
        raise ValueError(f"{spec.name}: MATT-Diff needs the unconditioned checkpoint, got a conditioned one")
    if spec.chooser != "implicit" and not policy.conditioned:
        raise ValueError(f"{spec.name}: needs the expert-conditioned checkpoint, got the unconditioned one")
    if sampling is None:
        raise ValueError(f"{spec.name}: learned execution needs the sampling params (sampler, ddim_steps)")
    return LearnedDecider(chooser, policy, sampling.sampler, sampling.ddim_steps)
