"""make_decider and the choosers (components/evaluation/deciders.py) without a simulator: each method gets
the decider its spec names, with the models and sampler it asked for, and each missing or wrong model is
refused by name; the selector chooser's rules read the episode's stream and a missing std; the sticky
rule's bounds are strict (its refusals and HeldDecider's: test_sticky.py, test_held.py); the learned decider
encodes once, chooses, and samples each row from its own stream's generator (with a recording policy)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from components.evaluation import deciders
from components.evaluation.deciders import (
    LearnedDecider,
    Models,
    RuleDecider,
    SelectorChooser,
    StickyLCBDecider,
    make_decider,
)
from components.evaluation.oracle import OracleDecider
from components.evaluation.registry import all_methods, by_key
from components.world.observation import Observation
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


class RecordingPolicy:
    """A policy that records what the learned decider hands it: features are the batch's first map pixel,
    actions are each row's generator draws times its expert, so every argument shows in the result."""

    device = "cpu"

    def __init__(self) -> None:
        self.calls = []

    def features(self, batch):
        self.calls.append(("features", {key: (v.dtype, tuple(v.shape)) for key, v in batch.items()}))
        return batch["map"].reshape(len(batch["map"]), -1)[:, :1].float()

    def sample_from_features(self, phi, k, generators, sampler, ddim_steps):
        self.calls.append(("sample", None if k is None else k.tolist(), sampler, ddim_steps))
        rows = [torch.rand(3, 2, generator=g, dtype=torch.float32) for g in generators]
        scale = torch.ones(len(rows)) if k is None else k.float() + 1.0
        return torch.stack(rows) * scale[:, None, None] + phi[:, :1, None]


def _obs(value: float, T: int = 2, S: int = 4, J: int = 3) -> Observation:
    return Observation(
        np.full((T, 4, S, S), value, np.float32), np.zeros((T, J, 7), np.float32), np.zeros((T, J), bool)
    )


def test_obs_batch_stacks_each_field_with_its_dtype():
    batch = deciders.obs_batch([_obs(0.25), _obs(0.5)])
    assert set(batch) == {"map", "targets", "target_mask"}
    assert batch["map"].shape == (2, 2, 4, 4, 4) and batch["map"].dtype == torch.float32
    assert batch["targets"].shape == (2, 2, 3, 7) and batch["target_mask"].dtype == torch.bool
    assert batch["map"][1].max().item() == 0.5 and batch["map"].device.type == "cpu"


def test_torch_generator_is_seeded_from_the_stream_reproducibly():
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    ga, gb = deciders.torch_generator(a), deciders.torch_generator(b)
    assert torch.equal(torch.rand(4, generator=ga), torch.rand(4, generator=gb))
    assert ga.initial_seed() == np.random.default_rng(3).integers(0, 2**63 - 1)
    assert ga.initial_seed() != deciders.torch_generator(a).initial_seed()  # the stream moved


@pytest.mark.parametrize("with_chooser", [True, False])
def test_the_learned_decider_encodes_once_chooses_and_samples_per_row(with_chooser):
    policy = RecordingPolicy()
    heads = Heads("vbll", [0.0, 1.0, 0.9], [0.1, 2.0, 0.1])  # LCB track, greedy reacquire
    chooser = SelectorChooser(heads, "lcb", 1.0) if with_chooser else None
    d = LearnedDecider(chooser, policy, "ddim", 5)
    rngs = [np.random.default_rng(11), np.random.default_rng(12)]
    contexts = [SimpleNamespace(episode=e, obs=_obs(0.1 * (e + 1)), rng=r) for e, r in enumerate(rngs)]
    out = d.decide_batch(contexts)
    assert [c[0] for c in policy.calls] == ["features", "sample"]
    assert policy.calls[0][1]["map"] == (torch.float32, (2, 2, 4, 4, 4))
    _, ks, sampler, steps = policy.calls[1]
    assert (sampler, steps) == ("ddim", 5)
    # each row's noise from a generator seeded by its own stream, after the chooser's draws
    seeds = [np.random.default_rng(s).integers(0, 2**63 - 1) for s in (11, 12)]
    for b, decision in enumerate(out):
        g = torch.Generator().manual_seed(int(seeds[b]))
        k_b = 2 if with_chooser else None
        want = torch.rand(3, 2, generator=g) * (1.0 if k_b is None else k_b + 1.0) + 0.1 * (b + 1)
        assert decision.actions.dtype == np.float64 and decision.actions.shape == (3, 2)
        np.testing.assert_allclose(decision.actions, want.numpy(), rtol=1e-6)
        assert decision.k == k_b and decision.rule_changed == (True if with_chooser else None)
    assert ks == ([2, 2] if with_chooser else None)
