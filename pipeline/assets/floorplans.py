"""The `floorplans` asset: the profile's occupancy grids (procedural, HouseExpo JSON or PNG)."""

import dagster as dg

from components.reports.markdown import markdown_image
from components.world.plan_set import FloorPlanSet, load_plan_set
from components.world.render import plan_png
from params import Profile
from pipeline.assets.common import output, versioned_asset
from pipeline.versioning import ParamsView

PARAMS = ("floorplans",)


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """Assets of this stage for `profile`."""

    @versioned_asset(profile, name="floorplans", params=PARAMS, prefix="fp1", group="world", kinds={"numpy"})
    def floorplans(context: dg.AssetExecutionContext, params: ParamsView) -> dg.Output[FloorPlanSet]:
        """Boolean free-space grids of every plan the profile uses, with a picture of each."""
        p = params.floorplans
        plan_set = load_plan_set(p)
        plans = plan_set.plans + plan_set.heldout
        held = {pl.name for pl in plan_set.heldout}
        pictures = "\n\n".join(
            markdown_image(
                plan_png(pl, max_px=480),
                f"Floor plan {pl.name}",
                f"Floor plan {pl.name} ({pl.source}{', held out' if pl.name in held else ''}): "
                f"{pl.shape[1]} x {pl.shape[0]} px at {pl.px_per_m:g} px/m; free space white, walls black.",
            )
            for pl in plans
        )
        context.log.info(f"loaded {len(plans)} plan(s) from source {p.source!r}")
        return output(
            plan_set,
            {
                "n_train_plans": len(plan_set.plans),
                "n_heldout_plans": len(plan_set.heldout),
                "free_cells": {pl.name: int(pl.free.sum()) for pl in plans},
                "preview": dg.MetadataValue.md(pictures),
            },
        )

    return [floorplans]
