"""StickyLCBDecider (components/evaluation/deciders.py): the first choice is eq. (16)-(17)'s LCB argmax; after
it the LCB choice replaces the current expert only when its lower bound beats the current one's upper
bound; each episode keeps its own current expert; lambda 0 switches on any better mean; bad lambdas and
heads without a std are refused. RuleDecider's chooser reads its `featurize` in place of the encoder."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from components.evaluation import deciders
from components.evaluation.deciders import StickyLCBDecider


class Scripted:
    """Heads whose (mean, std) for a row are the scenario its feature names (row 0 of phi)."""

    def __init__(self, scenarios, with_std: bool = True) -> None:
        self.scenarios, self.with_std = scenarios, with_std

    def scores(self, phi):
        mean = np.zeros((len(phi), 3))
        std = np.ones((len(phi), 3))
        for i, row in enumerate(phi):
            if row[0] > 0:
                mean[i], std[i] = self.scenarios[int(row[0]) - 1]
        return mean, (std if self.with_std else None)


class Policy:
    device = "cpu"

    def features(self, batch):
        return torch.tensor([[float(x)] for x in batch], dtype=torch.float32)


@pytest.fixture(autouse=True)
def scenario_batches(monkeypatch):
    # the contexts' "observations" are scenario numbers; the policy turns them into one-number features
    monkeypatch.setattr(deciders, "obs_batch", lambda obs, device: list(obs))


def _ctx(episode: int, scenario: int):
    return SimpleNamespace(episode=episode, obs=scenario)


SCENARIOS = [
    ((0.0, 1.0, 0.5), (0.1, 0.1, 0.1)),  # 1: LCB picks reacquire (1)
    ((0.0, 1.0, 1.3), (0.1, 0.2, 0.2)),  # 2: LCB prefers track (1.1 > 0.8), but 1.1 < 1.2 = reacquire's UCB
    ((0.0, 1.0, 1.5), (0.1, 0.1, 0.1)),  # 3: track's LCB 1.4 beats reacquire's UCB 1.1: switch
    ((2.0, 1.0, 1.5), (1.0, 0.1, 0.1)),  # 4: explore's mean is best, its LCB (1.0) is not
]


def test_the_lcb_choice_replaces_the_current_expert_only_when_the_intervals_part():
    d = StickyLCBDecider(Scripted(SCENARIOS), Policy(), 1.0)
    ks = [d.decide_batch([_ctx(0, s)])[0].k for s in (1, 2, 3, 2, 1)]
    # 1 first; 2 keeps reacquire (overlap); 3 switches to track; 2 keeps track (it is the LCB choice);
    # 1: reacquire's LCB 0.9 against track's UCB 0.6: switch back
    assert ks == [1, 1, 2, 2, 1]


def test_each_episode_keeps_its_own_current_expert_and_the_flag_says_whether_greedy_differs():
    d = StickyLCBDecider(Scripted(SCENARIOS), Policy(), 1.0)
    first = d.decide_batch([_ctx(0, 1), _ctx(1, 3)])
    assert [x.k for x in first] == [1, 2]
    then = d.decide_batch([_ctx(1, 2), _ctx(0, 2)])
    assert [x.k for x in then] == [2, 1]  # each stays with its own
    assert [x.rule_changed for x in then] == [False, True]  # greedy picks track in scenario 2
    (x,) = d.decide_batch([_ctx(5, 4)])
    assert (x.k, x.rule_changed, x.actions) == (2, True, None)


def test_with_lambda_zero_any_better_mean_wins():
    d = StickyLCBDecider(Scripted(SCENARIOS), Policy(), 0.0)
    assert [d.decide_batch([_ctx(0, s)])[0].k for s in (1, 2, 4)] == [1, 2, 0]


def test_bad_lambdas_and_heads_without_a_std_are_refused():
    for bad in (-1.0, True, "1"):
        with pytest.raises(ValueError, match=f"lam must be a number >= 0, got {bad!r}"):
            StickyLCBDecider(Scripted(SCENARIOS), Policy(), bad)
    d = StickyLCBDecider(Scripted(SCENARIOS, with_std=False), Policy(), 1.0)
    with pytest.raises(ValueError, match="^StickyLCBDecider needs heads with a predictive std$"):
        d.decide_batch([_ctx(0, 1)])


def test_a_rule_decider_reads_its_featurize_in_place_of_the_encoder():
    """RuleDecider with `featurize`: the chooser scores what it returns for the batch's observations; without
    it, the policy's encoder features."""
    seen = []

    def featurize(obs):
        seen.append(list(obs))
        return torch.tensor([[float(s) + 2.0] for s in obs], dtype=torch.float32)  # scenario s -> s + 2

    chooser = deciders.SelectorChooser(Scripted(SCENARIOS), "lcb", 1.0)
    with_features = deciders.RuleDecider(chooser, None, featurize)
    own = deciders.RuleDecider(chooser, Policy())
    contexts = [_ctx(0, 1), _ctx(1, 2)]
    for c in contexts:
        c.rng = np.random.default_rng(0)
    out = with_features.decide_batch(contexts)
    assert seen == [[1, 2]]
    # the features name scenarios 3 and 4: LCB track at both, and at 4 the mean's best is explore
    assert [d.k for d in out] == [2, 2] and [d.rule_changed for d in out] == [False, True]
    # the encoder's features name scenarios 1 and 2: reacquire, then track
    assert [d.k for d in own.decide_batch(contexts)] == [1, 2]
