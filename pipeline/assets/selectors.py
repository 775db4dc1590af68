"""One asset per trained expert selector, all fitted on the same frozen features of the training episodes
(the selector table: components/selectors/registry.py `SELECTORS`), and VBLL-CF's heads (ours)."""

import dagster as dg

from components.data.dataset import Demonstrations
from components.evaluation.registry import CF_SELECTOR_ASSETS
from components.models.checkpoint import FrozenFeatures
from components.selectors.artifact import FittedSelector
from components.selectors.registry import SELECTORS, SelectorSpec, fit_selector
from components.selectors.training import (
    counterfactual_standardization,
    counterfactual_training_set,
    training_mask,
)
from params import Profile
from pipeline.assets.common import SELECTOR_PRIORITY, output, versioned_asset
from pipeline.versioning import ParamsView


def selector_params(spec: SelectorSpec) -> tuple[str, ...]:
    """Exactly the params one selector's fit reads."""
    return (
        f"selectors.{spec.section}",
        f"selectors.{spec.standardization}",
        "selectors.seed",
        "selectors.heldout_episodes",
    )


def _selector_asset(profile: Profile, spec: SelectorSpec) -> dg.AssetsDefinition:
    @versioned_asset(
        profile,
        name=spec.asset,
        params=selector_params(spec),
        prefix="sel4",
        group="selectors",
        ins={"demonstration_features": dg.AssetIn(), "expert_demonstrations": dg.AssetIn()},
        kinds={"pytorch"},
        description=spec.description,
        priority=SELECTOR_PRIORITY,
    )
    def fitted(
        context: dg.AssetExecutionContext,
        params: ParamsView,
        demonstration_features: FrozenFeatures,
        expert_demonstrations: Demonstrations,
    ) -> dg.Output[FittedSelector]:
        f = demonstration_features
        train = training_mask(f, expert_demonstrations, params.selectors.heldout_episodes)
        phi, reward, expert = f.phi[train], f.reward[train], f.expert[train]
        selector = fit_selector(spec.name, phi, reward, expert, params.selectors)
        mean, std = selector.scores(phi)
        meta = {"samples": len(phi), "heldout_samples": int((~train).sum())}
        if spec.name != "moe":
            own = mean[range(len(phi)), expert]
            meta["train_rmse_own_expert"] = float(((own - reward) ** 2).mean() ** 0.5)
        if std is not None:
            meta["mean_predictive_std"] = float(std.mean())
        context.log.info(f"{spec.asset}: {meta}")
        return output(FittedSelector(selector), meta)

    return fitted


def _cf_selector_asset(profile: Profile, spec: SelectorSpec, asset: str) -> dg.AssetsDefinition:
    @versioned_asset(
        profile,
        name=asset,
        params=selector_params(spec)
        + ("selectors.counterfactual_label", "selectors.counterfactual_standardization"),
        prefix="selcf1",
        group="selectors",
        ins={"demonstration_features": dg.AssetIn(), "expert_demonstrations": dg.AssetIn()},
        kinds={"pytorch"},
        priority=SELECTOR_PRIORITY,
        description=f"{spec.description} Fitted on counterfactual labels: every head sees every labelled "
        "state (ours, not the paper's).",
    )
    def fitted(
        context: dg.AssetExecutionContext,
        params: ParamsView,
        demonstration_features: FrozenFeatures,
        expert_demonstrations: Demonstrations,
    ) -> dg.Output[FittedSelector]:
        p = params.selectors
        long = p.counterfactual_label == "long"
        phi, r, k = counterfactual_training_set(
            demonstration_features, expert_demonstrations, p.heldout_episodes, long
        )
        selector = fit_selector(spec.name, phi, r, k, p, standardization=counterfactual_standardization(p))
        mean, std = selector.scores(phi)
        meta = {
            "states": len(phi) // len(expert_demonstrations.meta["experts"]),
            "samples": len(phi),
            "train_rmse": float(((mean[range(len(phi)), k] - r) ** 2).mean() ** 0.5),
            "mean_predictive_std": float(std.mean()),
        }
        context.log.info(f"{asset}: {meta}")
        return output(FittedSelector(selector), meta)

    return fitted


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """Assets of this stage for `profile`."""
    return [_selector_asset(profile, spec) for spec in SELECTORS.values()] + [
        _cf_selector_asset(profile, SELECTORS[name], asset) for name, asset in CF_SELECTOR_ASSETS.items()
    ]
