"""tools/feature_heads.py: heads on the tracking features (alone or beside phi_W(o)) are fitted on the
labelled training states and their long labels, and choose under rule execution from what the deployment
observation says; an unknown feature set is refused."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from components.data.collect import collect_demonstrations
from components.data.dataset import PolicySamples
from components.evaluation.deciders import RuleDecider, SelectorChooser
from components.models.checkpoint import FrozenFeatures
from components.models.policy import ExpertConditionedPolicy
from components.models.train import extract_features
from components.selectors.state_features import TRACKING_FEATURE_NAMES, demonstration_tracking_features
from components.selectors.training import counterfactual_training_rows
from components.world.floorplan import load_houseexpo
from components.world.observation import TARGET_FEATURES
from tools.feature_heads import featurizer, fit_heads, training_choices
from tools.held_selector import held_row
from tools.rule_run import evaluate_rule

D = len(TRACKING_FEATURE_NAMES)


@pytest.fixture(scope="module")
def setup(shared_data):
    profile, spec = held_row("smoke", "vbll_cf_rule", 1)
    small = {"episodes_per_expert": 4, "steps_per_episode": 80, "counterfactual_every": 10}
    data = profile.data.model_copy(update={**small, "counterfactual_horizon": 8})
    profile = profile.model_copy(update={"data": data})
    plan = load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)
    demos = collect_demonstrations((plan,), profile.world, profile.horizons, profile.experts, data)
    w = profile.world
    policy = ExpertConditionedPolicy(
        profile.models, profile.horizons, w.robot, w.observation.map_px, w.targets.n_max, TARGET_FEATURES,
        conditioned=True, generator=torch.Generator().manual_seed(2),
    ).eval()  # fmt: skip
    samples = PolicySamples(demos)
    steps = demos.steps.iloc[samples.rows]
    encoder = FrozenFeatures(
        extract_features(policy, samples, batch_size=32),
        steps["reward"].to_numpy(),
        steps["expert"].to_numpy().astype("int64"),
        steps["episode"].to_numpy().astype("int64"),
        samples.rows.astype("int64"),
    )
    return profile, spec, demos, encoder, policy, plan


def test_tracking_heads_are_fitted_on_the_labelled_states_and_their_labels(setup):
    profile, _, demos, encoder, _, _ = setup
    heads = fit_heads(profile, demos, encoder, "tracking")
    rows = counterfactual_training_rows(demos, profile.selectors.heldout_episodes)
    x = demonstration_tracking_features(demos, rows, profile.world.sensor, profile.world.beliefs)
    mean, std = heads.scores(x)
    assert mean.shape == (len(rows), 3) and (std > 0).all()
    # a linear head on these eight features fits its own labels better than their mean does
    r = demos.counterfactual_rewards(rows, True)
    assert ((mean - r) ** 2).mean() < ((r - r.mean(0)) ** 2).mean()
    with pytest.raises(ValueError, match="8"):
        heads.scores(np.zeros((2, D + 1), np.float32))


def test_both_puts_the_tracking_features_beside_the_encoders(setup):
    profile, _, demos, encoder, _, _ = setup
    heads = fit_heads(profile, demos, encoder, "both")
    d = encoder.phi.shape[1]
    heads.scores(np.zeros((1, d + D), np.float32))
    with pytest.raises(ValueError):
        heads.scores(np.zeros((1, d), np.float32))
    with pytest.raises(ValueError, match="--features must be one of"):
        fit_heads(profile, demos, encoder, "encoder")
    with pytest.raises(ValueError, match="needs the demonstrations' encoder features"):
        fit_heads(profile, demos, None, "both")
    # the tracking features alone need no encoder
    assert fit_heads(profile, demos, None, "tracking").d == D


@pytest.mark.parametrize("features", ["tracking", "both"])
def test_the_row_reads_the_features_of_its_own_observations(setup, features):
    profile, spec, demos, encoder, policy, plan = setup
    heads = fit_heads(profile, demos, encoder, features)
    featurize = featurizer(profile, policy, features)
    seen = []

    def recording(obs):
        out = featurize(obs)
        seen.append(out)
        return out

    decider = RuleDecider(SelectorChooser(heads, spec.rule, spec.lam), policy, recording)
    result = evaluate_rule("feature heads", decider, (plan,), profile, 1)
    decisions = len(result.steps) // profile.horizons.T_act
    assert len(seen) >= decisions - 1 and all(s.shape[1] == heads.config()["d"] for s in seen)
    # each chosen expert is the LCB argmax of the heads' scores on those features, up to ties (explore's and
    # reacquire's labels are equal wherever no belief is valid, and so are their heads there)
    ks = result.steps["k"].to_numpy()[:: profile.horizons.T_act][: len(seen)]
    mean, std = heads.scores(torch.cat(seen).numpy())
    lcb = (mean - spec.lam * std)[: len(ks)]
    assert (lcb[np.arange(len(ks)), ks] >= lcb.max(axis=1) - 1e-4).all()


def test_training_choices_count_the_rules_choices_and_regret_by_hand(setup):
    profile, _, demos, encoder, _, _ = setup
    heads = fit_heads(profile, demos, encoder, "tracking")
    out = training_choices(profile, demos, encoder, heads, "tracking")
    rows = counterfactual_training_rows(demos, profile.selectors.heldout_episodes)
    x = demonstration_tracking_features(demos, rows, profile.world.sensor, profile.world.beliefs)
    r = demos.counterfactual_rewards(rows, True)
    mean, std = heads.scores(x)
    lam = profile.evaluation.lam
    k = np.argmax(mean - lam * std, axis=1)
    assert out["states"] == len(rows)
    assert out[f"lam_{lam:g}_predictive_regret"] == pytest.approx((r.max(1) - r[np.arange(len(r)), k]).mean())
    assert out[f"lam_{lam:g}_predictive_track_share"] == pytest.approx((k == 2).mean())
    assert out["track_predictive_std"] == pytest.approx(std[:, 2].mean())
    assert out["track_epistemic_std"] < out["track_predictive_std"]
    # at lambda 0 the std does not enter
    for name in ("explore", "reacquire", "track"):
        assert out[f"lam_0_predictive_{name}_share"] == out[f"lam_0_epistemic_{name}_share"]
    assert sum(
        out[f"lam_{lam:g}_epistemic_{n}_share"] for n in ("explore", "reacquire", "track")
    ) == pytest.approx(1)
