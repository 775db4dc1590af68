"""The ablation is in the graph exactly when the world turns on v1 mechanisms and episodes are asked for: one
world asset per switch that is on (reading the plans and the checkpoint and heads VBLL-rule needs) and
`mechanism_ablation` over them and the C1 rows' own evaluations; each world has its own code version."""

import dagster as dg

from params import load_profile, profile_path
from pipeline.assets import ablation


def _profile(**evaluation):
    p = load_profile(profile_path("smoke"))
    world = p.world.model_copy(update={"variant": p.world.variant.model_validate({"preset": "mattdiff_v1"})})
    world = type(p.world).model_validate({**world.model_dump(exclude={"sensor"})})
    return p.model_copy(update={"world": world, "evaluation": p.evaluation.model_copy(update=evaluation)})


def test_the_ablation_exists_only_in_a_v1_world_with_episodes():
    assert ablation.build(load_profile(profile_path("smoke"))) == []
    assert ablation.build(_profile(ablation_episodes=0)) == []
    profile = _profile(ablation_episodes=10)
    *worlds, decision = ablation.build(profile)
    on = [k for k, v in profile.world.variant.switches.items() if v]
    assert len(on) >= 2
    names = [w.key.to_user_string() for w in worlds]
    assert names == [ablation.world_asset_name(s) for s in on]
    rows = {s.asset_name for s in ablation.c1_rows()}
    assert {"eval_explore_rule", "eval_vbll_rule"} <= rows
    for w in worlds:
        assert isinstance(w, dg.AssetsDefinition)
        # a world re-runs its rows itself: it reads the models, never the profile's own evaluations
        assert {k.to_user_string() for k in w.dependency_keys} == {
            "floorplans",
            "diffusion_checkpoint",
            "vbll_heads",
        }
    assert {k.to_user_string() for k in decision.dependency_keys} == rows | set(names)


def test_each_world_has_its_own_version():
    worlds = ablation.build(_profile(ablation_episodes=10))[:-1]
    versions = {w.code_versions_by_key[w.key] for w in worlds}
    assert len(versions) == len(worlds)
    fewer = ablation.build(_profile(ablation_episodes=11))[:-1]
    assert {w.code_versions_by_key[w.key] for w in fewer}.isdisjoint(versions)
