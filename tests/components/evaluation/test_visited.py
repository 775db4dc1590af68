"""Tests of components/evaluation/visited.py: a probed episode is the row's own evaluation episode, the regret
and confusion arithmetic by hand, the nearest-neighbour distance against scipy, and the shift ratios."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.spatial.distance import cdist

from components.evaluation.deciders import Models, make_decider
from components.evaluation.diagnostics import ProbeEpisodes
from components.evaluation.registry import by_key, table_i_ours
from components.evaluation.rollout import RolloutSetting, evaluate_method, paired_seeds
from components.evaluation.visited import (
    ORACLE,
    OracleStateProbe,
    VisitedStates,
    confusion,
    feature_shift,
    nearest_distance,
    oracle_states,
    regret_table,
    visited_states,
)
from components.models.policy import ExpertConditionedPolicy
from components.selectors.registry import fit_selector
from components.selectors.rules import lcb_score, lcb_selection
from components.world.floorplan import load_houseexpo
from components.world.observation import TARGET_FEATURES
from params.evaluation import EvaluationParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.models import ModelParams
from params.selectors import SelectorParams
from params.world import WorldParams

WORLD, HORIZONS, EXPERTS, MODELS = WorldParams(), HorizonParams(), ExpertParams(), ModelParams()
SETTING = RolloutSetting(WORLD, HORIZONS, EXPERTS)
EXPERT_NAMES = ("explore", "reacquire", "track")


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)


@pytest.fixture(scope="module")
def policy():
    S, J = WORLD.observation.map_px, WORLD.targets.n_max
    args = (MODELS, HORIZONS, WORLD.robot, S, J, TARGET_FEATURES)
    return ExpertConditionedPolicy(*args, conditioned=True, generator=torch.Generator().manual_seed(2)).eval()


@pytest.fixture(scope="module")
def heads():
    rng = np.random.default_rng(0)
    N, d = 240, MODELS.encoder.d
    p = SelectorParams()
    p = p.model_copy(update={"vbll": p.vbll.model_copy(update={"epochs": 3})})
    phi = rng.standard_normal((N, d)).astype(np.float32)
    return fit_selector("vbll", phi, rng.normal(-12.0, 2.0, N), np.arange(N) % 3, p)


def test_a_probed_episode_is_the_rows_own_evaluation_episode(policy, heads, plan):
    p = EvaluationParams(episodes=2, rule_episodes=2, steps=24, seed=11, lockstep=2)
    spec = by_key(table_i_ours())["vbll_rule"].bind(p)
    models = Models(conditioned=policy, selector=heads)
    own = evaluate_method(spec.name, make_decider(spec, models, None), "rule", (plan,), SETTING, p)
    episodes = ProbeEpisodes((plan,), tuple(paired_seeds(p, 2)), SETTING, p.steps, every=2)
    visited = visited_states([spec], {"vbll_heads": heads}, policy, episodes, long_window=8)
    d = visited.decisions
    decisions = p.steps // HORIZONS.T_act
    assert len(d) == 2 * ((decisions + 1) // 2) and len(visited.phi) == len(d)
    assert list(d["t"][d["episode"] == 0]) == list(range(0, p.steps, 2 * HORIZONS.T_act))
    # the probed decisions chose what the row chose at those steps in its own (unprobed) evaluation
    steps = own.steps.set_index(["episode", "t"])["k"]
    assert [steps[(e, t + 1)] for e, t in zip(d["episode"], d["t"], strict=True)] == list(d["k"])
    # and a second run of the probed row gives the same scores and rewards (nothing random is left over)
    again = visited_states([spec], {"vbll_heads": heads}, policy, episodes, long_window=8)
    pd.testing.assert_frame_equal(d, again.decisions)
    assert {f"r{j}_w{w}" for j in range(3) for w in (4, 8)} <= set(d.columns)


def _visited(rewards, k, t, steps=120):
    """Synthetic probed decisions of one row, window 4 only."""
    rewards, n = np.asarray(rewards, float), len(k)
    frame = pd.DataFrame({"episode": 0, "t": t, "k": k, "method": "Row"})
    for j in range(3):
        frame[f"r{j}_w4"] = rewards[:, j]
    return VisitedStates(frame, np.zeros((n, 2), np.float32), (4,), steps)


def test_on_the_oracles_states_the_episode_is_the_oracles_and_the_rows_only_choose(policy, heads, plan):
    p = EvaluationParams(rule_episodes=2, oracle_episodes=2, steps=24, seed=11, lockstep=1, oracle_horizon=8)
    rows = by_key(table_i_ours())
    oracle = rows["oracle_rule"].bind(p)
    own = evaluate_method(oracle.name, make_decider(oracle, Models(), None), "rule", (plan,), SETTING, p)
    vbll = rows["vbll_rule"].bind(p)
    episodes = ProbeEpisodes((plan,), tuple(paired_seeds(p, 2)), SETTING, p.steps, every=2)
    visited = oracle_states([vbll], {"vbll_heads": heads}, policy, episodes, long_window=8, horizon=8)
    d = visited.decisions
    assert list(d["method"].unique()) == [ORACLE, vbll.name] and len(visited.phi) == len(d)
    mine, row = d[d["method"] == ORACLE], d[d["method"] == vbll.name]
    decisions = p.steps // HORIZONS.T_act
    assert len(mine) == len(row) == 2 * ((decisions + 1) // 2)
    # the probed episode is Oracle-rule's own evaluation episode: the same choices at the probed steps
    steps = own.steps.set_index(["episode", "t"])["k"]
    assert [steps[(e, t + 1)] for e, t in zip(mine["episode"], mine["t"], strict=True)] == list(mine["k"])
    # the oracle's choice is a best one over its look-ahead (= the long window here): its regret there is 0
    r = mine[[f"r{j}_w8" for j in range(3)]].to_numpy()
    assert (r[np.arange(len(r)), mine["k"].to_numpy()] == r.max(1)).all()
    table = regret_table(visited, 3, EXPERT_NAMES).set_index(["method", "window"])
    assert table.loc[(ORACLE, 8), "regret"] == 0.0 and table.loc[(ORACLE, 8), "accuracy"] == 1.0
    # the row chose by LCB (lambda 1) on its scores at the same state, the same rewards beside it
    mean = row[[f"mean{j}" for j in range(3)]].to_numpy()
    std = row[[f"std{j}" for j in range(3)]].to_numpy()
    assert list(lcb_selection(lcb_score(mean, std, vbll.lam))) == list(row["k"])
    same = ["episode", "t", *(f"r{j}_w{w}" for j in range(3) for w in (4, 8))]
    pd.testing.assert_frame_equal(mine[same].reset_index(drop=True), row[same].reset_index(drop=True))
    np.testing.assert_array_equal(visited.phi[mine.index], visited.phi[row.index])
    # `only` keeps the row's decisions and their features, re-indexed
    alone = visited.only([vbll.name])
    assert list(alone.decisions.index) == list(range(len(row)))
    np.testing.assert_array_equal(alone.phi, visited.phi[row.index])
    pd.testing.assert_frame_equal(alone.decisions, row.reset_index(drop=True))


def test_an_oracle_state_probe_refuses_a_probe_interval_below_1(policy, heads):
    with pytest.raises(ValueError, match="probe interval must be >= 1 decision, got 0"):
        OracleStateProbe(None, {}, policy, 0, (4, 8), 4)


def test_regret_accuracy_thirds_and_confusion_by_hand():
    v = _visited([[-1, -2, -3], [-5, -4, -6], [-2, -2, -9], [-3, -1, -1]], k=[0, 0, 1, 2], t=[0, 40, 80, 116])
    (row,) = regret_table(v, 3, EXPERT_NAMES).to_dict("records")
    # regrets: 0, 1 (best reacquire, chose explore), 0 (tie), 0 (tie between reacquire and track)
    assert row["decisions"] == 4 and row["regret"] == pytest.approx(0.25) and row["accuracy"] == 0.75
    assert (row["regret_early"], row["regret_middle"], row["regret_late"]) == (0.0, 1.0, 0.0)
    # best (ties to the lowest k): explore, reacquire, explore, reacquire
    assert row["chose_explore"] == 0.5 and row["best_explore"] == 0.5 and row["best_reacquire"] == 0.5
    # one best at the first two states, two tied at the others; no state has all three tied
    assert row["unique_best"] == 0.5 and row["all_tied"] == 0.0
    (tied,) = regret_table(
        _visited([[-2, -2, -2], [-1, -2, -3]], k=[2, 0], t=[0, 4]), 3, EXPERT_NAMES
    ).to_dict("records")
    assert (tied["unique_best"], tied["all_tied"], tied["accuracy"]) == (0.5, 0.5, 1.0)
    # where the choice matters: every state of v is untied; one best at the first two, one of them missed
    assert row["regret_untied"] == pytest.approx(0.25) and row["accuracy_unique"] == 0.5
    # the all-tied state drops out of the untied regret; the unique-best one was chosen right
    assert (tied["regret_untied"], tied["accuracy_unique"]) == (0.0, 1.0)
    (missed,) = regret_table(
        _visited([[-2, -2, -2], [-1, -3, -3], [-4, -1, -1]], k=[1, 2, 0], t=[0, 4, 8]), 3, EXPERT_NAMES
    ).to_dict("records")
    assert missed["regret_untied"] == pytest.approx((2 + 3) / 2) and missed["accuracy_unique"] == 0.0
    (none,) = regret_table(_visited([[-2, -2, -2]], k=[0], t=[0]), 3, EXPERT_NAMES).to_dict("records")
    assert np.isnan(none["regret_untied"]) and np.isnan(none["accuracy_unique"])
    conf = confusion(v, 3, 4).set_index(["best", "chosen"])
    assert conf.loc[(1, 0), "count"] == 1 and conf.loc[(1, 0), "regret_sum"] == 1.0
    assert conf["count"].sum() == 4 and conf["regret_sum"].sum() == pytest.approx(1.0)


def test_nearest_distance_agrees_with_scipy():
    rng = np.random.default_rng(4)
    x, ref = rng.standard_normal((300, 7)), rng.standard_normal((50, 7))
    np.testing.assert_allclose(nearest_distance(x, ref, chunk=64), cdist(x, ref).min(1), rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="reference"):
        nearest_distance(x, ref[:0])


def test_feature_shift_is_about_1_in_distribution_and_grows_off_it(heads):
    rng = np.random.default_rng(9)
    D = heads.d
    centre, scale = heads.standardizer.phi_mean, heads.standardizer.phi_scale
    draw = lambda n, spread=1.0: (centre + spread * scale * rng.standard_normal((n, D))).astype(np.float32)  # noqa: E731
    train, train_k, held = draw(600), np.arange(600) % 3, draw(90)
    frame = pd.DataFrame({"episode": 0, "t": 0, "k": 0, "method": ["near"] * 60 + ["far"] * 60})
    v = VisitedStates(frame, np.concatenate([draw(60), draw(60, spread=3.0)]), (4,), 100)
    shift = feature_shift(v, {"near": heads, "far": heads}, train, train_k, held, EXPERT_NAMES).set_index(
        ["method", "expert"]
    )
    near, far = shift.loc["near"], shift.loc["far"]
    assert ((near["distance_ratio"] - 1).abs() < 0.1).all()
    assert (far["distance_ratio"] > 2).all() and (far["std_ratio"] > near["std_ratio"]).all()
