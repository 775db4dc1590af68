"""Online VBLL under rule execution (ours, issue 23): `online_vbll`, the learning state (the heads of every
deployment round and what each round observed, one asset), and `online_vbll_curve`, every round's heads
evaluated on the paired seeds; `online_vbll_cf` and `online_vbll_cf_curve` the same from VBLL-CF's heads
(`OnlineStart`).

The learning state reads `selectors.online` (its own deployment rule and weight), never `evaluation.lam`: a
lambda edit re-runs the evaluations of the learned heads (`eval_online_vbll_rule`, its held-out twin and the
curve), not the deployment. The row itself is the registry's `online_vbll_rule` spec, whose selector asset is
`online_vbll` (its `selector` is the last round's heads).
"""

from dataclasses import dataclass

import dagster as dg

from components.evaluation.deciders import Models, make_decider
from components.evaluation.online import OnlineRun, feedback_window, run_online
from components.evaluation.registry import (
    MethodSpec,
    by_key,
    online_vbll_cf_rule,
    online_vbll_rule,
    table_i,
    vbll_cf_rule,
)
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


@dataclass(frozen=True)
class OnlineStart:
    """One online VBLL run: which offline heads it starts from, and the row that evaluates its last round."""

    asset: str
    """The learning state's asset (the row's `selector_asset`); its curve is `<asset>_curve`."""
    heads: str
    """The offline heads it starts from (round 0)."""
    spec: MethodSpec
    """The Table I row of its last round's heads."""
    offline_row: str
    """The Table I row of its round-0 heads."""
    reads: tuple[str, ...]
    """What its feedback window depends on, beside `ONLINE_PARAMS`."""
    prefix: str
    """Code-version prefix of the learning state."""
    description: str
    """The learning state's description in the UI."""

    @property
    def curve(self) -> str:
        """The learning curve's asset."""
        return f"{self.asset}_curve"

    def window(self, params: ParamsView) -> int | None:
        """The steps a decision's reward averages (`run_online`): the window the heads were fitted on."""
        if self.spec.labels == "demonstration":
            return None  # reads no counterfactual params: online VBLL's code version does not hash them
        s = params.selectors
        return feedback_window(self.spec.labels, s.counterfactual_label, params.data.counterfactual_horizon)


ONLINE_STARTS = (
    OnlineStart(
        "online_vbll",
        "vbll_heads",
        online_vbll_rule(),
        by_key(table_i())["vbll_rule"].name,
        (),
        "onl1",
        "Online VBLL (ours): the offline VBLL heads deployed under rule execution for "
        "`selectors.online.rounds` rounds on seeds of their own, each head's posterior updated in closed "
        "form from the eq. (8) rewards of its own decisions; the heads after every round and every "
        "observation.",
    ),
    OnlineStart(
        "online_vbll_cf",
        "vbll_cf_heads",
        online_vbll_cf_rule(),
        vbll_cf_rule().name,
        ("selectors.counterfactual_label", "data.counterfactual_horizon"),
        "onlcf2",
        "Online VBLL-CF (ours): the VBLL-CF heads (counterfactual labels) deployed as online VBLL is, each "
        "learning decision's feedback eq. (8) over the window the heads were fitted on (with long labels it "
        "holds its expert for the H = `data.counterfactual_horizon` steps a label covers, so the feedback is "
        "a draw of that label); the heads after every round and every observation.",
    ),
)
"""The online runs: from VBLL's heads (the paper's labels) and from VBLL-CF's (counterfactual labels)."""


def _online_vbll(profile: Profile, start: OnlineStart) -> dg.AssetsDefinition:
    @versioned_asset(
        profile,
        name=start.asset,
        params=ONLINE_PARAMS + start.reads,
        prefix=start.prefix,
        group="selectors",
        ins={
            "floorplans": dg.AssetIn(),
            "diffusion_checkpoint": dg.AssetIn(),
            "heads": dg.AssetIn(start.heads),
        },
        kinds={"pytorch", "parquet"},
        priority=SELECTOR_PRIORITY,
        description=start.description,
    )
    def online_vbll(
        context: dg.AssetExecutionContext,
        params: ParamsView,
        episode_engine: EpisodeEngine,
        floorplans: FloorPlanSet,
        diffusion_checkpoint: PolicyCheckpoint,
        heads: FittedSelector,
    ) -> dg.Output[OnlineRun]:
        o, e = params.selectors.online, params.evaluation
        window = start.window(params)
        with episode_engine.executor() as executor:
            run = run_online(
                heads.selector,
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
                window=window,
                executor=executor,
                log=context.log.info,
            )
        dep = run.deployments.groupby("round")["nll"].mean()
        meta = {
            "rounds": run.rounds,
            "deployment decisions observed": len(run.observations),
            "feedback window (steps)": window or params.horizons.T_act,
            **{f"deployment NLL, round {r} (nats)": float(v) for r, v in dep.items()},
        }
        return output(run, meta)

    return online_vbll


def _online_curve(profile: Profile, start: OnlineStart) -> dg.AssetsDefinition:
    spec = start.spec
    rec = record(start.curve)
    ins = {"floorplans": dg.AssetIn(), "diffusion_checkpoint": dg.AssetIn(), "run": dg.AssetIn(start.asset)}
    # the settings line names the deployment and the feedback window
    reads = ("selectors.online.rounds", "selectors.online.rule", "selectors.online.weight", *start.reads)

    @record_asset(profile, rec, reads=reads, ins=ins)
    def online_vbll_curve(
        context: dg.AssetExecutionContext,
        params: ParamsView,
        episode_engine: EpisodeEngine,
        floorplans: FloorPlanSet,
        diffusion_checkpoint: PolicyCheckpoint,
        run: OnlineRun,
    ) -> dg.Output[RenderedTable]:
        e, o = params.evaluation, params.selectors.online
        setting = RolloutSetting(params.world, params.horizons, params.experts)
        evaluations = []
        with episode_engine.executor() as executor:
            for r, heads in enumerate(run.heads):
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
        curve = online_curve(run, evaluations, e.bootstrap_samples, e.bootstrap_seed)
        window = start.window(params) or params.horizons.T_act
        held = " (each learning decision holds its expert for them)" if window > params.horizons.T_act else ""
        settings = (
            f"Settings: {o.rounds} round(s) of {run.deployments.groupby('round').size().iloc[0]} "
            f"deployment episodes, deployment rule {o.rule}"
            f"{f' (weight {o.weight:g})' if o.rule != 'ts' else ''}, feedback eq. (8) over {window} steps"
            f"{held}; "
            f"evaluation with LCB, lambda {e.lam:g}, on the first {o.curve_episodes} paired episodes of "
            f"{e.steps} steps on the training plans."
        )
        table = render_online_curve(curve, settings, start.curve, start.offline_row)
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
    """Each online run's learning state and its curve."""
    return [
        a for start in ONLINE_STARTS for a in (_online_vbll(profile, start), _online_curve(profile, start))
    ]
