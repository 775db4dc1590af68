"""tools/oracle_variants.py: with the row's own tie rule it reproduces the profile's Oracle-rule episodes; the
saved evaluation is one `tools/compare_evaluations.py` reads; a bad episode count is refused."""

import pandas as pd
import pytest

from components.artifacts import load_artifact, save_artifact
from components.evaluation.deciders import Models, make_decider
from components.evaluation.registry import oracle_rule
from components.evaluation.rollout import MethodEvaluation, RolloutSetting, evaluate_method
from components.world.plan_set import load_plan_set
from params import load_profile, profile_path
from tools.compare_evaluations import compare
from tools.oracle_variants import main, run, variant_name

SMOKE = load_profile(profile_path("smoke"))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("store")
    save_artifact(load_plan_set(SMOKE.floorplans), root / "floorplans")
    return root


def test_with_the_rows_tie_rule_it_is_the_profiles_oracle_rule(store, tmp_path):
    e = SMOKE.evaluation
    spec = oracle_rule().bind(e)
    own = evaluate_method(
        spec.name,
        make_decider(spec, Models(), None),
        "rule",
        load_artifact(store / "floorplans", expected_kind="floorplans").plans,
        RolloutSetting(SMOKE.world, SMOKE.horizons, SMOKE.experts),
        e,
        episodes=1,
    )
    r = run("smoke", store, "lowest", 1, False, tmp_path / "lowest")
    saved = load_artifact(tmp_path / "lowest", expected_kind=MethodEvaluation.KIND)
    cols = ["seed", "nll", "rmse", "entropy"]
    pd.testing.assert_frame_equal(saved.episodes[cols], own.episodes[cols])
    assert r["episodes"] == 1 and r["nll"] == pytest.approx(float(own.episodes["nll"].iloc[0]))
    assert (
        main(["--profile", "smoke", "--store", str(store), "--episodes", "1", "--out", str(tmp_path / "hi")])
        == 0
    )
    assert compare(tmp_path / "lowest", tmp_path / "hi")["paired_episodes"] == 1


def test_an_episode_count_outside_the_oracles_is_refused(store, tmp_path):
    with pytest.raises(ValueError, match=r"--episodes must be in 1..evaluation.oracle_episodes \(2\), got 3"):
        run("smoke", store, "highest", 3, False, tmp_path / "x")
    with pytest.raises(ValueError, match="no held-out plans"):
        run("smoke", store, "highest", 1, True, tmp_path / "x")


def test_a_futures_variant_is_saved_under_its_name_and_pairs_with_the_row(store, tmp_path):
    r = run("smoke", store, "lowest", 1, False, tmp_path / "f2", futures=2)
    saved = load_artifact(tmp_path / "f2", expected_kind=MethodEvaluation.KIND)
    assert saved.method == "Oracle-rule, mean over 2 other futures (ours)" and r["episodes"] == 1
    run("smoke", store, "lowest", 1, False, tmp_path / "own")
    assert compare(tmp_path / "own", tmp_path / "f2")["paired_episodes"] == 1
    with pytest.raises(ValueError, match="needs futures >= 1"):
        run("smoke", store, "lowest", 1, False, tmp_path / "bad", knows="belief")
    with pytest.raises(ValueError, match="oracle futures must be an int >= 0, got -1"):
        run("smoke", store, "lowest", 1, False, tmp_path / "bad", futures=-1)
    assert not (tmp_path / "bad").exists()


def test_variant_names_say_what_differs_from_the_row():
    assert variant_name("lowest", 0) == "Oracle-rule (ours)"
    assert variant_name("highest", 0) == "Oracle-rule, ties to the highest k (ours)"
    assert (
        variant_name("highest", 4) == "Oracle-rule, ties to the highest k, mean over 4 other futures (ours)"
    )
