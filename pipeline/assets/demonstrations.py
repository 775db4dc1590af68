"""The `expert_demonstrations` asset: every expert's recorded episodes on the training plans."""

import time

import dagster as dg

from components.data.collect import collect_demonstrations, summarize
from components.data.dataset import Demonstrations
from components.data.plots import demonstrations_png, reward_histogram_png
from components.world.plan_set import FloorPlanSet
from components.world.render import plan_markdown_image
from params import Profile
from pipeline.assets.common import versioned_asset

PARAMS = ("world", "horizons", "experts", "data")


def build(profile: Profile, workers: int = 1) -> list[dg.AssetsDefinition]:
    """Assets of this stage for `profile`."""

    @versioned_asset(
        profile,
        name="expert_demonstrations",
        params=PARAMS,
        prefix="demo2",
        group="data",
        ins={"floorplans": dg.AssetIn()},
        kinds={"parquet"},
    )
    def expert_demonstrations(
        context: dg.AssetExecutionContext, floorplans: FloorPlanSet
    ) -> dg.Output[Demonstrations]:
        """pi1-pi3 demonstrations on training plans: per-step states, actions, beliefs, frames, reward."""
        start = time.perf_counter()
        demos = collect_demonstrations(
            floorplans.plans,
            profile.world,
            profile.horizons,
            profile.experts,
            profile.data,
            workers=workers,
            log=context.log.info,
        )
        summary = summarize(demos)
        return dg.Output(
            demos,
            metadata={
                "steps": len(demos),
                "samples": int(summary["samples"].sum()),
                "samples_per_expert": dg.MetadataValue.md(summary.to_markdown(index=False, floatfmt=".3f")),
                "trajectories": dg.MetadataValue.md(
                    plan_markdown_image(demonstrations_png(demos, floorplans))
                ),
                "reward_distribution": dg.MetadataValue.md(plan_markdown_image(reward_histogram_png(demos))),
                "wall_s": round(time.perf_counter() - start, 1),
            },
        )

    return [expert_demonstrations]
