"""`mechanism_ablation` (ours): C1 decided in MATT-Diff v1's world with each mechanism switched off in turn.

Built only for a profile whose world turns on v1 mechanisms (`world.variant`, DESIGN.md section 5b) and asks
for it (`evaluation.ablation_episodes` > 0). For every switch that is on, an asset `ablation_without_<switch>`
runs the rule-based rows C1 names (Explore-, Reacq-, Track-, Random- and VBLL-rule) again on the training
plans in the world with that switch off (`WorldParams.with_switches`), on the same paired seeds; the
profile's own evaluations, cut to the same episodes, give the row with every mechanism on, and
`mechanism_ablation` decides C1 in every world. One asset per switch, so the worlds run side by side on the
cores (and beside the other evaluations) and a change to one world re-runs only its asset. VBLL-rule keeps
the heads and encoder trained in the profile's world: the ablation changes the world the experts act in,
not what the selector learned.
"""

import dagster as dg
import pandas as pd

from components.evaluation.deciders import Models, make_decider
from components.evaluation.registry import table_i, table_ii, table_iii
from components.evaluation.rollout import MethodEvaluation, RolloutSetting, evaluate_method
from components.reports.artifact import RenderedTable
from components.reports.claims import paper_claims
from components.reports.records import BOOTSTRAP
from components.reports.worlds import (
    FULL_WORLD,
    ablation_label,
    mechanism_ablation,
    mechanism_ablation_markdown,
)
from components.world.plan_set import FloorPlanSet
from params import Profile
from pipeline.assets.common import output, versioned_asset
from pipeline.assets.evaluations import ROLLOUT_PARAMS, method_inputs
from pipeline.resources import EpisodeEngine
from pipeline.versioning import ParamsView

WORLD_PARAMS = (*ROLLOUT_PARAMS, "experts", "evaluation.ablation_episodes", "evaluation.lam")
"""What one world's episodes read (ROLLOUT_PARAMS holds the world, its switches included)."""
PARAMS = (*WORLD_PARAMS, "evaluation.lambdas", *BOOTSTRAP)
"""What the decision reads besides: C1's rows (named from Table III's lambdas too) and the bootstrap."""
ROW = "row"
"""Column of a world asset's tables naming the C1 row an episode or step belongs to."""


def c1_rows():
    """The rows C1 compares: Table I's rule-based rows of the paper (not ours)."""
    return [s for s in table_i() if s.execution == "rule" and not s.ours]


def world_asset_name(switch: str) -> str:
    """The asset of the world with `switch` off."""
    return f"ablation_without_{switch}"


def _row_inputs(rows) -> dict[str, dg.AssetIn]:
    ins: dict[str, dg.AssetIn] = {}
    for spec in rows:
        ins |= method_inputs(spec)
    return ins


def _world_asset(profile: Profile, switch: str, rows) -> dg.AssetsDefinition:
    @versioned_asset(
        profile,
        name=world_asset_name(switch),
        params=WORLD_PARAMS,
        prefix="ablw1",
        group="ablation",
        ins=_row_inputs(rows),
        kinds={"parquet"},
        extra_version={"switch": switch},
        description=f"C1's rule-based rows on the training plans in the profile's world with {switch} off "
        "(ours): the paired seeds of the first evaluation.ablation_episodes episodes; a `row` column names "
        "the row.",
    )
    def world(
        context: dg.AssetExecutionContext, params: ParamsView, episode_engine: EpisodeEngine, **inputs
    ) -> dg.Output[MethodEvaluation]:
        e = params.evaluation
        plans: FloorPlanSet = inputs["floorplans"]
        models = Models(
            conditioned=inputs["diffusion_checkpoint"].policy, selector=inputs["vbll_heads"].selector
        )
        setting = RolloutSetting(
            params.world.with_switches(**{switch: False}), params.horizons, params.experts
        )
        results = {}
        with episode_engine.executor() as executor:
            for spec in rows:
                results[spec.name] = evaluate_method(
                    spec.name,
                    make_decider(spec.bind(e), models, None),
                    "rule",
                    plans.plans,
                    setting,
                    e,
                    log=context.log.info,
                    executor=executor,
                    episodes=e.ablation_episodes,
                )
        value = MethodEvaluation(
            ablation_label(switch),
            pd.concat([r.episodes.assign(**{ROW: name}) for name, r in results.items()], ignore_index=True),
            pd.concat([r.steps.assign(**{ROW: name}) for name, r in results.items()], ignore_index=True),
        )
        meta = {
            f"{name}: NLL, mean over episodes (nats)": float(r.episodes["nll"].mean())
            for name, r in results.items()
        }
        return output(value, {"episodes per row": e.ablation_episodes, **meta})

    return world


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """One asset per v1 switch that is on, and the ablation over them; nothing for a world without v1
    mechanisms or without ablation episodes."""
    if profile.world.variant.is_described or profile.evaluation.ablation_episodes == 0:
        return []
    rows = c1_rows()
    on = [name for name, value in profile.world.variant.switches.items() if value]
    worlds = [_world_asset(profile, switch, rows) for switch in on]
    ins = {spec.asset_name: dg.AssetIn() for spec in rows}
    ins |= {world_asset_name(switch): dg.AssetIn() for switch in on}

    @versioned_asset(
        profile,
        name="mechanism_ablation",
        params=PARAMS,
        prefix="abl2",
        group="ablation",
        ins=ins,
        kinds={"markdown"},
        description="C1 in the profile's MATT-Diff v1 world with each v1 mechanism switched off in turn "
        "(ours), decided per world on the paired seeds.",
    )
    def ablation(context: dg.AssetExecutionContext, params: ParamsView, **inputs) -> dg.Output[RenderedTable]:
        e = params.evaluation
        n = e.ablation_episodes
        claim = paper_claims(table_i(), table_ii(), table_iii(e.lambdas))[0]
        worlds: dict[str, dict[str, pd.DataFrame]] = {FULL_WORLD: {}}
        for spec in rows:
            ep = inputs[spec.asset_name].episodes
            worlds[FULL_WORLD][spec.name] = ep[ep["episode"] < n]
        for switch in on:
            ep = inputs[world_asset_name(switch)].episodes
            worlds[ablation_label(switch)] = {
                spec.name: ep[ep[ROW] == spec.name].drop(columns=ROW).reset_index(drop=True) for spec in rows
            }
        table, comparisons = mechanism_ablation(worlds, claim, e.bootstrap_samples, e.bootstrap_seed)
        rendered = RenderedTable(
            "mechanism_ablation",
            mechanism_ablation_markdown(table, comparisons, claim),
            table.to_csv(index=False),
            table.to_latex(index=False, float_format="%.3f"),
            {"raw comparisons": comparisons.to_markdown(index=False, floatfmt=".3f")},
        )
        verdicts = {f"{claim.id} {r['world']}": r["verdict"] for _, r in table.iterrows()}
        return output(rendered, {**verdicts, "table": dg.MetadataValue.md(rendered.markdown)})

    return [*worlds, ablation]
