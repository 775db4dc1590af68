"""The held-out stage: a profile that names held-out plans gets every Table I method evaluated on them,
`table_i_heldout` and `claims_heldout`; a profile without them gets none of it (the smoke graph)."""

import io

import dagster as dg
import pandas as pd
import pytest

from components.artifacts import load_artifact
from components.evaluation.registry import table_i_heldout, world_fidelity
from components.reports.claims import ORACLE_SHARE
from params import load_profile, profile_path
from pipeline.assets.tables import ORACLE_GAP
from pipeline.definitions import build_definitions
from pipeline.io_manager import ArtifactIOManager
from pipeline.resources import EpisodeEngine

SMOKE = load_profile(profile_path("smoke"))


def _with_heldout():
    fp = SMOKE.floorplans
    floorplans = fp.model_copy(
        update={
            "procedural": fp.procedural.model_copy(update={"seeds": (0, 1, 2)}),
            "heldout_ids": ("procedural-2",),
        }
    )
    evaluation = SMOKE.evaluation.model_copy(update={"episodes": 2, "steps": 24})
    return SMOKE.model_copy(update={"floorplans": floorplans, "evaluation": evaluation})


def _graph(profile, tmp_path):
    return build_definitions(profile, tmp_path, EpisodeEngine()).resolve_asset_graph()


def test_the_smoke_graph_has_no_heldout_stage(tmp_path):
    keys = {k.to_user_string() for k in _graph(SMOKE, tmp_path).get_all_asset_keys()}
    assert not {k for k in keys if "heldout" in k}


def test_heldout_plans_add_every_table_i_method_and_their_tables(tmp_path):
    graph = _graph(_with_heldout(), tmp_path)
    keys = {k.to_user_string() for k in graph.get_all_asset_keys()}
    layout = table_i_heldout()  # the paper's rows and our rule rows
    expected = {f"{s.asset_name}_heldout" for s in layout}
    assert expected <= keys and len(expected) == len(layout)
    for name in ("table_i_heldout", "claims_heldout"):
        deps = {k.to_user_string() for k in graph.get(dg.AssetKey(name)).parent_keys}
        assert deps == expected | {"floorplans"}
    # world_fidelity adds the held-out twins of its rows, Oracle-rule's included.
    fidelity = {k.to_user_string() for k in graph.get(dg.AssetKey("world_fidelity")).parent_keys}
    rows = world_fidelity()
    assert fidelity == {s.asset_name for s in rows} | {
        f"{s.asset_name}_heldout" for s in rows if s in set(layout)
    }
    assert {"eval_oracle_rule", "eval_oracle_rule_heldout"} <= fidelity
    assert "eval_vbll_cf" in keys and "eval_vbll_cf_heldout" not in keys
    # A held-out evaluation reads the same models as its training-plan twin.
    for s in layout:
        twin = {k.to_user_string() for k in graph.get(dg.AssetKey(s.asset_name)).parent_keys}
        held = {k.to_user_string() for k in graph.get(dg.AssetKey(f"{s.asset_name}_heldout")).parent_keys}
        assert held == twin, s.name


@pytest.mark.slow
def test_a_heldout_evaluation_runs_on_the_heldout_plans_only(tmp_path):
    profile = _with_heldout()
    defs = build_definitions(profile, tmp_path, EpisodeEngine())
    assets = [
        defs.get_assets_def(dg.AssetKey(k))
        for k in ("floorplans", "eval_explore_rule_heldout", "eval_explore_rule")
    ]
    result = dg.materialize(
        assets,
        resources={
            "io_manager": ArtifactIOManager(base_dir=str(tmp_path)),
            "episode_engine": EpisodeEngine(),
        },
    )
    assert result.success
    held = load_artifact(tmp_path / "eval_explore_rule_heldout", expected_kind="method_evaluation")
    train = load_artifact(tmp_path / "eval_explore_rule", expected_kind="method_evaluation")
    assert set(held.episodes["plan"]) == {"procedural-2"}
    assert set(train.episodes["plan"]) == {"procedural-0", "procedural-1"}
    assert len(held.episodes) == profile.evaluation.rule_episodes
    assert not pd.Series(held.episodes["nll"]).isna().any()


@pytest.mark.slow
def test_the_whole_graph_with_a_heldout_plan_materializes_in_process(tmp_path):
    """Every asset, the held-out stage included, on a micro variant of the smoke profile (tiny budgets: this
    checks the wiring of the held-out tables and claims, not their numbers)."""
    p = _with_heldout()
    p = p.model_copy(
        update={
            "evaluation": p.evaluation.model_copy(update={"steps": 16, "episodes": 1, "oracle_horizon": 4}),
            "data": p.data.model_copy(update={"episodes_per_expert": 2, "steps_per_episode": 40}),
            "models": p.models.model_copy(
                update={"train": p.models.train.model_copy(update={"steps": 10, "snapshot_steps": (5,)})}
            ),
        }
    )
    defs = build_definitions(p, tmp_path, EpisodeEngine())
    result = dg.materialize(
        list(defs.assets),
        resources={
            "io_manager": ArtifactIOManager(base_dir=str(tmp_path)),
            "episode_engine": EpisodeEngine(),
        },
    )
    assert result.success
    table = load_artifact(tmp_path / "table_i_heldout", expected_kind="rendered_table")
    frame = pd.read_csv(io.StringIO(table.csv))
    assert list(frame["method"]) == [r.label for r in table_i_heldout().rows]
    assert "held-out plans: procedural-2" in table.extras["settings"]
    assert "Oracle-rule (ours) (H = 4 steps)" in table.extras[ORACLE_GAP]
    rendered = load_artifact(tmp_path / "claims_heldout", expected_kind="rendered_table")
    claims = pd.read_csv(io.StringIO(rendered.csv))
    # Table I decides C1-C3 and C6, and our C7 for VBLL-rule, VBLL-CF-rule and both online rows; one
    # episode decides nothing.
    ids = ["C1", "C2", "C3", "C6", "C7a (ours)", "C7b (ours)", "C7c (ours)", "C7d (ours)"]
    assert list(claims["id"]) == ids and set(claims["verdict"]) == {"unresolved"}
    # The held-out oracle gives every C7 row its share of the oracle gap there.
    shares = rendered.extras[ORACLE_SHARE]
    assert all(f"| {c} |" in shares for c in ids[4:])
