"""The `selector_diagnostics` asset: every selector against counterfactual labels (ours, not the paper's)."""

import dagster as dg

from components.data.dataset import Demonstrations
from components.evaluation.diagnostics import ProbeEpisodes, cases_from_specs, selector_diagnostics
from components.evaluation.registry import selector_methods
from components.evaluation.rollout import RolloutSetting, paired_seeds
from components.models.checkpoint import FrozenFeatures, PolicyCheckpoint
from components.reports.artifact import SelectorDiagnostics
from components.reports.markdown import markdown_image
from components.reports.records import record
from components.reports.report import selector_report
from components.world.plan_set import FloorPlanSet
from params import Profile
from pipeline import checks
from pipeline.assets.common import output, record_asset
from pipeline.assets.evaluations import spec_params
from pipeline.versioning import ParamsView


def build(profile: Profile) -> list[dg.AssetsDefinition | dg.AssetChecksDefinition]:
    """The selector diagnostics for `profile`, with their check."""
    specs = selector_methods()
    # Its record declares what the diagnostics read besides the values their selector methods read.
    reads = tuple(dict.fromkeys(path for s in specs for path in spec_params(s)))
    selector_assets = sorted({s.selector_asset for s in specs})
    ins = {
        "floorplans": dg.AssetIn(),
        "expert_demonstrations": dg.AssetIn(),
        "demonstration_features": dg.AssetIn(),
        "diffusion_checkpoint": dg.AssetIn(),
    } | {name: dg.AssetIn() for name in selector_assets}

    rec = record("selector_diagnostics")

    @record_asset(profile, rec, reads=reads, ins=ins)
    def diagnostics(
        params: ParamsView,
        floorplans: FloorPlanSet,
        expert_demonstrations: Demonstrations,
        demonstration_features: FrozenFeatures,
        diffusion_checkpoint: PolicyCheckpoint,
        **fitted,
    ) -> dg.Output[SelectorDiagnostics]:
        e = params.evaluation
        cases = cases_from_specs(
            [s.bind(e) for s in specs], {name: fitted[name].selector for name in selector_assets}
        )
        setting = RolloutSetting(params.world, params.horizons, params.experts)
        episodes = ProbeEpisodes(
            floorplans.plans, tuple(paired_seeds(e)), setting, e.steps, e.diagnostics_every
        )
        scores = selector_diagnostics(
            cases,
            demonstration_features,
            expert_demonstrations,
            params.selectors.heldout_episodes,
            diffusion_checkpoint.policy,
            episodes,
        )
        result = selector_report(scores)
        states = result.table.groupby("source")["states"].first().to_dict()
        picture = markdown_image(
            result.png,
            "Calibration of the selectors' central predictive intervals",
            "Observed coverage of the counterfactual rewards against the nominal level of the central "
            "interval, per set of states and reward window; the dashed diagonal is perfect calibration.",
        )
        return output(
            result,
            {
                rec.title: dg.MetadataValue.md(result.to_markdown()),
                f"{rec.short}: calibration": dg.MetadataValue.md(picture),
                **{f"states from {k} (count)": int(v) for k, v in states.items()},
            },
        )

    return [diagnostics, checks.diagnostics_complete([s.name for s in specs])]
