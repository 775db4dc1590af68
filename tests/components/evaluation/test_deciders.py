"""make_decider and the choosers (components/evaluation/deciders.py) without a simulator: each method gets
the decider its spec names, with the models and sampler it asked for, and each missing or wrong model is
refused by name; the selector chooser's rules read the episode's stream and a missing std; HeldDecider and
StickyLCBDecider refuse what they cannot hold, and the sticky rule's bounds are strict."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from components.evaluation import deciders
from components.evaluation.deciders import (
    HeldDecider,
    LearnedDecider,
    Models,
    RuleDecider,
    SelectorChooser,
    StickyLCBDecider,
    make_decider,
)
from components.evaluation.oracle import OracleDecider
from components.evaluation.registry import all_methods, by_key
from components.evaluation.rollout import Decider, Decision
from params import load_profile, profile_file

PROFILE = load_profile(profile_file("smoke"))
SPECS = {k: s.bind(PROFILE.evaluation) for k, s in by_key(all_methods(PROFILE.evaluation)).items()}
SAMPLING = SimpleNamespace(sampler="ddim", ddim_steps=7)


class Heads:
    """Selector whose scores are fixed rows (mean, std); `name` as the spec asks."""

    def __init__(self, name: str, mean, std) -> None:
        self.name, self.mean, self.std = name, np.asarray(mean, float), std

    def scores(self, phi):
        n = len(phi)
        return np.tile(self.mean, (n, 1)), None if self.std is None else np.tile(np.asarray(self.std), (n, 1))


def _policy(conditioned: bool):
    return SimpleNamespace(conditioned=conditioned, device="cpu")


COND, UNCOND = _policy(True), _policy(False)
MOE, VBLL = Heads("moe", [0, 0, 0], None), Heads("vbll", [0, 0, 0], [1, 1, 1])


def test_each_chooser_gets_its_decider_with_the_models_and_sampler_it_asked_for():
    oracle = make_decider(SPECS["oracle_rule"], Models(), None)
    assert isinstance(oracle, OracleDecider) and oracle.horizon == SPECS["oracle_rule"].horizon
    track = make_decider(SPECS["track_rule"], Models(), None)
    assert isinstance(track, RuleDecider) and track.chooser.k == 2 and track.policy is None
    cond, uncond = _policy(True), _policy(False)
    heads = Heads("vbll", [0, 0, 0], [1, 1, 1])
    rule = make_decider(SPECS["vbll_rule"], Models(conditioned=cond, selector=heads), None)
    assert (
        isinstance(rule.chooser, SelectorChooser) and rule.policy is cond and rule.chooser.selector is heads
    )
    learned = make_decider(SPECS["vbll"], Models(conditioned=cond, selector=heads), SAMPLING)
    assert isinstance(learned, LearnedDecider) and learned.policy is cond
    assert (learned.sampler, learned.ddim_steps) == ("ddim", 7) and learned.chooser.selector is heads
    mattdiff = make_decider(SPECS["mattdiff"], Models(mattdiff=uncond, conditioned=cond), SAMPLING)
    assert mattdiff.chooser is None and mattdiff.policy is uncond


@pytest.mark.parametrize(
    "key, models, sampling, message",
    [
        ("vbll_rule", Models(), None, r"^VBLL-rule: needs the trained selector 'vbll_heads'$"),
        ("vbll_rule", Models(selector=MOE), None, r"got a 'moe' selector, needs 'vbll'"),
        ("vbll_rule", Models(selector=VBLL), None, r"^VBLL-rule: needs the conditioned checkpoint for its"),
        ("mattdiff", Models(conditioned=COND), SAMPLING, r"^MATT-Diff: needs the mattdiff_checkpoint model$"),
        ("ddpm_track", Models(mattdiff=UNCOND), SAMPLING, r"^DDPM-Track: needs the diffusion_checkpoint"),
        ("mattdiff", Models(mattdiff=COND), SAMPLING, r"MATT-Diff needs the unconditioned checkpoint"),
        ("ddpm_track", Models(conditioned=UNCOND), SAMPLING, r"needs the expert-conditioned checkpoint, got"),
        ("ddpm_track", Models(conditioned=COND), None, r"^DDPM-Track: learned execution needs the sampling"),
    ],
)  # fmt: skip
def test_each_missing_or_wrong_model_is_refused_by_name(key, models, sampling, message):
    with pytest.raises(ValueError, match=message):
        make_decider(SPECS[key], models, sampling)


def test_the_chooser_reads_the_episodes_stream_a_missing_std_and_a_missing_lambda(monkeypatch):
    phi = lambda: torch.zeros(2, 1)  # noqa: E731
    # Thompson draws from each episode's own stream: equal streams give equal choices, and the stream moves
    heads = Heads("vbll", [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    ts = SelectorChooser(heads, "ts", None)
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    got = ts.choose(phi, [a, b])
    assert got[0] == got[1] and a.bit_generator.state != np.random.default_rng(5).bit_generator.state
    # no std (the MoE gate): its greedy choice is the argmax, never a rule change
    gate = SelectorChooser(Heads("moe", [0.1, 0.7, 0.2], None), "greedy", None)
    assert gate.choose(phi, [None, None]) == [(1, False), (1, False)]
    # lambda None is 0: the mean's argmax, though the std would move an LCB with lambda 1
    wide = Heads("vbll", [0.0, 1.0, 0.9], [0.1, 2.0, 0.1])
    assert SelectorChooser(wide, "lcb", None).choose(phi, [None])[0] == (1, False)
    assert SelectorChooser(wide, "lcb", 1.0).choose(phi, [None])[0] == (2, True)


def test_held_and_sticky_refuse_what_they_cannot_hold(monkeypatch):
    class Acting(Decider):
        def decide_batch(self, contexts):
            return [Decision(0, np.zeros((4, 2)))] * len(contexts)

    ctx = [SimpleNamespace(episode=0, obs=0, rng=None)]
    with pytest.raises(
        ValueError, match=r"^HeldDecider holds rule-execution choices only \(k, no actions\)$"
    ):
        HeldDecider(Acting(), 2).decide_batch(ctx)
    monkeypatch.setattr(deciders, "obs_batch", lambda obs, device: list(obs))
    policy = SimpleNamespace(device="cpu", features=lambda batch: torch.zeros(len(batch), 1))
    sticky = StickyLCBDecider(Heads("moe", [0, 0, 0], None), policy, 1.0)
    with pytest.raises(ValueError, match=r"^StickyLCBDecider needs heads with a predictive std$"):
        sticky.decide_batch(ctx)


def test_sticky_switches_only_when_the_lower_bound_is_strictly_above_and_per_episode(monkeypatch):
    monkeypatch.setattr(deciders, "obs_batch", lambda obs, device: list(obs))
    # episode features pick rows of a scripted table: row 0 chooses reacquire, row 1 makes track's LCB
    # exactly reacquire's UCB (a tie is no switch), row 2 puts it above
    table = {
        0: ([0.0, 1.0, 0.5], [0.1, 0.1, 0.1]),
        1: ([0.0, 1.0, 1.5], [0.1, 0.25, 0.25]),
        2: ([0.0, 1.0, 1.6], [0.1, 0.25, 0.25]),
    }

    class Table:
        name = "vbll"

        def scores(self, phi):
            rows = [table[int(x[0])] if x[0] >= 0 else table[0] for x in phi]
            return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])

    policy = SimpleNamespace(device="cpu", features=lambda batch: torch.tensor([[float(s)] for s in batch]))
    d = StickyLCBDecider(Table(), policy, 1.0)

    def ctx(*scenarios):
        return [SimpleNamespace(episode=e, obs=s, rng=None) for e, s in enumerate(scenarios)]

    assert [x.k for x in d.decide_batch(ctx(0, 2))] == [1, 2]  # a batch of two: each its own first choice
    # episode 0: track's lower bound equals reacquire's upper one (1.25): no switch; episode 1: reacquire's
    # lower bound 0.9 clears track's upper 0.6: switch
    assert [x.k for x in d.decide_batch(ctx(1, 0))] == [1, 1]
    assert [x.k for x in d.decide_batch(ctx(2, 0))] == [2, 1]
