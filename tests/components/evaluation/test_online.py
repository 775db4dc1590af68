"""Tests of components/evaluation/online.py: deployment seeds of their own, bandit feedback that is the
eq. (8) reward of the decision that ran, per-episode learning that is independent of the lockstep batch, and
round updates equal to the closed-form posterior computed independently from the recorded observations.

The policy has the paper profile's sizes (seeded random weights), whose encoder is batch-invariant
(components/models/batch_invariant.py); episodes are short."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from components.branching.branching import horizon_reward
from components.evaluation.online import (
    DEPLOYMENT_COLUMNS,
    Observations,
    OnlineRun,
    OnlineVBLLDecider,
    _EpisodeHeads,
    deploy_batch,
    deployment_seeds,
    feedback_window,
    run_online,
)
from components.evaluation.rollout import EpisodeJob, RolloutSetting, paired_seeds, run_lockstep
from components.models.policy import ExpertConditionedPolicy
from components.selectors.registry import fit_selector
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
STEPS = 24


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


def _first_draws(seeds):
    return {float(np.random.default_rng(s.env).random()) for s in seeds}


def test_deployment_seeds_are_their_own_and_stable():
    online = deployment_seeds(2000, 1, 6)
    assert [s.index for s in online] == list(range(6))
    evaluation = paired_seeds(EvaluationParams(seed=1000, episodes=50))
    demonstration_like = paired_seeds(EvaluationParams(seed=0, episodes=50))
    assert not _first_draws(online) & (_first_draws(evaluation) | _first_draws(demonstration_like))
    assert not _first_draws(online) & _first_draws(deployment_seeds(2000, 2, 6))  # rounds differ
    assert _first_draws(deployment_seeds(2000, 1, 3)) <= _first_draws(online)  # a prefix stays the same
    with pytest.raises(ValueError, match="round >= 1"):
        deployment_seeds(2000, 0, 3)


def test_an_episode_learns_only_from_its_own_decisions(heads):
    """The chosen head moves towards the reward at that context and narrows there; the others stay."""
    state = _EpisodeHeads(heads)
    phi = np.random.default_rng(1).standard_normal(heads.d).astype(np.float32)
    mean0, std0 = state.scores(phi)
    state.pending = (phi, 1)
    target = float(mean0[0, 1]) + 3.0
    state.learn(np.full(4, -target))  # eq. (8): the mean of -NLL over the steps that ran
    mean1, std1 = state.scores(phi)
    assert abs(target - mean1[0, 1]) < abs(target - mean0[0, 1])
    assert std1[0, 1] < std0[0, 1]
    np.testing.assert_array_equal(mean1[0, [0, 2]], mean0[0, [0, 2]])
    assert state.rows[0][:3] == (0, 1, target)
    with pytest.raises(RuntimeError, match="no pending decision"):
        state.learn(np.zeros(4))


def test_a_long_window_holds_its_expert_and_learns_its_steps_once_they_have_run(heads):
    """Window 8 with 4-step outcomes: decision 0 holds its expert through decision 1 and learns
    -mean(NLL of those 8 steps) when decision 1's steps have run; decision 1 learns nothing of its own;
    decision 2 opens the next window, which the episode's end cuts short, so it is never learned."""
    state = _EpisodeHeads(heads, window=8)
    rng = np.random.default_rng(4)
    phis = rng.standard_normal((3, heads.d)).astype(np.float32)
    nlls = rng.uniform(5.0, 20.0, (3, 4))
    assert state.held is None
    state.pending = (phis[0], 2)
    state.learn(nlls[0])
    assert state.held == 2 and not state.rows
    state.pending = (phis[1], 2)
    state.learn(nlls[1])
    assert state.held is None and [(i, k) for i, k, _, _ in state.rows] == [(0, 2)]
    assert state.rows[0][2] == horizon_reward(nlls[:2].reshape(-1), 8)
    np.testing.assert_array_equal(state.rows[0][3], phis[0])  # the holding decision's context
    state.pending = (phis[2], 1)
    state.learn(nlls[2])
    assert state.held == 1 and len(state.rows) == 1
    # the heads moved exactly as one short-window update with that reward would move them
    short = _EpisodeHeads(heads)
    short.pending = (phis[0], 2)
    short.learn(np.array([-state.rows[0][2]]))
    np.testing.assert_array_equal(short.mu, state.mu)
    np.testing.assert_array_equal(short.Sigma, state.Sigma)


def test_the_feedback_window_is_the_one_the_heads_labels_averaged():
    assert feedback_window("demonstration", "long", 20) is None  # the paper's labels: T_act steps
    assert feedback_window("counterfactual", "long", 20) == 20
    assert feedback_window("counterfactual", "short", 20) is None
    with pytest.raises(ValueError, match="labels must be"):
        feedback_window("oracle", "long", 20)


def test_a_decision_inside_a_held_window_must_keep_its_expert(heads):
    state = _EpisodeHeads(heads, window=8)
    phi = np.zeros(heads.d, dtype=np.float32)
    state.pending = (phi, 0)
    state.learn(np.zeros(4))
    state.pending = (phi, 1)
    with pytest.raises(RuntimeError, match="inside a window held by 0"):
        state.learn(np.zeros(4))


def test_the_epistemic_width_narrows_below_one_standardized_unit_with_data(heads):
    """After many rewards at one context the width there is sqrt(phi_s^T Sigma_k phi_s), far below 1 in
    standardized units: nothing floors it (a floor would keep optimism alive for good)."""
    state = _EpisodeHeads(heads)
    phi = np.random.default_rng(6).standard_normal(heads.d).astype(np.float32)
    for _ in range(200):
        state.pending = (phi, 0)
        state.learn(np.full(4, 12.0))
    _, std = state.scores(phi)
    phi_s = state.std.features(phi[None, :])[0].astype(np.float64)
    width_s = float(np.sqrt(phi_s @ state.Sigma[0] @ phi_s))
    assert width_s < 0.2
    np.testing.assert_allclose(std[0, 0], state.std.r_scale[0] * width_s, rtol=1e-6)


def test_an_outcome_before_any_decision_is_refused(heads):
    for window in (None, 8):
        with pytest.raises(RuntimeError, match="no pending decision"):
            _EpisodeHeads(heads, window).learn(np.zeros(4))


def test_deployment_scores_are_eq_14_and_the_epistemic_part_of_eq_15(heads):
    """The mean is VBLL's eq. (14); the width leaves out the noise variance (it never shrinks with data)."""
    phi = np.random.default_rng(3).standard_normal((1, heads.d)).astype(np.float32)
    mean, std = _EpisodeHeads(heads).scores(phi[0])
    pred_mean, pred_std = heads.scores(phi)
    np.testing.assert_allclose(mean, pred_mean, rtol=1e-5, atol=1e-4)
    noise = heads.standardizer.r_scale**2 * heads.sigma_eta2
    np.testing.assert_allclose(std**2, pred_std**2 - noise, rtol=1e-4, atol=1e-4)
    assert (std < pred_std).all()


def test_feedback_is_the_eq_8_reward_of_the_decision_that_ran(heads, policy, plan):
    decider = OnlineVBLLDecider(heads, policy, "ucb", 1.0)
    jobs = [
        EpisodeJob(plan, s, decider, "rule", WORLD, HORIZONS, EXPERTS, STEPS)
        for s in deployment_seeds(7, 1, 2)
    ]
    results, seen = deploy_batch(jobs)
    T = HORIZONS.T_act
    assert len(seen) == 2 * (STEPS // T) and not decider._episodes  # taken, then forgotten
    for (_, steps), e in zip(results, (0, 1), strict=True):
        mine = seen.episode == e
        assert list(seen.decision[mine]) == list(range(STEPS // T))
        for d, k, r in zip(seen.decision[mine], seen.k[mine], seen.reward[mine], strict=True):
            window = steps.iloc[d * T : (d + 1) * T]
            assert (window["k"] == k).all()
            assert r == horizon_reward(window["nll"].to_numpy(), T)


@pytest.mark.slow
def test_round_heads_are_the_closed_form_posterior_whatever_the_batching(heads, policy, plan):
    kw = dict(rounds=2, episodes_per_round=3, rule="ts", weight=1.0, seed=5, steps=STEPS)
    alone = run_online(heads, policy, (plan,), SETTING, lockstep=1, **kw)
    together = run_online(heads, policy, (plan,), SETTING, lockstep=3, **kw)
    for a, b in zip(alone.heads, together.heads, strict=True):
        np.testing.assert_array_equal(a.mu, b.mu)
        np.testing.assert_array_equal(a.Sigma, b.Sigma)
    pd.testing.assert_frame_equal(alone.observations, together.observations)
    np.testing.assert_array_equal(alone.features, together.features)
    assert alone.rounds == 2 and len(alone.deployments) == 6
    assert alone.heads[0] is heads and alone.selector is alone.heads[-1]
    # round r's heads: the offline posterior conditioned on every reward of rounds 1..r, by Woodbury
    std = heads.standardizer
    obs = alone.observations
    for r in (1, 2):
        seen = (obs["round"] <= r).to_numpy()
        for j in range(heads.n_experts):
            mine = seen & (obs["k"] == j).to_numpy()
            phi_s = std.features(alone.features[mine]).astype(np.float64)
            r_s = std.rewards(obs["reward"].to_numpy()[mine], obs["k"].to_numpy()[mine])
            S0, m0 = heads.Sigma[j].astype(np.float64), heads.mu[j].astype(np.float64)
            G = phi_s @ S0 @ phi_s.T + float(heads.sigma_eta2[j]) * np.eye(mine.sum())
            gain = np.linalg.solve(G, phi_s @ S0).T
            np.testing.assert_allclose(alone.heads[r].mu[j], m0 + gain @ (r_s - phi_s @ m0), atol=1e-5)
            np.testing.assert_allclose(alone.heads[r].Sigma[j], S0 - gain @ phi_s @ S0, atol=1e-6)


def test_online_run_round_trips_through_its_folder(heads, tmp_path):
    rng = np.random.default_rng(2)
    phi = rng.standard_normal((4, heads.d)).astype(np.float32)
    obs = pd.DataFrame({"round": 1, "episode": [0, 0, 1, 1], "decision": [0, 1, 0, 1], "k": [0, 2, 2, 1]})
    obs["reward"] = rng.normal(-12, 1, 4)
    updated = heads.updated(phi, obs["reward"].to_numpy(), obs["k"].to_numpy())
    deployments = pd.DataFrame({"round": [1, 1], "episode": [0, 1], "nll": [12.0, 13.0]})
    run = OnlineRun((heads, updated), obs, phi, deployments)
    run.save(tmp_path)
    back = OnlineRun.load(tmp_path)
    assert back.rounds == 1
    np.testing.assert_array_equal(back.selector.mu, updated.mu)
    np.testing.assert_array_equal(back.features, phi)
    pd.testing.assert_frame_equal(back.observations, obs)
    pd.testing.assert_frame_equal(back.deployments, deployments)
    with pytest.raises(ValueError, match="feature rows"):
        OnlineRun((heads,), obs, phi[:2], deployments)
    with pytest.raises(ValueError, match="at least the offline heads"):
        OnlineRun((), obs, phi, deployments)


def test_no_observations_have_the_fields_and_dtypes_of_real_ones():
    """A round without learned decisions yields `Observations.empty`: concatenated with real rows it changes
    neither their dtypes nor their values."""
    none = Observations.empty(5)
    assert len(none) == 0
    for name in ("episode", "decision", "k"):
        field = getattr(none, name)
        assert field.shape == (0,) and field.dtype == np.int64, name
    assert none.reward.shape == (0,) and none.reward.dtype == np.float64
    assert none.phi.shape == (0, 5) and none.phi.dtype == np.float32
    real = Observations(
        np.array([1, 0], np.int64),
        np.array([0, 3], np.int64),
        np.array([2, 1], np.int64),
        np.array([-12.5, -11.0]),
        np.ones((2, 5), np.float32),
    )
    cat = Observations.concat([none, real])
    assert [getattr(cat, f).dtype for f in ("episode", "decision", "k", "reward", "phi")] == [
        np.int64,
        np.int64,
        np.int64,
        np.float64,
        np.float32,
    ]
    assert list(cat.decision) == [3, 0] and list(cat.k) == [1, 2]


def test_an_online_folder_whose_round_is_not_vbll_heads_is_refused(heads, tmp_path, monkeypatch):
    import components.evaluation.online as online

    phi = np.zeros((0, heads.d), np.float32)
    obs = pd.DataFrame({"round": [], "episode": [], "decision": [], "k": [], "reward": []})
    OnlineRun((heads, heads), obs, phi, pd.DataFrame({"round": [], "episode": [], "nll": []})).save(tmp_path)
    real = online.load_selector
    monkeypatch.setattr(online, "load_selector", lambda f: object() if f.name == "round_1" else real(f))
    with pytest.raises(ValueError, match=rf"{tmp_path.name}: every round must hold VBLL heads"):
        OnlineRun.load(tmp_path)


def test_observations_concat_in_episode_then_decision_order():
    def part(e, d):
        n = len(d)
        return Observations(
            np.full(n, e),
            np.array(d),
            np.zeros(n, int),
            np.arange(n, dtype=float),
            np.zeros((n, 2), np.float32),
        )

    cat = Observations.concat([part(2, [0, 1]), part(0, [0, 1, 2])])
    assert list(zip(cat.episode, cat.decision, strict=True)) == [(0, 0), (0, 1), (0, 2), (2, 0), (2, 1)]
    with pytest.raises(ValueError):
        Observations.concat([])


def test_the_decider_refuses_an_unknown_rule_or_window(heads, policy):
    with pytest.raises(ValueError, match="online rule"):
        OnlineVBLLDecider(heads, policy, "greedy", 1.0)
    for window in (0, True, 2.5):
        with pytest.raises(ValueError, match="feedback window"):
            OnlineVBLLDecider(heads, policy, "lcb", 1.0, window)


@pytest.mark.parametrize("rule", ["ucb", "ts"])
def test_long_window_feedback_is_the_eq_8_reward_of_the_steps_its_expert_held(heads, policy, plan, rule):
    """Thompson sampling draws anew at every decision, so only the hold keeps its expert inside a window
    (UCB on an unchanged posterior would choose the same expert anyway)."""
    H, T = 8, HORIZONS.T_act
    decider = OnlineVBLLDecider(heads, policy, rule, 1.0, window=H)
    jobs = [
        EpisodeJob(plan, s, decider, "rule", WORLD, HORIZONS, EXPERTS, STEPS)
        for s in deployment_seeds(7, 1, 2)
    ]
    results, seen = deploy_batch(jobs)
    learned = STEPS // H  # windows that fit in the episode, one every H / T decisions
    assert len(seen) == 2 * learned and not decider._episodes
    for (_, steps), e in zip(results, (0, 1), strict=True):
        mine = seen.episode == e
        assert list(seen.decision[mine]) == list(range(0, learned * H // T, H // T))
        for d, k, r in zip(seen.decision[mine], seen.k[mine], seen.reward[mine], strict=True):
            assert (steps.iloc[d * T : d * T + H]["k"] == k).all()  # one expert drove the whole window
            assert r == horizon_reward(steps.iloc[d * T : d * T + H]["nll"].to_numpy(), H)


def test_taking_observations_skips_episodes_without_rows(heads, policy, plan):
    decider = OnlineVBLLDecider(heads, policy, "ucb", 1.0)
    jobs = [
        EpisodeJob(plan, s, decider, "rule", WORLD, HORIZONS, EXPERTS, STEPS)
        for s in deployment_seeds(7, 1, 2)
    ]
    run_lockstep(jobs)
    seen = decider.take_observations([5, 1, 0])  # episode 5 never ran
    assert list(zip(seen.episode, seen.decision, strict=True)) == [
        (e, d) for e in (0, 1) for d in range(STEPS // HORIZONS.T_act)
    ]
    assert seen.episode.dtype == np.int64 and len(decider.take_observations([0, 1])) == 0  # taken once


def test_run_online_numbers_the_observations_of_every_round_from_zero(heads, policy, plan):
    run = run_online(
        heads, policy, (plan,), SETTING, rounds=2, episodes_per_round=1, rule="ucb", weight=1.0, seed=5,
        steps=8, lockstep=1,
    )  # fmt: skip
    assert run.rounds == 2 and list(run.observations["round"]) == [1, 1, 2, 2]
    assert list(run.observations.index) == [0, 1, 2, 3]
    assert list(run.deployments.index) == [0, 1]


def test_run_online_refuses_a_setting_without_experts_or_plans(heads, policy, plan):
    kw = dict(rounds=1, episodes_per_round=1, rule="ucb", weight=1.0, seed=5, steps=STEPS, lockstep=1)
    with pytest.raises(ValueError, match="deploys under rule execution"):
        run_online(heads, policy, (plan,), RolloutSetting(WORLD, HORIZONS, None), **kw)
    with pytest.raises(ValueError, match="at least one plan"):
        run_online(heads, policy, (), SETTING, **kw)


@pytest.mark.slow
def test_run_online_passes_its_rule_weight_and_window_and_names_its_frames(heads, policy, plan):
    """UCB with a large weight departs from the greedy choice, LCB with weight 0 never does; a long window
    learns one decision per window that fits; the frames have their documented columns and a plain index."""
    logs = []
    kw = dict(rounds=1, episodes_per_round=2, seed=5, steps=STEPS, lockstep=2, window=8)
    run = run_online(heads, policy, (plan,), SETTING, rule="ucb", weight=50.0, log=logs.append, **kw)
    learned = STEPS // 8
    assert list(run.observations.columns) == ["round", "episode", "decision", "k", "reward"]
    assert list(run.observations.index) == list(range(2 * learned))
    assert run.observations.groupby("episode").size().tolist() == [learned, learned]
    assert list(run.deployments.columns[: len(DEPLOYMENT_COLUMNS) + 1]) == ["round", *DEPLOYMENT_COLUMNS]
    assert any(c.startswith("selected_") for c in run.deployments.columns) and len(run.deployments) == 2
    assert (run.deployments["rule_changed_share"] > 0).any()
    nll = run.deployments["nll"].mean()
    assert logs == [f"online VBLL round 1/1: {2 * learned} decisions, deployment NLL {nll:.2f}"]
    greedy = run_online(heads, policy, (plan,), SETTING, rule="lcb", weight=0.0, **kw)
    assert (greedy.deployments["rule_changed_share"] == 0).all()
