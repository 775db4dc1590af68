"""Diffusion checkpoints (expert-conditioned and MATT-Diff) and the frozen features the selectors read."""

import dagster as dg
import torch

from components.data.dataset import Demonstrations, PolicySamples, training_samples
from components.models.checkpoint import FrozenFeatures, PolicyCheckpoint
from components.models.train import extract_features, train_policy
from components.reports.curves import curve_png, loss_caption, loss_ends
from components.reports.markdown import markdown_image
from params import Profile
from pipeline import checks
from pipeline.assets.common import output, versioned_asset
from pipeline.versioning import ParamsView

# Sampler choice (sampler, ddim_steps) is read at evaluation time, so changing it never retrains.
CHECKPOINT_PARAMS = (
    "models.encoder",
    "models.policy",
    "models.diffusion.I_diff",
    "models.diffusion.schedule",
    "models.diffusion.clip_sample",
    "models.train",
    "selectors.heldout_episodes",
    "horizons",
    "world.robot",
)


def device() -> str:
    """CUDA when present, else CPU (numerics differ only by floating-point rounding)."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def _checkpoint_asset(profile: Profile, name: str, conditioned: bool, workers: int) -> dg.AssetsDefinition:
    what = (
        "expert-conditioned diffusion policy (eq. 4, one checkpoint for every k-conditioned method)"
        if conditioned
        else "unconditioned MATT-Diff baseline (same network without phi_E)"
    )

    @versioned_asset(
        profile,
        name=name,
        params=CHECKPOINT_PARAMS,
        prefix="ckpt2",
        group="models",
        ins={"expert_demonstrations": dg.AssetIn()},
        kinds={"pytorch"},
        description=f"EMA weights of the {what}, trained on eq. (6).",
    )
    def checkpoint(
        context: dg.AssetExecutionContext, params: ParamsView, expert_demonstrations: Demonstrations
    ) -> dg.Output[PolicyCheckpoint]:
        dev = device()
        samples = training_samples(
            expert_demonstrations,
            conditioned,
            params.models.train.counterfactual_repeats,
            params.selectors.heldout_episodes,
        )
        result = train_policy(
            samples,
            params.models,
            params.horizons,
            params.world.robot,
            conditioned=conditioned,
            device=dev,
            log=lambda step, loss: context.log.info(f"step {step}: loss {loss:.4f}"),
            loader_workers=workers,
        )
        ckpt = PolicyCheckpoint.from_training(result)
        losses = result.losses
        head, tail = loss_ends(losses)
        return output(
            ckpt,
            {
                "device": dev,
                "precision": result.config["train_precision"],
                "parameters (count)": sum(p.numel() for p in ckpt.policy.parameters()),
                "training steps": len(losses),
                "training samples (demonstration)": samples.n_demonstration,
                # ours: the other experts' branches at branched rows, repeats included (0 in the paper's)
                "training samples (counterfactual)": len(samples) - samples.n_demonstration,
                # Eq. (6) is a mean squared error of the predicted noise: dimensionless.
                "eq. (6) loss, mean of the first 5 % of steps": head,
                "eq. (6) loss, mean of the last 5 % of steps": tail,
                "training loss curve, eq. (6)": dg.MetadataValue.md(
                    markdown_image(
                        curve_png({name: losses}, "eq. (6) loss", f"{name} training"),
                        f"Training loss of {name}",
                        loss_caption(losses, "Eq. (6) denoising loss"),
                    )
                ),
            },
        )

    return checkpoint


def build(profile: Profile, workers: int = 0) -> list[dg.AssetsDefinition | dg.AssetChecksDefinition]:
    """Assets of this stage for `profile`, each checkpoint with its loss check; `workers` DataLoader
    processes feed training (0: none)."""

    @versioned_asset(
        profile,
        name="demonstration_features",
        params=(),
        prefix="feat3",
        group="models",
        ins={"diffusion_checkpoint": dg.AssetIn(), "expert_demonstrations": dg.AssetIn()},
        kinds={"numpy"},
    )
    def demonstration_features(
        params: ParamsView, diffusion_checkpoint: PolicyCheckpoint, expert_demonstrations: Demonstrations
    ) -> dg.Output[FrozenFeatures]:
        """phi_W(o) of every training sample from the frozen EMA encoder of the conditioned checkpoint."""
        samples = PolicySamples(expert_demonstrations)
        # On the training device (a GPU when present): the same features up to float rounding. 32 rows a
        # pass: on one CPU thread about 10 % cheaper per row than 128 (the activations stay in cache), and
        # the encoder is batch invariant (components/models/batch_invariant.py): the same features.
        phi = extract_features(diffusion_checkpoint.policy.to(device()), samples, batch_size=32)
        steps = expert_demonstrations.steps.iloc[samples.rows]
        feats = FrozenFeatures(
            phi,
            steps["reward"].to_numpy(),
            steps["expert"].to_numpy().astype("int64"),
            steps["episode"].to_numpy().astype("int64"),
            samples.rows.astype("int64"),
        )
        return output(
            feats,
            {
                "samples": len(phi),
                "d": int(phi.shape[1]),
                "feature_std_mean": float(phi.std(axis=0).mean()),
            },
        )

    return [
        _checkpoint_asset(profile, "diffusion_checkpoint", conditioned=True, workers=workers),
        checks.loss_fell("diffusion_checkpoint"),
        _checkpoint_asset(profile, "mattdiff_checkpoint", conditioned=False, workers=workers),
        checks.loss_fell("mattdiff_checkpoint"),
        demonstration_features,
    ]
