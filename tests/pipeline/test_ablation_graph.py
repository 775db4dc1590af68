"""`mechanism_ablation` is in the graph exactly when the world turns on v1 mechanisms and episodes are asked
for; it reads the C1 rows' evaluations, the heads and checkpoint VBLL-rule needs, and the plans."""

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
    (asset,) = ablation.build(_profile(ablation_episodes=10))
    assert isinstance(asset, dg.AssetsDefinition)
    deps = {k.to_user_string() for k in asset.dependency_keys}
    rows = {s.asset_name for s in ablation.c1_rows()}
    assert {"eval_explore_rule", "eval_vbll_rule"} <= rows
    assert deps == rows | {"floorplans", "diffusion_checkpoint", "vbll_heads"}
