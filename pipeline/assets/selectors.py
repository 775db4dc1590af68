"""One asset per trained expert selector, all fitted on the same frozen features (the selector table:
components/selectors/registry.py `SELECTORS`)."""

import time

import dagster as dg

from components.models.checkpoint import FrozenFeatures
from components.selectors.artifact import FittedSelector
from components.selectors.registry import SELECTORS, SelectorSpec, fit_selector
from params import Profile
from pipeline.assets.common import output, versioned_asset
from pipeline.versioning import ParamsView


def selector_params(spec: SelectorSpec) -> tuple[str, ...]:
    """Exactly the params one selector's fit reads."""
    return (f"selectors.{spec.section}", f"selectors.{spec.standardization}", "selectors.seed")


def _selector_asset(profile: Profile, spec: SelectorSpec) -> dg.AssetsDefinition:
    @versioned_asset(
        profile,
        name=spec.asset,
        params=selector_params(spec),
        prefix="sel3",
        group="selectors",
        ins={"demonstration_features": dg.AssetIn()},
        kinds={"pytorch"},
        description=spec.description,
    )
    def fitted(
        context: dg.AssetExecutionContext, params: ParamsView, demonstration_features: FrozenFeatures
    ) -> dg.Output[FittedSelector]:
        start = time.perf_counter()
        f = demonstration_features
        selector = fit_selector(spec.name, f.phi, f.reward, f.expert, params.selectors)
        mean, std = selector.scores(f.phi)
        meta = {"samples": len(f.phi), "wall_s": round(time.perf_counter() - start, 2)}
        if spec.name != "moe":
            own = mean[range(len(f.phi)), f.expert]
            meta["train_rmse_own_expert"] = float(((own - f.reward) ** 2).mean() ** 0.5)
        if std is not None:
            meta["mean_predictive_std"] = float(std.mean())
        context.log.info(f"{spec.asset}: {meta}")
        return output(FittedSelector(selector), meta)

    return fitted


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """Assets of this stage for `profile`."""
    return [_selector_asset(profile, spec) for spec in SELECTORS.values()]
