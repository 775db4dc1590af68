"""Deciders: how each registered method chooses k and its actions at a re-planning step (Algorithm 1, s2-s3).

`make_decider(spec, models)` turns a `MethodSpec` and the loaded models it needs into a `rollout.Decider`,
whose one verb `decide_batch(contexts) -> list[Decision]` decides for every episode of a lockstep batch, each
drawing from its own stream (a batch of one is the same code). Lines 4-9 of Algorithm 1 (encode,
score every expert, LCB, argmax) are `SelectorChooser`; lines 10-15 (condition and denoise) are
`LearnedDecider`. Every chooser returns, per episode, the expert and whether its rule changed Greedy's
choice (None where no selector scores the experts).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from components.evaluation.oracle import OracleDecider
from components.evaluation.registry import MethodSpec
from components.evaluation.rollout import Decider, Decision, DecisionContext
from components.experts.experts import K
from components.models import batch_invariant as bi
from components.models.policy import ExpertConditionedPolicy
from components.selectors import rules
from components.selectors.base import Selector
from components.world.observation import Observation
from params.models import DiffusionParams


def obs_batch(obs: Sequence[Observation], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Batch of B observations: map (B, T_obs, 4, S, S), targets (B, T_obs, J, F), mask (B, T_obs, J)."""
    return {
        key: torch.from_numpy(np.stack([getattr(o, attr) for o in obs])).to(device)
        for key, attr in (("map", "map"), ("targets", "targets"), ("target_mask", "target_mask"))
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


PhiFn = Callable[[], torch.Tensor]
"""Lazily encodes the decision's observations: () -> phi_W(o) (B, d); unused by fixed choosers."""


class FixedChooser:
    """Always expert k (Track/Reacq/Explore rows)."""

    def __init__(self, k: int) -> None:
        self.k = k

    def choose(self, phi_fn: PhiFn, rngs: Sequence[np.random.Generator]) -> list[tuple[int, None]]:
        """(k, no rule change) for every episode of the batch."""
        return [(self.k, None)] * len(rngs)


class RandomChooser:
    """Uniform over the experts at every re-planning step (Random rows)."""

    def choose(self, phi_fn: PhiFn, rngs: Sequence[np.random.Generator]) -> list[tuple[int, None]]:
        """One uniform draw from each episode's own stream."""
        return [(int(rng.integers(K)), None) for rng in rngs]


def batch_scores(selector: Selector, phi: torch.Tensor) -> tuple[np.ndarray, np.ndarray | None]:
    """The heads' (mean, std) per expert for a batch of features, scored on at least `MIN_GEMM_ROWS` rows
    (zero-padded), so each episode's scores do not depend on the batch (`batch_invariant.py`)."""
    phi = phi.detach().cpu().numpy()
    B = phi.shape[0]
    mean, std = selector.scores(bi.pad_rows(phi))
    return mean[:B], None if std is None else std[:B]


def encode(policy: ExpertConditionedPolicy, obs: Sequence[Observation]) -> torch.Tensor:
    """phi_W(o) of a batch of observations, without autograd."""
    with torch.inference_mode():
        return policy.features(obs_batch(obs, policy.device))


class SelectorChooser:
    """Score every expert on phi_W(o) and apply the method's rule (LCB eq. (16)-(17), UCB, TS, Greedy).

    The MoE gate's scores are class probabilities, so its Greedy rule is the argmax of the gate. The batch
    is encoded and scored once; the scores are computed on at least `MIN_GEMM_ROWS` rows (zero-padded), so
    each episode's scores do not depend on the batch (`batch_invariant.py`). Each episode then applies the
    rule with its own stream (Thompson draws).
    """

    def __init__(self, selector: Selector, rule: str, lam: float | None) -> None:
        self.selector, self.rule, self.lam = selector, rule, lam

    def choose(self, phi_fn: PhiFn, rngs: Sequence[np.random.Generator]) -> list[tuple[int, bool]]:
        """Per episode: argmax of the rule's score, and whether it differs from argmax of the mean."""
        mean, std = batch_scores(self.selector, phi_fn())
        out = []
        for b, rng in enumerate(rngs):
            m, sd = mean[b : b + 1], None if std is None else std[b : b + 1]
            k = rules.select(self.rule, m, sd, self.lam or 0.0, rng)
            out.append((int(k[0]), bool(rules.greedy_changed(m, k)[0])))
        return out


Chooser = FixedChooser | RandomChooser | SelectorChooser


Featurize = Callable[[Sequence[Observation]], torch.Tensor]
"""The features a selector reads at a decision, from the batch's observations: (B,) -> (B, d)."""


class RuleDecider(Decider):
    """Rule-based execution: choose k, then expert k's planner acts for T_act steps.

    The chooser reads phi_W(o) of `policy`'s encoder, or what `featurize` makes of the observations when
    given (heads fitted on other features: tools/feature_heads.py, ours).
    """

    def __init__(
        self, chooser: Chooser, policy: ExpertConditionedPolicy | None, featurize: Featurize | None = None
    ) -> None:
        self.chooser, self.policy, self.featurize = chooser, policy, featurize

    def decide_batch(self, contexts: Sequence[DecisionContext]) -> list[Decision]:
        """One decision per episode of a lockstep batch; the encoder (if needed) runs once on the batch."""
        obs, rngs = [c.obs for c in contexts], [c.rng for c in contexts]

        def phi_fn() -> torch.Tensor:
            return encode(self.policy, obs) if self.featurize is None else self.featurize(obs)

        return [Decision(k, None, changed) for k, changed in self.chooser.choose(phi_fn, rngs)]


class LearnedDecider(Decider):
    """Learning-based execution: choose k (or none, for MATT-Diff), then denoise T_pred actions (eq. 7)."""

    def __init__(
        self, chooser: Chooser | None, policy: ExpertConditionedPolicy, sampler: str, ddim_steps: int
    ) -> None:
        self.chooser, self.policy, self.sampler, self.ddim_steps = chooser, policy, sampler, ddim_steps

    def decide_batch(self, contexts: Sequence[DecisionContext]) -> list[Decision]:
        """Lines 4-15 of Algorithm 1 for a lockstep batch: one encoder pass and one sampler run on all B.

        Each episode draws from its own stream in the order of a batch of one: the chooser's draws, then
        the seed of its denoising noise, which `sample_from_features` takes per row.
        """
        obs, rngs = [c.obs for c in contexts], [c.rng for c in contexts]
        dev = self.policy.device
        with torch.inference_mode():
            phi = self.policy.features(obs_batch(obs, dev))
            chosen = None if self.chooser is None else self.chooser.choose(lambda: phi, rngs)
            ks = None if chosen is None else [k for k, _ in chosen]
            generators = [torch_generator(rng, dev) for rng in rngs]
            actions = self.policy.sample_from_features(
                phi,
                None if ks is None else torch.tensor(ks, dtype=torch.int64, device=dev),
                generators,
                self.sampler,
                self.ddim_steps,
            )
        actions = actions.cpu().numpy().astype(np.float64)
        return [
            Decision(None, actions[b]) if chosen is None else Decision(chosen[b][0], actions[b], chosen[b][1])
            for b in range(len(obs))
        ]


class HeldDecider(Decider):
    """A rule-execution decider whose every choice holds for `hold` decisions (ours, issue 23).

    The counterfactual labels score "expert k drives the next H steps"; a rule row re-chooses every T_act
    steps, so its experts take turns that no label describes (the learned rule rows switch expert far more
    often than Oracle-rule: docs/experiments/c7_fp32_avx2.md, where holding was tried and did not help).
    Holding each choice for hold = H / T_act decisions executes what the labels scored. At the first
    decision of an episode, and then at every hold-th, the inner decider chooses (one batch of the episodes
    due); in between the episode's last choice runs again, and the inner decider is not asked (it draws
    nothing from the method stream then).

    Keeps one counter per `context.episode`, so one instance serves one evaluation (a fresh one per run).
    `observe` is not forwarded, so an inner decider that learns during an evaluation is refused.

    Args:
        inner: a rule-execution decider (its decisions carry no actions).
        hold: decisions each choice holds, >= 1 (1: the inner decider itself).
    """

    def __init__(self, inner: Decider, hold: int) -> None:
        if isinstance(hold, bool) or not isinstance(hold, int | np.integer) or hold < 1:
            raise ValueError(f"hold must be a positive int of decisions, got {hold!r}")
        if type(inner).observe is not Decider.observe:
            raise ValueError(f"HeldDecider cannot hold a decider that learns online ({type(inner).__name__})")
        self.inner, self.hold = inner, int(hold)
        self._held: dict[int, tuple[int, int]] = {}  # episode -> (k, decisions left before the next choice)

    def decide_batch(self, contexts: Sequence[DecisionContext]) -> list[Decision]:
        """The held choice of every episode in the middle of a hold; a fresh one for the others."""
        due = [c for c in contexts if self._held.get(c.episode, (0, 0))[1] == 0]
        fresh = iter(self.inner.decide_batch(due) if due else [])
        out = []
        for c in contexts:
            k, left = self._held.get(c.episode, (0, 0))
            if left == 0:
                d = next(fresh)
                if d.actions is not None or d.k is None:
                    raise ValueError("HeldDecider holds rule-execution choices only (k, no actions)")
                self._held[c.episode] = (d.k, self.hold - 1)
            else:
                d = Decision(k, None)
                self._held[c.episode] = (k, left - 1)
            out.append(d)
        return out


class StickyLCBDecider(Decider):
    """LCB under rule execution that leaves the current expert only for a clearly better one (ours, issue 23).

    The first decision of an episode is eq. (16)-(17)'s LCB choice. After it, the LCB choice k replaces the
    current expert c only when k's lower bound beats c's upper bound, mean_k - lam std_k > mean_c + lam
    std_c: the intervals no longer overlap. The learned rule rows lose most where they leave a tracked
    target for a worse expert on a narrow LCB difference (docs/experiments/c7_fp32_avx2.md, "Where the
    regret is"); holding every choice froze their good switches too, so this keeps the switches the
    scores are sure of. Keeps one current expert per `context.episode` (a fresh instance per run).

    Args:
        selector: the heads (mean and std per expert).
        policy: the encoder of the features phi_W(o) the heads read.
        lam: the LCB weight lambda >= 0 (`evaluation.lam`); with 0 the rule is Greedy that switches on any
            better mean.
    """

    def __init__(self, selector: Selector, policy: ExpertConditionedPolicy, lam: float) -> None:
        if isinstance(lam, bool) or not isinstance(lam, int | float) or lam < 0:
            raise ValueError(f"lam must be a number >= 0, got {lam!r}")
        self.selector, self.policy, self.lam = selector, policy, float(lam)
        self._current: dict[int, int] = {}

    def decide_batch(self, contexts: Sequence[DecisionContext]) -> list[Decision]:
        """One decision per episode: the LCB choice if it clears the current expert's interval, else the
        current expert again."""
        mean, std = batch_scores(self.selector, encode(self.policy, [c.obs for c in contexts]))
        if std is None:
            raise ValueError("StickyLCBDecider needs heads with a predictive std")
        lower, upper = rules.lcb_score(mean, std, self.lam), rules.ucb_score(mean, std, self.lam)
        out = []
        for b, c in enumerate(contexts):
            k = int(rules.lcb_selection(lower[b : b + 1])[0])
            current = self._current.get(c.episode)
            if current is not None and k != current and not lower[b, k] > upper[b, current]:
                k = current
            self._current[c.episode] = k
            out.append(Decision(k, None, bool(k != int(np.argmax(mean[b])))))
        return out


def make_decider(spec: MethodSpec, models: Models, sampling: DiffusionParams | None) -> Decider:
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
