"""One asset per trained expert selector, all fitted on the same frozen features of the training episodes."""

import time

import dagster as dg

from components.data.dataset import Demonstrations
from components.evaluation.registry import CF_SELECTOR_ASSETS, SELECTOR_ASSETS
from components.models.checkpoint import FrozenFeatures
from components.selectors.artifact import FittedSelector
from components.selectors.registry import fit_selector
from components.selectors.training import counterfactual_params, counterfactual_training_set, training_mask
from params import Profile
from pipeline.assets.common import output, versioned_asset

SECTION = {
    "vbll": "selectors.vbll",
    "moe": "selectors.mlp",
    "mlp": "selectors.mlp",
    "mc_dropout": "selectors.mlp",
    "neuralcb": "selectors.mlp",
}
# The one standardization every reward head shares; the MoE gate has no reward head and reads only features.
STANDARDIZATION = {name: "selectors.standardization" for name in SECTION} | {
    "moe": "selectors.standardization.features"
}
DESCRIPTION = {
    "vbll": "Multi-head VBLL: one Bayesian last-layer head per expert, eq. (9)-(15).",
    "moe": "MoE softmax gate predicting the generating expert.",
    "mlp": "Deterministic multi-head MLP regression of each expert's reward.",
    "mc_dropout": "MLP regressor with dropout, scored by MC dropout passes.",
    "neuralcb": "NeuraLCB: neural reward model with a network-gradient (NTK) confidence width.",
}


def _selector_asset(profile: Profile, name: str, asset: str) -> dg.AssetsDefinition:
    @versioned_asset(
        profile,
        name=asset,
        params=(SECTION[name], STANDARDIZATION[name], "selectors.seed", "selectors.heldout_episodes"),
        prefix="sel4",
        group="selectors",
        ins={"demonstration_features": dg.AssetIn(), "expert_demonstrations": dg.AssetIn()},
        kinds={"pytorch"},
        description=DESCRIPTION[name],
    )
    def fitted(
        context: dg.AssetExecutionContext,
        demonstration_features: FrozenFeatures,
        expert_demonstrations: Demonstrations,
    ) -> dg.Output[FittedSelector]:
        start = time.perf_counter()
        f = demonstration_features
        train = training_mask(f, expert_demonstrations, profile.selectors.heldout_episodes)
        phi, reward, expert = f.phi[train], f.reward[train], f.expert[train]
        selector = fit_selector(name, phi, reward, expert, profile.selectors)
        mean, std = selector.scores(phi)
        meta = {"samples": len(phi), "heldout_samples": int((~train).sum())}
        meta["wall_s"] = round(time.perf_counter() - start, 2)
        if name != "moe":
            own = mean[range(len(phi)), expert]
            meta["train_rmse_own_expert"] = float(((own - reward) ** 2).mean() ** 0.5)
        if std is not None:
            meta["mean_predictive_std"] = float(std.mean())
        context.log.info(f"{asset}: {meta}")
        return output(FittedSelector(selector), meta)

    return fitted


def _cf_selector_asset(profile: Profile, name: str, asset: str) -> dg.AssetsDefinition:
    @versioned_asset(
        profile,
        name=asset,
        params=(
            SECTION[name],
            STANDARDIZATION[name],
            "selectors.seed",
            "selectors.heldout_episodes",
            "selectors.counterfactual_label",
            "selectors.counterfactual_standardization",
        ),
        prefix="selcf1",
        group="selectors",
        ins={"demonstration_features": dg.AssetIn(), "expert_demonstrations": dg.AssetIn()},
        kinds={"pytorch"},
        description=f"{DESCRIPTION[name]} Fitted on counterfactual labels: every head sees every labelled "
        "state (ours, not the paper's).",
    )
    def fitted(
        context: dg.AssetExecutionContext,
        demonstration_features: FrozenFeatures,
        expert_demonstrations: Demonstrations,
    ) -> dg.Output[FittedSelector]:
        start = time.perf_counter()
        p = profile.selectors
        long = p.counterfactual_label == "long"
        phi, r, k = counterfactual_training_set(
            demonstration_features, expert_demonstrations, p.heldout_episodes, long
        )
        selector = fit_selector(name, phi, r, k, counterfactual_params(p))
        mean, std = selector.scores(phi)
        meta = {
            "states": len(phi) // len(expert_demonstrations.meta["experts"]),
            "samples": len(phi),
            "train_rmse": float(((mean[range(len(phi)), k] - r) ** 2).mean() ** 0.5),
            "mean_predictive_std": float(std.mean()),
            "wall_s": round(time.perf_counter() - start, 2),
        }
        context.log.info(f"{asset}: {meta}")
        return output(FittedSelector(selector), meta)

    return fitted


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """Assets of this stage for `profile`."""
    return [_selector_asset(profile, name, asset) for name, asset in SELECTOR_ASSETS.items()] + [
        _cf_selector_asset(profile, name, asset) for name, asset in CF_SELECTOR_ASSETS.items()
    ]
