"""The `expert_demonstrations` asset: every expert's recorded episodes on the training plans."""

import dagster as dg

from components.data.collect import collect_demonstrations, summarize
from components.data.dataset import Demonstrations
from components.data.plots import (
    demonstrations_caption,
    demonstrations_png,
    reward_histogram_caption,
    reward_histogram_png,
)
from components.reports.markdown import markdown_image
from components.world.plan_set import FloorPlanSet
from params import Profile
from pipeline.assets.common import output, versioned_asset
from pipeline.resources import EpisodeEngine
from pipeline.versioning import ParamsView

PARAMS = ("world", "horizons", "experts", "data")


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """Assets of this stage for `profile`."""

    @versioned_asset(
        profile,
        name="expert_demonstrations",
        params=PARAMS,
        prefix="demo4",
        group="data",
        ins={"floorplans": dg.AssetIn()},
        kinds={"parquet"},
    )
    def expert_demonstrations(
        context: dg.AssetExecutionContext,
        params: ParamsView,
        episode_engine: EpisodeEngine,
        floorplans: FloorPlanSet,
    ) -> dg.Output[Demonstrations]:
        """pi1-pi3 demonstrations on training plans: per-step states, actions, beliefs, frames, reward."""
        with episode_engine.executor() as executor:
            demos = collect_demonstrations(
                floorplans.plans,
                params.world,
                params.horizons,
                params.experts,
                params.data,
                log=context.log.info,
                executor=executor,
            )
        summary = summarize(demos)
        return output(
            demos,
            {
                "steps": len(demos),
                "samples": int(summary["samples"].sum()),
                "samples_per_expert": dg.MetadataValue.md(summary.to_markdown(index=False, floatfmt=".3f")),
                "trajectories": dg.MetadataValue.md(
                    markdown_image(
                        demonstrations_png(demos, floorplans),
                        "Demonstration trajectories of the three experts",
                        demonstrations_caption(demos),
                    )
                ),
                "reward_distribution": dg.MetadataValue.md(
                    markdown_image(
                        reward_histogram_png(demos),
                        "Reward labels per expert (eq. 8)",
                        reward_histogram_caption(),
                    )
                ),
            },
        )

    return [expert_demonstrations]
