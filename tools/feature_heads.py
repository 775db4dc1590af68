"""VBLL-CF heads on tracking features, choosing among the expert planners (issue 23, ours).

    python tools/feature_heads.py --profile docs/experiments/paper_fp32.yaml --store /work/store_fp32 \
        --features tracking --episodes 50 --out /work/store_feat/tracking [--heldout]

The profile's row VBLL-CF-rule reads phi_W(o), the features of the diffusion policy's encoder. This fits the
same heads (VBLL, the profile's `selectors.vbll`, counterfactual labels and standardization, the same
labelled training states) on other features of the same states and runs them as that row would (LCB at the
profile's lambda, every T_act steps, its paired episodes, seeds and plans): `--features tracking` the eight
`TRACKING_FEATURE_NAMES` of components/selectors/state_features.py (whether a target is seen now, how long
since each belief's update, the nearest belief, the unseen share of the crop), `--features both` those
beside phi_W(o); `--epistemic` runs the rule on the std of the heads' means alone (`VBLLHeads.epistemic`).
The evaluation is saved as its asset would be, into `--out`, for
`tools/compare_evaluations.py` and `tools/gain_table.py`; its NLL and CPU minutes print as `name: value unit`
lines. `--training-states` prints instead how the fitted heads choose on their own
labelled training states (each head's predictive and epistemic std, each rule's choices and regret).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

# run as a script, the project root is not on the path; the shared tools module is imported from it
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from components.artifacts import load_artifact  # noqa: E402
from components.data.dataset import Demonstrations  # noqa: E402
from components.evaluation.deciders import RuleDecider, SelectorChooser, encode  # noqa: E402
from components.models.checkpoint import FrozenFeatures, PolicyCheckpoint  # noqa: E402
from components.models.policy import ExpertConditionedPolicy  # noqa: E402
from components.reports.machine import cpu_model  # noqa: E402
from components.selectors.registry import fit_selector  # noqa: E402
from components.selectors.state_features import (  # noqa: E402
    TRACKING_FEATURE_NAMES,
    demonstration_tracking_features,
    observation_tracking_features,
)
from components.selectors.training import (  # noqa: E402
    counterfactual_samples,
    counterfactual_standardization,
    counterfactual_training_rows,
)
from components.selectors.vbll import VBLLHeads  # noqa: E402
from components.world.observation import Observation  # noqa: E402
from params import Profile  # noqa: E402
from tools.held_selector import held_row  # noqa: E402
from tools.rule_run import evaluate_rule, run_and_save, store_plans  # noqa: E402

FEATURES = ("tracking", "both")
"""What the heads read: the tracking features alone, or beside phi_W(o)."""

ROW = "vbll_cf_rule"
"""The registry row whose heads, labels and rule these are."""


def training_features(
    profile: Profile, demos: Demonstrations, encoder: FrozenFeatures | None, rows: np.ndarray, features: str
) -> np.ndarray:
    """(len(rows), D) features of the labelled states `rows` the heads are fitted on (`encoder`: the
    demonstrations' phi_W(o), read for `features` 'both' only)."""
    tracking = demonstration_tracking_features(demos, rows, profile.world.sensor, profile.world.beliefs)
    if features == "tracking":
        return tracking
    return np.concatenate([encoder.phi[encoder.rows_at(rows)], tracking], axis=1)


def fit_heads(
    profile: Profile, demos: Demonstrations, encoder: FrozenFeatures | None, features: str
) -> VBLLHeads:
    """VBLL heads on `features` of every labelled training state, each state once per expert with that
    expert's long counterfactual label (as `vbll_cf_heads` is fitted on phi_W(o)).

    Raises:
        ValueError: `features` not in FEATURES, 'both' without the encoder's features, or demonstrations
            without counterfactual labels.
    """
    if features not in FEATURES:
        raise ValueError(f"--features must be one of {FEATURES}, got {features!r}")
    if features == "both" and encoder is None:
        raise ValueError(
            "--features both needs the demonstrations' encoder features (demonstration_features)"
        )
    p = profile.selectors
    rows = counterfactual_training_rows(demos, p.heldout_episodes)
    x = training_features(profile, demos, encoder, rows, features)
    phi, r, k = counterfactual_samples(
        x, demos.counterfactual_rewards(rows, p.counterfactual_label == "long")
    )
    return fit_selector("vbll", phi, r, k, p, standardization=counterfactual_standardization(p))


def featurizer(profile: Profile, policy: ExpertConditionedPolicy | None, features: str):
    """What the heads read at a deployment decision, from the batch's observations (`policy`'s encoder for
    `features` 'both')."""
    sensor, beliefs = profile.world.sensor, profile.world.beliefs

    def featurize(obs: Sequence[Observation]) -> torch.Tensor:
        tracking = torch.from_numpy(observation_tracking_features(obs, sensor, beliefs))
        if features == "tracking":
            return tracking
        return torch.cat([encode(policy, obs).cpu().float(), tracking], dim=1)

    return featurize


def training_choices(
    profile: Profile, demos: Demonstrations, encoder: FrozenFeatures | None, heads: VBLLHeads, features: str
) -> dict[str, float]:
    """How the heads choose on their own labelled training states: the states' labels where a target is seen
    and where none is (mean per expert, nats, and where each expert is the unique best); per head the mean
    predictive std and
    the mean std of its mean (nats), and at lambda 0 and the profile's lambda, on the predictive and on the
    epistemic std, each expert's share of the choices and the mean regret against the labels' best (nats)."""
    p = profile.selectors
    rows = counterfactual_training_rows(demos, p.heldout_episodes)
    x = training_features(profile, demos, encoder, rows, features)
    r = demos.counterfactual_rewards(rows, p.counterfactual_label == "long")
    mean, std = heads.scores(x)
    _, std_mean = heads.epistemic().scores(x)
    out: dict[str, float] = {"states": float(len(rows))}
    # the labels where a target is seen at the state and where none is (the first tracking feature; the
    # tracking features are x's last columns for either feature set)
    seen = x[:, -len(TRACKING_FEATURE_NAMES)] > 0
    top = np.sort(r, axis=1)
    unique_best = np.where(top[:, -1] > top[:, -2], np.argmax(r, axis=1), -1)
    for part, mask in (("seen_now", seen), ("none_seen", ~seen)):
        out[f"{part}_states"] = float(mask.sum())
        for j, name in enumerate(demos.meta["experts"]):
            out[f"{part}_{name}_mean_label"] = float(r[mask, j].mean()) if mask.any() else float("nan")
            out[f"{part}_{name}_unique_best"] = float((unique_best[mask] == j).sum())
    for j, name in enumerate(demos.meta["experts"]):
        out[f"{name}_predictive_std"] = float(std[:, j].mean())
        out[f"{name}_epistemic_std"] = float(std_mean[:, j].mean())
    for lam in sorted({0.0, float(profile.evaluation.lam)}):
        for label, s in (("predictive", std), ("epistemic", std_mean)):
            k = np.argmax(mean - lam * s, axis=1)
            key = f"lam_{lam:g}_{label}"
            out[f"{key}_regret"] = float((r.max(axis=1) - r[np.arange(len(r)), k]).mean())
            for j, name in enumerate(demos.meta["experts"]):
                out[f"{key}_{name}_share"] = float((k == j).mean())
    return out


def load_store(
    store: Path, features: str
) -> tuple[Demonstrations, FrozenFeatures | None, ExpertConditionedPolicy | None]:
    """The store's demonstrations, and for `features` 'both' its encoder features and conditioned policy
    (tracking features alone need no checkpoint)."""
    demos = load_artifact(store / "expert_demonstrations", expected_kind=Demonstrations.KIND)
    if features != "both":
        return demos, None, None
    encoder = load_artifact(store / "demonstration_features", expected_kind=FrozenFeatures.KIND)
    ckpt = load_artifact(store / "diffusion_checkpoint", expected_kind=PolicyCheckpoint.KIND)
    return demos, encoder, ckpt.policy


def run(
    profile_arg: str,
    store: Path,
    features: str,
    episodes: int,
    heldout: bool,
    out: Path,
    epistemic: bool = False,
) -> dict[str, float]:
    """Fit the heads on the store's demonstrations, evaluate them under rule execution (with `epistemic`, on
    the std of their means) and save the evaluation to `out`; its mean NLL, episodes and CPU seconds."""
    profile, spec = held_row(profile_arg, ROW, episodes)
    demos, encoder, policy = load_store(store, features)
    plans = store_plans(store, heldout)
    heads = fit_heads(profile, demos, encoder, features)
    if epistemic:
        heads = heads.epistemic()
    decider = RuleDecider(
        SelectorChooser(heads, spec.rule, spec.lam), policy, featurizer(profile, policy, features)
    )
    std = ", epistemic std" if epistemic else ""
    name = f"{spec.name}, heads on {features} features{std}, lambda {spec.lam:g}"
    return run_and_save(lambda: evaluate_rule(name, decider, plans, profile, episodes), out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", required=True, help="profile name or YAML path")
    parser.add_argument("--store", type=Path, required=True, help="the profile's assets store")
    parser.add_argument("--features", required=True, choices=FEATURES, help="what the heads read")
    parser.add_argument("--episodes", type=int, help="first paired episodes to run")
    parser.add_argument("--heldout", action="store_true", help="the held-out plans (default: training plans)")
    parser.add_argument(
        "--out", type=Path, help="folder to save the evaluation in (required unless --training-states)"
    )
    parser.add_argument("--epistemic", action="store_true", help="the rule on the std of the heads' means")
    parser.add_argument(
        "--training-states",
        action="store_true",
        help="print how the heads choose on their own labelled training states, and run nothing",
    )
    args = parser.parse_args(argv)
    if not args.training_states and (args.out is None or args.episodes is None):
        parser.error("--out and --episodes are required unless --training-states")
    if args.training_states:
        profile, _ = held_row(args.profile, ROW, 1)
        demos, encoder, _ = load_store(args.store, args.features)
        heads = fit_heads(profile, demos, encoder, args.features)
        for key, value in training_choices(profile, demos, encoder, heads, args.features).items():
            unit = "nats"
            if key.endswith(("states", "unique_best")):
                unit = "states"
            elif key.endswith("_share"):
                unit = "share"
            print(f"{args.features}_{key}: {value:.3f} {unit}")
        return 0
    r = run(args.profile, args.store, args.features, args.episodes, args.heldout, args.out, args.epistemic)
    print(f"{ROW}_{args.features}_nll: {r['nll']:.3f} nats over {int(r['episodes'])} episodes")
    print(f"{ROW}_{args.features}_cpu: {r['cpu_s'] / 60:.1f} CPU min ({cpu_model()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
