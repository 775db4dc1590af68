"""`mechanism_ablation` (ours): C1 decided in MATT-Diff v1's world with each mechanism switched off in turn.

Built only for a profile whose world turns on v1 mechanisms (`world.variant`, DESIGN.md section 5b) and asks
for it (`evaluation.ablation_episodes` > 0). For every switch that is on, the rule-based rows C1 names
(Explore-, Reacq-, Track-, Random- and VBLL-rule) run again on the training plans in the world with that
switch off (`WorldParams.with_switches`), on the same paired seeds; the profile's own evaluations, cut to
the same episodes, give the row with every mechanism on. VBLL-rule keeps the heads and encoder trained in
the profile's world: the ablation changes the world the experts act in, not what the selector learned.
"""

import dagster as dg

from components.evaluation.deciders import Models, make_decider
from components.evaluation.registry import table_i, table_ii, table_iii
from components.evaluation.rollout import RolloutSetting, evaluate_method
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

PARAMS = (
    *ROLLOUT_PARAMS,
    "experts",
    "evaluation.ablation_episodes",
    "evaluation.lam",
    "evaluation.lambdas",
    *BOOTSTRAP,
)


def c1_rows():
    """The rows C1 compares: Table I's rule-based rows of the paper (not ours)."""
    return [s for s in table_i() if s.execution == "rule" and not s.ours]


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """The ablation asset, or nothing for a world without v1 mechanisms or without ablation episodes."""
    if profile.world.variant.is_described or profile.evaluation.ablation_episodes == 0:
        return []
    rows = c1_rows()
    ins: dict[str, dg.AssetIn] = {}
    for spec in rows:
        ins |= method_inputs(spec)
        ins[spec.asset_name] = dg.AssetIn()

    @versioned_asset(
        profile,
        name="mechanism_ablation",
        params=PARAMS,
        prefix="abl1",
        group="ablation",
        ins=ins,
        kinds={"markdown"},
        description="C1 in the profile's MATT-Diff v1 world with each v1 mechanism switched off in turn "
        "(ours): the rule-based rows re-run on the paired seeds, one world per switch.",
    )
    def ablation(
        context: dg.AssetExecutionContext, params: ParamsView, episode_engine: EpisodeEngine, **inputs
    ) -> dg.Output[RenderedTable]:
        e = params.evaluation
        n = e.ablation_episodes
        plans: FloorPlanSet = inputs["floorplans"]
        models = Models(
            conditioned=inputs["diffusion_checkpoint"].policy, selector=inputs["vbll_heads"].selector
        )
        claim = paper_claims(table_i(), table_ii(), table_iii(e.lambdas))[0]
        worlds = {FULL_WORLD: {}}
        for spec in rows:
            ep = inputs[spec.asset_name].episodes
            worlds[FULL_WORLD][spec.name] = ep[ep["episode"] < n]
        on = [name for name, value in params.world.variant.switches.items() if value]
        with episode_engine.executor() as executor:
            for switch in on:
                world = params.world.with_switches(**{switch: False})
                results = {}
                for spec in rows:
                    decider = make_decider(spec.bind(e), models, None)
                    results[spec.name] = evaluate_method(
                        spec.name,
                        decider,
                        "rule",
                        plans.plans,
                        RolloutSetting(world, params.horizons, params.experts),
                        e,
                        log=context.log.info,
                        executor=executor,
                        episodes=n,
                    ).episodes
                worlds[ablation_label(switch)] = results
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

    return [ablation]
