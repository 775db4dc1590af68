"""Selector diagnostics (components/evaluation/diagnostics.py).

Cases: the metrics on hand-computed rewards; a calibrated Gaussian predictive covers its nominal share; a
selector that knows the counterfactual rewards has no regret and rank correlation 1; held-out states are
exactly the labelled rows of the held-out episodes; the probe's episode is the Random-rule episode and its
labels are the branches' rewards; the scores make the stored diagnostics (components/reports), which
round-trip.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from components.branching.branching import counterfactual_rewards
from components.data.dataset import Demonstrations
from components.evaluation.deciders import Models, make_decider
from components.evaluation.diagnostics import (
    CounterfactualProbe,
    CounterfactualStates,
    SelectorCase,
    SelectorScores,
    calibration,
    coverage,
    diagnose,
    heldout_states,
    score_selector,
)
from components.evaluation.registry import by_name, table_i
from components.evaluation.rollout import STEP_TIMING_COLUMNS, paired_seeds, run_episode
from components.experts.experts import make_expert
from components.models.checkpoint import FrozenFeatures
from components.models.policy import ExpertConditionedPolicy
from components.reports.artifact import SelectorDiagnostics
from components.reports.report import selector_report
from components.world.env import TrackingEnv
from components.world.floorplan import load_houseexpo
from components.world.observation import TARGET_FEATURES
from params.evaluation import EvaluationParams
from params.experts import ExpertParams
from params.models import DiffusionParams
from params.world import ObservationParams, TargetParams, WorldParams

_GOLDEN = Path(__file__).resolve().parents[2] / "golden"
_spec = importlib.util.spec_from_file_location("regenerate_models", _GOLDEN / "regenerate_models.py")
gm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gm)

torch.set_num_threads(1)


class KnownRewards:
    """A selector that reads the counterfactual rewards off phi's first K columns (a perfect model)."""

    name = "vbll"

    def __init__(self, std: float | None = 0.5, sign: float = 1.0) -> None:
        self.std, self.sign = std, sign

    def scores(self, phi):
        mean = self.sign * np.asarray(phi, dtype=np.float64)[:, :3]
        return mean, None if self.std is None else np.full_like(mean, self.std)


def _states(rewards: np.ndarray) -> CounterfactualStates:
    N = len(rewards)
    phi = np.concatenate([rewards[:, :, 0], np.zeros((N, 2))], axis=1).astype(np.float32)
    return CounterfactualStates("heldout_demonstrations", phi, rewards, (4, 20), np.arange(N))


def test_metrics_on_hand_computed_rewards():
    r = np.array([[0.0, 1.0, 2.0], [5.0, 5.0, 5.0], [3.0, 1.0, 2.0]])
    m = score_selector(r.copy(), None, np.array([2, 0, 1]), r)
    assert m["regret"] == pytest.approx(2.0 / 3.0)  # best - chosen: 0, 0 (tie), 3 - 1
    assert m["accuracy"] == pytest.approx(2.0 / 3.0)
    assert m["distinct"] == pytest.approx(2.0 / 3.0)
    assert m["rank_corr"] == pytest.approx(1.0) and m["rank_corr_pooled"] == pytest.approx(1.0)
    assert math.isnan(m["coverage_50"])
    flipped = score_selector(-r, None, np.array([0, 0, 1]), r)
    assert flipped["rank_corr"] == pytest.approx(-1.0)
    moe = score_selector(r / 10, None, np.array([2, 0, 0]), r, probabilities=True)
    assert math.isnan(moe["rank_corr_pooled"]) and moe["regret"] == 0.0


@pytest.mark.parametrize("q", [0.5, 0.9])
def test_a_calibrated_gaussian_covers_its_level(q):
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(20000, 3))
    std = rng.uniform(0.5, 2.0, size=mean.shape)
    r = mean + std * rng.standard_normal(mean.shape)
    assert coverage(mean, std, r, q) == pytest.approx(q, abs=0.01)
    assert coverage(mean, 0.5 * std, r, q) < q - 0.1


def test_a_perfect_selector_has_no_regret_and_a_wrong_one_has():
    rng = np.random.default_rng(1)
    st = _states(rng.normal(-10, 1, size=(50, 3, 2)))
    cases = [
        SelectorCase("Perfect", "a", KnownRewards(), "lcb", 1.0),
        SelectorCase("Backwards", "b", KnownRewards(sign=-1.0), "greedy", 0.0),
    ]
    table = diagnose(cases, [st]).set_index(["method", "window"])
    assert table.loc[("Perfect", 4), "regret"] == 0.0 and table.loc[("Perfect", 4), "accuracy"] == 1.0
    assert table.loc[("Perfect", 4), "rank_corr"] == pytest.approx(1.0)
    assert table.loc[("Backwards", 4), "regret"] > 0.5 and table.loc[("Backwards", 4), "rank_corr"] == -1.0
    assert (table["states"] == 50).all() and set(table["source"]) == {"heldout_demonstrations"}
    cal = calibration(cases, [st])
    assert (
        set(cal["window"]) == {4, 20}
        and (np.diff(cal[cal["method"] == "Perfect"]["coverage"][:10]) >= 0).all()
    )


def _labelled_demos() -> tuple[Demonstrations, FrozenFeatures]:
    rows = []
    for e in range(4):  # plan p: expert 0 episodes 0, 1; expert 1 episodes 2, 3
        for t in range(6):
            rows.append(
                {"episode": e, "plan": "p", "world": e % 2, "expert": e // 2, "t": t, "x": 0.0, "y": 0.0}
                | {"theta": 0.0}
                | {"v": 0.0, "omega": 0.0, "mode": "explore", "n_targets": 1, "nll": 1.0, "rmse": 1.0}
                | {"entropy": 1.0, "reward": -1.0, "cf": t % 3 == 0}
                | {
                    f"cf_reward_{n}": (-10.0 * e - t - k if t % 3 == 0 else np.nan)
                    for k, n in enumerate("abc")
                }
                | {
                    f"cf_reward_h_{n}": (-20.0 * e - t - k if t % 3 == 0 else np.nan)
                    for k, n in enumerate("abc")
                }
            )
    steps = pd.DataFrame(rows)
    N = len(steps)
    arrays = {
        name: np.zeros((N, 1)) for name in ("frames", "targets", "target_mask", "x_true", "mu", "Sigma")
    }
    arrays |= {"exist": np.zeros((N, 1), bool), "detected": np.zeros((N, 1), bool)}
    meta = {"experts": ["a", "b", "c"], "T_act": 4, "counterfactual_horizon": 20, "T_pred": 2, "T_obs": 1}
    demos = Demonstrations(steps, arrays, meta)
    rows_ = np.arange(N)[steps["t"].to_numpy() < 5][::-1]  # features in another order than the rows
    phi = np.stack([rows_, np.zeros_like(rows_)], axis=1).astype(np.float32)
    ep = steps["episode"].to_numpy()[rows_]
    feats = FrozenFeatures(phi, -np.ones(len(rows_)), steps["expert"].to_numpy()[rows_], ep, rows_)
    return demos, feats


def test_heldout_states_are_the_labelled_rows_of_the_heldout_episodes():
    demos, feats = _labelled_demos()
    st = heldout_states(feats, demos, 1)  # held out: episodes 1 and 3
    assert st.episode.tolist() == [1, 1, 3, 3] and st.windows == (4, 20)
    np.testing.assert_array_equal(st.phi[:, 0], [6, 9, 18, 21])  # rows of t = 0 and 3
    np.testing.assert_array_equal(st.rewards[0, :, 0], [-10, -11, -12])
    np.testing.assert_array_equal(st.rewards[3, :, 1], [-63, -64, -65])
    assert len(heldout_states(feats, demos, 0).phi) == 0


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)


def _tiny_world_and_policy() -> tuple[WorldParams, ExpertConditionedPolicy]:
    """The tiny world of the probe tests and an untrained conditioned policy for it."""
    world = WorldParams(
        observation=ObservationParams(map_px=gm.S), targets=TargetParams(n_min=gm.J, n_max=gm.J)
    )
    policy = ExpertConditionedPolicy(
        gm.TINY,
        gm.HORIZONS,
        gm.ROBOT,
        gm.S,
        gm.J,
        TARGET_FEATURES,
        True,
        generator=torch.Generator().manual_seed(0),
    ).eval()
    return world, policy


def test_the_probe_runs_the_random_rule_episode_and_labels_it_by_branching(plan):
    world, policy = _tiny_world_and_policy()
    experts = ExpertParams()
    steps = 6 * gm.HORIZONS.T_act

    def seeds():  # a fresh copy per episode: spawning children advances a SeedSequence
        return paired_seeds(EvaluationParams(episodes=1, steps=steps, seed=11))[0]

    probe = CounterfactualProbe(policy, 2, (gm.HORIZONS.T_act, 10))
    s_probe, per_probe = run_episode(plan, seeds(), probe, "rule", world, gm.HORIZONS, experts, steps)
    random_rule = make_decider(by_name(table_i())["Random-rule"], Models(), DiffusionParams())
    s_rand, per_rand = run_episode(plan, seeds(), random_rule, "rule", world, gm.HORIZONS, experts, steps)
    pd.testing.assert_frame_equal(
        per_probe.drop(columns=list(STEP_TIMING_COLUMNS)), per_rand.drop(columns=list(STEP_TIMING_COLUMNS))
    )
    assert s_probe["nll"] == s_rand["nll"]
    assert len(probe.phi) == 3 and probe.phi[0].shape == (gm.TINY.encoder.d,)
    # The first probe is at t = 0 with fresh planners: its labels are the branches of fresh experts.
    s = seeds()
    env = TrackingEnv(plan, world, gm.HORIZONS, s.env)
    rngs = [np.random.default_rng(ss) for ss in s.method.spawn(2)[0].spawn(3)]
    fresh = [make_expert(k, experts, world, rngs[k]) for k in range(3)]
    for x in fresh:
        x.reset(env)
    np.testing.assert_array_equal(
        probe.rewards[0], counterfactual_rewards(env, fresh, (gm.HORIZONS.T_act, 10))
    )


def test_the_scores_make_the_stored_diagnostics_which_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    st = _states(rng.normal(-10, 1, size=(8, 3, 2)))
    cases = [SelectorCase("Perfect", "a", KnownRewards(), "lcb", 1.0)]
    cal = calibration(cases, [st])
    art = selector_report(SelectorScores(diagnose(cases, [st]), cal))
    assert art.png[:8] == b"\x89PNG\r\n\x1a\n" and art.calibration is cal
    art.save(tmp_path)
    back = SelectorDiagnostics.load(tmp_path)
    pd.testing.assert_frame_equal(back.table, art.table)
    assert back.png == art.png and "| Perfect" in (tmp_path / "diagnostics.md").read_text()


def test_evaluation_states_are_the_probes_of_the_paired_episodes(plan):
    """`evaluation_states` on `ProbeEpisodes` equals probing each paired episode by hand (a plain loop), and
    the probe episodes refuse a setting without the experts (Random-rule executes them)."""
    from components.evaluation.diagnostics import ProbeEpisodes, evaluation_states
    from components.evaluation.rollout import RolloutSetting, episode_plan

    world, policy = _tiny_world_and_policy()
    steps, every, H = 4 * gm.HORIZONS.T_act, 2, 10
    p = EvaluationParams(episodes=2, steps=steps, seed=5)
    setting = RolloutSetting(world, gm.HORIZONS, ExpertParams())
    got = evaluation_states(ProbeEpisodes((plan,), tuple(paired_seeds(p)), setting, steps, every), policy, H)
    phi, rewards, episode = [], [], []
    for s in paired_seeds(p):
        probe = CounterfactualProbe(policy, every, (gm.HORIZONS.T_act, H))
        run_episode(
            episode_plan((plan,), s.index), s, probe, "rule", world, gm.HORIZONS, ExpertParams(), steps
        )
        phi, rewards, episode = phi + probe.phi, rewards + probe.rewards, episode + [s.index] * len(probe.phi)
    assert (got.source, got.windows) == ("evaluation", (gm.HORIZONS.T_act, H))
    np.testing.assert_array_equal(got.phi, np.stack(phi))
    np.testing.assert_array_equal(got.rewards, np.stack(rewards))
    assert got.episode.tolist() == episode and set(episode) == {0, 1}
    with pytest.raises(ValueError, match="experts"):
        ProbeEpisodes((plan,), tuple(paired_seeds(p)), RolloutSetting(world, gm.HORIZONS), steps, every)
