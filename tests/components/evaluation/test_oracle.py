"""Oracle-rule (components/evaluation/oracle.py) on the branches of a real HouseExpo plan.

Cases: the oracle executes the argmax of branch rewards computed by hand on states where different experts
are best, one batch of contexts at a time; its first decision is the best fixed expert's first window,
cross-checked against fixed-expert episodes of the rollout; a lockstep batch gives each episode its
per-episode run (every context branches its own simulator); the registry builds it from its spec; bad
horizons are refused.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from components.branching.branching import belief_future_rewards, belief_targets, branch, takeover_experts
from components.evaluation.oracle import OracleDecider
from components.evaluation.rollout import (
    STEP_TIMING_COLUMNS,
    TIMING_COLUMNS,
    Decision,
    DecisionContext,
    EpisodeDecider,
    EpisodeJob,
    SimulatorView,
    paired_seeds,
    run_episode,
    run_lockstep,
)
from components.world.floorplan import load_houseexpo
from params.evaluation import EvaluationParams
from tests.components.branching.test_branching import EXPERTS, HORIZONS, WORLD, K, state_at


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)


class Fixed(EpisodeDecider):
    def __init__(self, k: int) -> None:
        self.k = k

    def decide(self, context):
        return Decision(self.k, None)


def test_oracle_first_decision_is_the_best_fixed_expert_window(plan):
    """Cross-check with the rollout itself: in the first T_act steps every planner is fresh, so the
    oracle with H = T_act picks the fixed-expert episode whose first window has the lowest mean NLL."""
    T = HORIZONS.T_act

    def run(decider):  # fresh seeds per episode: spawning children advances a SeedSequence
        seeds = paired_seeds(EvaluationParams(episodes=1, steps=3 * T, seed=3))[0]
        return run_episode(plan, seeds, decider, "rule", WORLD, HORIZONS, EXPERTS, 3 * T)

    fixed = [run(Fixed(k))[1] for k in range(K)]
    first = np.array([-f["nll"].to_numpy()[:T].mean() for f in fixed])
    summary, steps = run(OracleDecider(T))
    k0 = int(steps["k"].iloc[0])
    assert k0 == int(np.argmax(first))
    np.testing.assert_allclose(steps["nll"].to_numpy()[:T], fixed[k0]["nll"].to_numpy()[:T], rtol=0, atol=0)
    assert summary["decisions"] == 3


def test_the_registry_builds_the_oracle_from_its_spec():
    from components.evaluation.deciders import Models, make_decider
    from components.evaluation.registry import oracle_rule
    from params.models import DiffusionParams

    decider = make_decider(
        oracle_rule().bind(EvaluationParams(oracle_horizon=7)), Models(), DiffusionParams()
    )
    assert isinstance(decider, OracleDecider) and decider.horizon == 7


def test_the_oracle_executes_the_argmax_of_the_branch_rewards(plan):
    """One batch of contexts on states where different experts are best, against branches by hand."""
    contexts, best = [], []
    for i, (k, steps) in enumerate(((0, 8), (1, 40), (2, 40), (2, 120), (1, 120))):
        env, expert = state_at(plan, k, steps)
        planners = takeover_experts(env, expert, EXPERTS, WORLD)
        best.append(int(np.argmax([branch(env, x, 8).reward() for x in planners])))
        view = SimulatorView(env, planners)
        contexts.append(DecisionContext(i, env.observation(), np.random.default_rng(0), view))
    decisions = OracleDecider(8).decide_batch(contexts)
    assert [d.k for d in decisions] == best and all(d.actions is None for d in decisions)
    assert set(best) - {0}, "every state chose expert 0: the test cannot tell argmax from a constant"


def test_a_lockstep_batch_of_oracle_episodes_equals_each_episode_alone(plan):
    oracle, steps = OracleDecider(6), 2 * HORIZONS.T_act
    seeds = paired_seeds(EvaluationParams(episodes=2, seed=4))
    together = run_lockstep(
        [EpisodeJob(plan, s, oracle, "rule", WORLD, HORIZONS, EXPERTS, steps) for s in seeds]
    )
    alone = [run_episode(plan, s, oracle, "rule", WORLD, HORIZONS, EXPERTS, steps) for s in seeds]
    for (s_lock, per_lock), (s_one, per_one) in zip(together, alone, strict=True):
        timing = list(TIMING_COLUMNS)
        pd.testing.assert_series_equal(pd.Series(s_lock).drop(timing), pd.Series(s_one).drop(timing))
        drop = list(STEP_TIMING_COLUMNS)
        pd.testing.assert_frame_equal(per_lock.drop(columns=drop), per_one.drop(columns=drop))
    assert not together[0][1]["x"].equals(together[1][1]["x"])


def test_bad_oracle_horizons_are_refused():
    assert OracleDecider(1).horizon == 1
    for bad in (0, True, 2.0, -1):
        with pytest.raises(ValueError, match=f"^oracle horizon must be a positive int, got {bad!r}$"):
            OracleDecider(bad)


class _Branch:
    def __init__(self, r: float) -> None:
        self.r = r

    def reward(self) -> float:
        return self.r


class _Simulator:
    def __init__(self, rewards) -> None:
        self.rewards = rewards

    def branches(self, horizon: int, future_seed=None, targets=None):
        self.asked = [*getattr(self, "asked", []), (horizon, future_seed)]
        return [_Branch(r) for r in self.rewards]


@pytest.mark.parametrize(
    ("rewards", "lowest", "highest"),
    [
        ((-2.0, -2.0, -2.0), 0, 2),
        ((-3.0, -1.0, -1.0), 1, 2),
        ((-1.0, -1.0, -4.0), 0, 1),
        ((-5.0, -1.0, -3.0), 1, 1),
    ],
)
def test_oracle_ties_go_to_the_lowest_k_or_on_request_the_highest(rewards, lowest, highest):
    from types import SimpleNamespace

    context = SimpleNamespace(simulator=_Simulator(rewards))
    assert OracleDecider(4).decide(context).k == lowest
    assert OracleDecider(4, ties="highest").decide(context).k == highest
    with pytest.raises(ValueError, match="'lowest' or 'highest' k, got 'track'"):
        OracleDecider(4, ties="track")


def test_with_m_futures_the_oracle_executes_the_argmax_of_the_mean_over_them(plan):
    """futures = M: the seeds are the method stream's next M draws, every expert is branched into each
    future, and the argmax of the mean is executed; with 0 the oracle draws nothing from the stream."""
    chose_other, differs = False, False
    for k, steps in ((0, 40), (2, 40), (1, 120), (2, 120)):
        env, expert = state_at(plan, k, steps)
        planners = takeover_experts(env, expert, EXPERTS, WORLD)
        view = SimulatorView(env, planners)
        seeds = np.random.default_rng(9).integers(0, 2**63 - 1, size=3)
        by_hand = np.array([[branch(env, x, 8, int(sd)).reward() for x in planners] for sd in seeds])
        rng = np.random.default_rng(9)
        d = OracleDecider(8, futures=3).decide(DecisionContext(0, env.observation(), rng, view))
        assert d.k == int(np.argmax(by_hand.mean(axis=0))) and d.actions is None
        assert rng.bit_generator.state == _after(9, 3)
        untouched = np.random.default_rng(9)
        own = OracleDecider(8).decide(DecisionContext(0, env.observation(), untouched, view))
        assert untouched.bit_generator.state == np.random.default_rng(9).bit_generator.state
        chose_other |= d.k != 0
        differs |= bool(np.any(by_hand[0] != [branch(env, x, 8).reward() for x in planners])) or own.k != d.k
    assert chose_other, "every state chose expert 0: the test cannot tell argmax from a constant"
    assert differs, "the other futures scored as the episode's own: the seeds did not take"


def _after(seed: int, draws: int) -> dict:
    rng = np.random.default_rng(seed)
    rng.integers(0, 2**63 - 1, size=draws)
    return rng.bit_generator.state


def test_bad_oracle_future_counts_are_refused():
    assert OracleDecider(4, futures=2).futures == 2 and OracleDecider(4).futures == 0
    for bad in (-1, True, 1.0, "2"):
        with pytest.raises(ValueError, match=f"^oracle futures must be an int >= 0, got {bad!r}$"):
            OracleDecider(4, futures=bad)


def test_each_future_is_branched_with_the_next_seed_of_the_method_stream():
    from types import SimpleNamespace

    sim = _Simulator((-3.0, -1.0, -2.0))
    d = OracleDecider(6, futures=3).decide(SimpleNamespace(simulator=sim, rng=np.random.default_rng(2)))
    seeds = np.random.default_rng(2).integers(0, 2**63 - 1, size=3)
    assert sim.asked == [(6, int(s)) for s in seeds] and d.k == 1
    own = _Simulator((-3.0, -1.0, -2.0))
    OracleDecider(6).decide(SimpleNamespace(simulator=own, rng=None))
    assert own.asked == [(6, None)]


def test_knowing_the_belief_each_future_starts_from_targets_drawn_from_its_seed(plan):
    """knows='belief': future m's targets are `belief_targets` on the third child of its seed, shared by
    the K experts; the decision is the argmax of the mean, and it does not change with the true targets."""
    env, expert = state_at(plan, 2, 150)
    planners = takeover_experts(env, expert, EXPERTS, WORLD)
    seeds = np.random.default_rng(5).integers(0, 2**63 - 1, size=2)
    by_hand = []
    for sd in seeds:
        targets = belief_targets(env, np.random.default_rng(np.random.SeedSequence(int(sd)).spawn(3)[2]))
        by_hand.append([branch(env, x, 8, int(sd), targets).reward() for x in planners])
    oracle = OracleDecider(8, futures=2, knows="belief")
    d = oracle.decide(
        DecisionContext(0, env.observation(), np.random.default_rng(5), SimulatorView(env, planners))
    )
    assert d.k == int(np.argmax(np.mean(by_hand, axis=0)))
    state = [[branch(env, x, 8, int(sd)).reward() for x in planners] for sd in seeds]
    assert not np.array_equal(state, by_hand), "the belief's targets scored as the true ones"
    other = env.clone(targets=(np.where(env.exist[:, None], env.x_true + 3.0, np.nan), env.exist))
    twins = [x.clone(env, other) for x in planners]
    again = oracle.decide(
        DecisionContext(0, other.observation(), np.random.default_rng(5), SimulatorView(other, twins))
    )
    assert again.k == d.k


def test_the_belief_oracle_executes_the_argmax_of_the_label_collections_score(plan):
    """Cross-check of the two users of the belief futures: the decider and the demonstrations' long labels
    (`belief_future_rewards`) score the same experts alike for the same seeds."""
    chose = set()
    for k, steps in ((0, 40), (2, 150), (1, 120)):
        env, expert = state_at(plan, k, steps)
        planners = takeover_experts(env, expert, EXPERTS, WORLD)
        seeds = [int(s) for s in np.random.default_rng(4).integers(0, 2**63 - 1, size=2)]
        view = SimulatorView(env, planners)
        d = OracleDecider(8, futures=2, knows="belief").decide(
            DecisionContext(0, env.observation(), np.random.default_rng(4), view)
        )
        assert d.k == int(np.argmax(belief_future_rewards(env, planners, 8, seeds)))
        chose.add(d.k)
    assert len(chose) > 1, "every state chose one expert: the test cannot tell argmax from a constant"


def test_an_oracle_must_know_the_state_or_the_belief_and_imagine_with_the_belief():
    assert OracleDecider(4, futures=1, knows="belief").knows == "belief" and OracleDecider(4).knows == "state"
    with pytest.raises(ValueError, match="'state' or the 'belief', got 'truth'"):
        OracleDecider(4, futures=1, knows="truth")
    with pytest.raises(ValueError, match="needs futures >= 1"):
        OracleDecider(4, knows="belief")
