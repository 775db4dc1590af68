"""tools/held_selector.py: hold 1 is the registry's row, episode for episode; a longer hold changes the
episodes and asks the heads less often; rows that are not selecting rule rows and bad counts are refused."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from components.evaluation.deciders import Models, make_decider
from components.evaluation.rollout import RolloutSetting, evaluate_method
from components.models.policy import ExpertConditionedPolicy
from components.selectors.registry import fit_selector
from components.world.observation import TARGET_FEATURES
from components.world.plan_set import load_plan_set
from tools.held_selector import evaluate_held, held_row, run

SMOKE_ARG = "smoke"


@pytest.fixture(scope="module")
def setup(shared_data):
    profile, spec = held_row(SMOKE_ARG, "vbll_rule", 1)
    w = profile.world
    policy = ExpertConditionedPolicy(
        profile.models,
        profile.horizons,
        w.robot,
        w.observation.map_px,
        w.targets.n_max,
        TARGET_FEATURES,
        conditioned=True,
        generator=torch.Generator().manual_seed(2),
    ).eval()
    rng = np.random.default_rng(0)
    N, d = 240, profile.models.encoder.d
    phi = rng.standard_normal((N, d)).astype(np.float32)
    heads = fit_selector("vbll", phi, rng.normal(-12.0, 2.0, N), np.arange(N) % 3, profile.selectors)
    plans = load_plan_set(profile.floorplans).plans
    return profile, spec, Models(conditioned=policy, selector=heads), plans


def test_hold_one_is_the_registrys_row_and_a_longer_hold_changes_the_choices(setup):
    profile, spec, models, plans = setup
    own = evaluate_method(
        spec.name,
        make_decider(spec, models, None),
        "rule",
        plans,
        RolloutSetting(profile.world, profile.horizons, profile.experts),
        profile.evaluation,
        episodes=1,
    )
    one = evaluate_held(profile, spec, models, plans, 1, 1)
    cols = ["seed", "nll", "rmse", "entropy"]
    pd.testing.assert_frame_equal(one.episodes[cols], own.episodes[cols])
    assert one.method == f"{spec.name}, each choice held 1 decisions, lambda {profile.evaluation.lam:g}"
    held = evaluate_held(profile, spec, models, plans, 4, 1)
    k_own, k_held = own.steps["k"].to_numpy(), held.steps["k"].to_numpy()
    T = profile.horizons.T_act
    # the held row's expert changes only at every 4th decision
    changes = np.flatnonzero(k_held[1:] != k_held[:-1]) + 1
    assert all(c % (4 * T) == 0 for c in changes)
    # the row's own choices change between those points, so holding them must change the episode
    own_changes = np.flatnonzero(k_own[1:] != k_own[:-1]) + 1
    assert any(c % (4 * T) != 0 for c in own_changes), "fixture heads never switch off the held grid"
    assert not np.array_equal(k_own, k_held)


def test_another_lambda_is_bound_to_the_row_and_a_bad_one_refused():
    profile, spec = held_row(SMOKE_ARG, "vbll_cf_rule", 1, lam=3.0)
    assert (profile.evaluation.lam, spec.lam) == (3.0, 3.0)
    assert (
        held_row(SMOKE_ARG, "vbll_cf_rule", 1)[1].lam
        == held_row(SMOKE_ARG, "vbll_cf_rule", 1)[0].evaluation.lam
    )
    with pytest.raises(ValueError, match="lam"):
        held_row(SMOKE_ARG, "vbll_cf_rule", 1, lam=-1.0)


def test_the_sticky_row_switches_less_and_is_refused_for_rules_it_does_not_have(setup):
    profile, spec, models, plans = setup
    own = evaluate_held(profile, spec, models, plans, 1, 1)
    sticky = evaluate_held(profile, spec, models, plans, 1, 1, sticky=True)
    assert sticky.method == f"{spec.name}, each choice held 1 decisions, sticky LCB, lambda {spec.lam:g}"
    T = profile.horizons.T_act

    def switches(ev) -> int:
        k = ev.steps["k"].to_numpy()[::T]
        return int((k[1:] != k[:-1]).sum())

    assert switches(sticky) < switches(own)
    online = held_row(SMOKE_ARG, "online_vbll_rule", 1)[1]
    with pytest.raises(ValueError, match="--sticky needs an offline LCB row"):
        evaluate_held(profile, online, models, plans, 1, 1, sticky=True)


def test_the_epistemic_row_is_the_row_on_the_epistemic_heads_and_names_it(setup):
    profile, spec, models, plans = setup
    ev = evaluate_held(profile, spec, models, plans, 1, 1, epistemic=True)
    assert ev.method == f"{spec.name}, each choice held 1 decisions, epistemic std, lambda {spec.lam:g}"
    epistemic = Models(conditioned=models.conditioned, selector=models.selector.epistemic())
    plain = evaluate_held(profile, spec, epistemic, plans, 1, 1)
    cols = ["seed", "nll", "rmse", "entropy"]
    pd.testing.assert_frame_equal(ev.episodes[cols], plain.episodes[cols])
    np.testing.assert_array_equal(ev.steps["k"].to_numpy(), plain.steps["k"].to_numpy())
    with pytest.raises(ValueError, match="--epistemic needs VBLL heads"):
        evaluate_held(profile, spec, Models(conditioned=models.conditioned, selector=object()), plans, 1, 1,
                      epistemic=True)  # fmt: skip


def test_rows_that_hold_nothing_and_bad_counts_are_refused(tmp_path):
    with pytest.raises(ValueError, match="no method key"):
        held_row(SMOKE_ARG, "nope", 1)
    with pytest.raises(ValueError, match="not a selecting rule row"):
        held_row(SMOKE_ARG, "track_rule", 1)
    with pytest.raises(ValueError, match=r"--episodes must be in 1..evaluation.rule_episodes \(3\), got 4"):
        held_row(SMOKE_ARG, "vbll_rule", 4)
    with pytest.raises(ValueError, match="not a selecting rule row"):
        run(SMOKE_ARG, tmp_path, "vbll", 5, 1, False, tmp_path / "out")
    assert not (tmp_path / "out").exists()
