"""HeldDecider (components/evaluation/deciders.py): the inner decider chooses at an episode's first decision
and every hold-th after, only for the episodes due; in between the last choice runs again; hold 1 is the
inner decider; decisions with actions, bad holds and online learners are refused."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from components.evaluation.deciders import HeldDecider
from components.evaluation.rollout import Decider, Decision


class Counting(Decider):
    """Chooses (episode + number of its calls) % 3 and records which episodes it was asked for."""

    def __init__(self, actions: bool = False) -> None:
        self.asked: list[list[int]] = []
        self.calls: dict[int, int] = {}
        self.actions = actions

    def decide_batch(self, contexts):
        self.asked.append([c.episode for c in contexts])
        out = []
        for c in contexts:
            n = self.calls.get(c.episode, 0)
            self.calls[c.episode] = n + 1
            out.append(Decision((c.episode + n) % 3, np.zeros((2, 2)) if self.actions else None, True))
        return out


def _ctx(episode: int):
    return SimpleNamespace(episode=episode)


def test_choices_hold_for_hold_decisions_per_episode():
    inner = Counting()
    held = HeldDecider(inner, 3)
    # episode 0 runs from the start; episode 1 joins at the third decision
    batches = [[0], [0], [0, 1], [0, 1], [0, 1], [0, 1]]
    ks = [[d.k for d in held.decide_batch([_ctx(e) for e in b])] for b in batches]
    # episode 0 asked at batches 0 and 3 (choices 0, 1); episode 1 at batches 2 and 5 (choices 1, 2)
    assert ks == [[0], [0], [0, 1], [1, 1], [1, 1], [1, 2]]
    assert inner.asked == [[0], [1], [0], [1]]
    (d,) = held.decide_batch([_ctx(1)])  # episode 1 is inside its second hold
    assert (d.k, d.rule_changed) == (2, None) and len(inner.asked) == 4  # held: nothing scored, none asked


def test_hold_one_is_the_inner_decider():
    a, b = Counting(), HeldDecider(Counting(), 1)
    for _ in range(4):
        ctx = [_ctx(0), _ctx(2)]
        assert [(d.k, d.rule_changed) for d in b.decide_batch(ctx)] == [
            (d.k, d.rule_changed) for d in a.decide_batch(ctx)
        ]


class Learning(Counting):
    def observe(self, outcomes):
        return None


def test_actions_bad_holds_and_online_learners_are_refused():
    with pytest.raises(
        ValueError, match=r"^HeldDecider holds rule-execution choices only \(k, no actions\)$"
    ):
        HeldDecider(Counting(actions=True), 2).decide_batch([_ctx(0)])
    for bad in (0, -1, True, 2.0):
        with pytest.raises(ValueError, match=f"hold must be a positive int of decisions, got {bad!r}"):
            HeldDecider(Counting(), bad)
    with pytest.raises(ValueError, match=r"cannot hold a decider that learns online \(Learning\)"):
        HeldDecider(Learning(), 2)
