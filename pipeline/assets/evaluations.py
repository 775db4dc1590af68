"""One `eval_<method>` asset per registered configuration, each depending only on the models it uses."""

import dagster as dg

from components.evaluation.deciders import Models, make_decider
from components.evaluation.registry import MethodSpec, all_methods, table_i_heldout
from components.evaluation.rollout import MethodEvaluation, RolloutSetting, evaluate_method
from components.reports.report import selection_markdown
from components.world.plan_set import FloorPlanSet
from params import Profile
from pipeline import checks
from pipeline.assets.common import output, versioned_asset
from pipeline.resources import EpisodeEngine
from pipeline.versioning import ParamsView

ROLLOUT_PARAMS = (
    "world",
    "horizons",
    "evaluation.steps",
    "evaluation.seed",
    "evaluation.lockstep",  # changes only the timing columns, which Table IV reports
)
SAMPLER_PARAMS = ("models.diffusion.sampler", "models.diffusion.ddim_steps")


def spec_params(spec: MethodSpec) -> tuple[str, ...]:
    """The profile values a spec reads, which `MethodSpec.bind` fills in (lambda, the oracle's look-ahead)."""
    return tuple(f"evaluation.{f}" for f in spec.params_fields)


def method_params(spec: MethodSpec) -> tuple[str, ...]:
    """Exactly the params one method's evaluation reads."""
    paths = [*ROLLOUT_PARAMS, f"evaluation.{spec.episodes_field}"]
    if spec.execution == "rule":
        paths.append("experts")
    else:
        paths.extend(SAMPLER_PARAMS)
    return (*paths, *spec_params(spec))


def method_inputs(spec: MethodSpec) -> dict[str, dg.AssetIn]:
    """The upstream assets one method reads."""
    ins = {"floorplans": dg.AssetIn()}
    if spec.uses_conditioned_policy:
        ins["diffusion_checkpoint"] = dg.AssetIn()
    if spec.uses_mattdiff:
        ins["mattdiff_checkpoint"] = dg.AssetIn()
    if spec.selector_asset:
        ins[spec.selector_asset] = dg.AssetIn()
    return ins


HELDOUT_SUFFIX = "_heldout"
"""Asset-name suffix of a method's evaluation on the held-out plans."""


def has_heldout(profile: Profile) -> bool:
    """The profile names held-out plans, so the held-out evaluation stage exists."""
    return bool(profile.floorplans.heldout_ids or profile.floorplans.heldout_houseexpo_ids)


def _eval_asset(profile: Profile, spec: MethodSpec, heldout: bool = False) -> dg.AssetsDefinition:
    ins = method_inputs(spec)
    where = "held-out plans (no demonstration ran on them)" if heldout else "training plans"
    # Table III's fixed lambdas are part of the spec itself, not of evaluation.lam.
    extra = {"lam": spec.fixed_lam} if spec.fixed_lam is not None else None
    lam = spec.bind(profile.evaluation).lam  # for the description only

    @versioned_asset(
        profile,
        name=spec.asset_name + (HELDOUT_SUFFIX if heldout else ""),
        params=method_params(spec),
        prefix="eval5",
        group="heldout" if heldout else "evaluation",
        ins=ins,
        kinds={"parquet"},
        extra_version=extra,
        description=f"Paired closed-loop episodes of {spec.name} on the {where} ({spec.execution} execution, "
        f"chooser {spec.chooser}{', rule ' + spec.rule if spec.rule else ''}"
        f"{f', lambda {lam:g}' if lam is not None else ''}).",
    )
    def evaluation(
        context: dg.AssetExecutionContext, params: ParamsView, episode_engine: EpisodeEngine, **inputs
    ) -> dg.Output[MethodEvaluation]:
        plans: FloorPlanSet = inputs["floorplans"]
        models = Models(
            conditioned=getattr(inputs.get("diffusion_checkpoint"), "policy", None),
            mattdiff=getattr(inputs.get("mattdiff_checkpoint"), "policy", None),
            selector=inputs[spec.selector_asset].selector if spec.selector_asset else None,
        )
        # Read exactly what method_params declares: the sampler only for learned execution, the expert
        # planners only for rule execution, lambda and the oracle's look-ahead only where the spec reads them.
        learned = spec.execution == "learned"
        decider = make_decider(
            spec.bind(params.evaluation), models, params.models.diffusion if learned else None
        )
        with episode_engine.executor() as executor:
            result = evaluate_method(
                spec.name,
                decider,
                spec.execution,
                plans.heldout if heldout else plans.plans,
                RolloutSetting(params.world, params.horizons, None if learned else params.experts),
                params.evaluation,
                log=context.log.info,
                executor=executor,
                episodes=getattr(params.evaluation, spec.episodes_field),
            )
        ep = result.episodes
        meta = {
            "episodes": len(ep),
            "RMSE, mean over episodes (px)": float(ep["rmse"].mean()),
            "NLL, mean over episodes (nats)": float(ep["nll"].mean()),
            "entropy, mean over episodes (nats)": float(ep["entropy"].mean()),
            "inference time, mean per control step (ms)": float(result.steps["infer_ms"].mean()),
            "lockstep batch (episodes per decision call)": int(ep["lockstep_batch"].max()),
            "selected expert (% of decisions)": dg.MetadataValue.md(selection_markdown(ep)),
        }
        if spec.selector_asset:
            # Ours: share of decisions where the rule chose another expert than argmax of the mean.
            meta["rule changed the greedy choice (% of decisions)"] = 100 * float(
                ep["rule_changed_share"].mean()
            )
        return output(result, meta)

    return evaluation


def build(profile: Profile) -> list[dg.AssetsDefinition | dg.AssetChecksDefinition]:
    """Every method of the registry for `profile`, each with its completeness check, and every Table I
    method again on the held-out plans when the profile names any."""
    p = profile.evaluation
    assets = []
    for spec in all_methods(p):
        assets += [
            _eval_asset(profile, spec),
            checks.evaluation_complete(spec.asset_name, getattr(p, spec.episodes_field), p.steps),
        ]
    if has_heldout(profile):
        assets += [_eval_asset(profile, spec, heldout=True) for spec in table_i_heldout()]
    return assets
