"""Online VBLL under rule execution (ours, issue 23): `online_vbll`, the learning state (the heads of every
deployment round and what each round observed, one asset), and `online_vbll_curve`, every round's heads
evaluated on the paired seeds.

The learning state reads `selectors.online` (its own deployment rule and weight), never `evaluation.lam`: a
lambda edit re-runs the evaluations of the learned heads (`eval_online_vbll_rule`, its held-out twin and the
curve), not the deployment. The row itself is the registry's `online_vbll_rule` spec, whose selector asset is
`online_vbll` (its `selector` is the last round's heads).
"""

import dagster as dg

from components.evaluation.deciders import Models, make_decider
from components.evaluation.online import OnlineRun, run_online
from components.evaluation.registry import online_vbll_rule
from components.evaluation.rollout import RolloutSetting, evaluate_method
from components.models.checkpoint import PolicyCheckpoint
from components.reports.artifact import RenderedTable
from components.reports.online_report import online_curve, render_online_curve
from components.reports.records import record
from components.selectors.artifact import FittedSelector
from components.world.plan_set import FloorPlanSet
from params import Profile
from pipeline.assets.common import SELECTOR_PRIORITY, output, record_asset, versioned_asset
from pipeline.resources import EpisodeEngine
from pipeline.versioning import ParamsView

ONLINE_PARAMS = (
    "selectors.online.rounds",
    "selectors.online.episodes_per_round",
    "selectors.online.rule",
    "selectors.online.weight",
    "selectors.online.seed",
    "world",
    "horizons",
    "experts",
    "evaluation.steps",
    "evaluation.lockstep",  # how many deployment episodes share a decision call; the heads never depend on it
)


def _online_vbll(profile: Profile) -> dg.AssetsDefinition:
    @versioned_asset(
        profile,
        name="online_vbll",
        params=ONLINE_PARAMS,
        prefix="onl1",
        group="selectors",
        ins={"floorplans": dg.AssetIn(), "diffusion_checkpoint": dg.AssetIn(), "vbll_heads": dg.AssetIn()},
        kinds={"pytorch", "parquet"},
        priority=SELECTOR_PRIORITY,
        description="Online VBLL (ours): the offline VBLL heads deployed under rule execution for "
        "`selectors.online.rounds` rounds on seeds of their own, each head's posterior updated in closed "
        "form from the eq. (8) rewards of its own decisions; the heads after every round and every "
        "observation.",
    )
    def online_vbll(
        context: dg.AssetExecutionContext,
        params: ParamsView,
        episode_engine: EpisodeEngine,
        floorplans: FloorPlanSet,
        diffusion_checkpoint: PolicyCheckpoint,
        vbll_heads: FittedSelector,
    ) -> dg.Output[OnlineRun]:
        o, e = params.selectors.online, params.evaluation
        with episode_engine.executor() as executor:
            run = run_online(
                vbll_heads.selector,
                diffusion_checkpoint.policy,
                floorplans.plans,
                RolloutSetting(params.world, params.horizons, params.experts),
                rounds=o.rounds,
                episodes_per_round=o.episodes_per_round,
                rule=o.rule,
                weight=o.weight,
                seed=o.seed,
                steps=e.steps,
                lockstep=e.lockstep,
                executor=executor,
                log=context.log.info,
            )
        dep = run.deployments.groupby("round")["nll"].mean()
        meta = {
            "rounds": run.rounds,
            "deployment decisions observed": len(run.observations),
            **{f"deployment NLL, round {r} (nats)": float(v) for r, v in dep.items()},
        }
        return output(run, meta)

    return online_vbll


def _online_curve(profile: Profile) -> dg.AssetsDefinition:
    spec = online_vbll_rule()
    rec = record("online_vbll_curve")
    ins = {"floorplans": dg.AssetIn(), "diffusion_checkpoint": dg.AssetIn(), "online_vbll": dg.AssetIn()}
    reads = ("selectors.online.rounds", "selectors.online.rule", "selectors.online.weight")

    @record_asset(profile, rec, reads=reads, ins=ins)
    def online_vbll_curve(
        context: dg.AssetExecutionContext,
        params: ParamsView,
        episode_engine: EpisodeEngine,
        floorplans: FloorPlanSet,
        diffusion_checkpoint: PolicyCheckpoint,
        online_vbll: OnlineRun,
    ) -> dg.Output[RenderedTable]:
        e, o = params.evaluation, params.selectors.online
        setting = RolloutSetting(params.world, params.horizons, params.experts)
        evaluations = []
        with episode_engine.executor() as executor:
            for r, heads in enumerate(online_vbll.heads):
                decider = make_decider(
                    spec.bind(e), Models(conditioned=diffusion_checkpoint.policy, selector=heads), None
                )
                evaluations.append(
                    evaluate_method(
                        f"{spec.name}, round {r}",
                        decider,
                        "rule",
                        floorplans.plans,
                        setting,
                        e,
                        executor=executor,
                        episodes=o.curve_episodes,
                    )
                )
                context.log.info(f"round {r}: NLL {evaluations[-1].episodes['nll'].mean():.3f}")
        curve = online_curve(online_vbll, evaluations, e.bootstrap_samples, e.bootstrap_seed)
        settings = (
            f"Settings: {o.rounds} round(s) of {online_vbll.deployments.groupby('round').size().iloc[0]} "
            f"deployment episodes, deployment rule {o.rule}"
            f"{f' (weight {o.weight:g})' if o.rule != 'ts' else ''}; evaluation with LCB, lambda {e.lam:g}, "
            f"on the first {o.curve_episodes} paired episodes of {e.steps} steps on the training plans."
        )
        table = render_online_curve(curve, settings)
        last = curve.iloc[-1]
        meta = {
            "NLL after the last round - round 0 (nats)": float(last["diff"]),
            "95 % interval low": float(last["diff_lo"]),
            "95 % interval high": float(last["diff_hi"]),
            rec.title: dg.MetadataValue.md(table.markdown),
        }
        return output(table, meta)

    return online_vbll_curve


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """The online learning state and its curve."""
    return [_online_vbll(profile), _online_curve(profile)]
