"""One asset per trained expert selector, all fitted on the same frozen features."""

import time

import dagster as dg

from components.evaluation.registry import SELECTOR_ASSETS
from components.models.checkpoint import FrozenFeatures
from components.selectors.artifact import FittedSelector
from components.selectors.registry import fit_selector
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
        params=(SECTION[name], STANDARDIZATION[name], "selectors.seed"),
        prefix="sel3",
        group="selectors",
        ins={"demonstration_features": dg.AssetIn()},
        kinds={"pytorch"},
        description=DESCRIPTION[name],
    )
    def fitted(
        context: dg.AssetExecutionContext, demonstration_features: FrozenFeatures
    ) -> dg.Output[FittedSelector]:
        start = time.perf_counter()
        f = demonstration_features
        selector = fit_selector(name, f.phi, f.reward, f.expert, profile.selectors)
        mean, std = selector.scores(f.phi)
        meta = {"samples": len(f.phi), "wall_s": round(time.perf_counter() - start, 2)}
        if name != "moe":
            own = mean[range(len(f.phi)), f.expert]
            meta["train_rmse_own_expert"] = float(((own - f.reward) ** 2).mean() ** 0.5)
        if std is not None:
            meta["mean_predictive_std"] = float(std.mean())
        context.log.info(f"{asset}: {meta}")
        return output(FittedSelector(selector), meta)

    return fitted


def build(profile: Profile) -> list[dg.AssetsDefinition]:
    """Assets of this stage for `profile`."""
    return [_selector_asset(profile, name, asset) for name, asset in SELECTOR_ASSETS.items()]
