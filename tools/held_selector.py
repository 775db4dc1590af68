"""A selecting rule row with every choice held for several decisions (issue 23, ours).

    python tools/held_selector.py --profile docs/experiments/paper_fp32.yaml --store /work/store_fp32 \
        --row vbll_cf_rule --hold 5 --episodes 50 --out /work/store_hold/eval_vbll_cf_rule [--heldout]

A rule row re-chooses its expert every T_act steps; its heads were fitted on labels that score one expert
driving for H steps (`data.counterfactual_horizon`). This runs the profile's row `--row` (a method key of
the registry, e.g. vbll_cf_rule, vbll_rule) on its own paired episodes (the first `--episodes`, the same
seeds, plans and evaluation code as its `eval_<row>` asset) with each choice held for `--hold` decisions
(`HeldDecider`; hold = H / T_act executes what the labels scored), from the store's selector heads and
checkpoint, and saves the evaluation as the asset would, into `--out`, for `tools/compare_evaluations.py` and
`tools/gain_table.py`. `--lam X` runs the row at LCB weight X instead of the profile's `evaluation.lam`
(with `--hold 1`: the row itself at another lambda, rule execution's counterpart of Table III), and
`--sticky` with its LCB leaving the current expert only when the newcomer's lower bound beats the current
one's upper bound (`StickyLCBDecider`), `--epistemic` with the heads' std of their means alone, without the
noise term of eq. (15) (`VBLLHeads.epistemic`). Prints `name: value unit` lines.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

# run as a script, the project root is not on the path; the shared tools module is imported from it
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from components.artifacts import load_artifact  # noqa: E402
from components.evaluation.deciders import HeldDecider, Models, StickyLCBDecider, make_decider  # noqa: E402
from components.evaluation.registry import MethodSpec, all_methods, by_key  # noqa: E402
from components.evaluation.rollout import MethodEvaluation  # noqa: E402
from components.models.checkpoint import PolicyCheckpoint  # noqa: E402
from components.reports.machine import cpu_model  # noqa: E402
from components.selectors.artifact import FittedSelector  # noqa: E402
from components.selectors.vbll import VBLLHeads  # noqa: E402
from params import Profile, load_profile, profile_file  # noqa: E402
from tools.rule_run import evaluate_rule, run_and_save, store_plans  # noqa: E402


def held_row(
    profile_arg: str, row: str, episodes: int, lam: float | None = None
) -> tuple[Profile, MethodSpec]:
    """The profile (with `evaluation.lam` = `lam` when given, validated as a profile file's would be) and its
    bound selecting rule row `row`, with `episodes` checked against its count.

    Raises:
        ValueError: a key that is no method of the registry, a row that is not a selecting rule row, an
            episode count outside the row's, or a `lam` the profile refuses.
    """
    profile = load_profile(profile_file(profile_arg))
    if lam is not None:
        evaluation = type(profile.evaluation).model_validate({**profile.evaluation.model_dump(), "lam": lam})
        profile = profile.model_copy(update={"evaluation": evaluation})
    e = profile.evaluation
    specs = by_key(all_methods(e))
    if row not in specs:
        raise ValueError(f"--row {row!r} is no method key of the profile's registry")
    spec = specs[row].bind(e)
    if spec.execution != "rule" or spec.selector_asset is None:
        raise ValueError(f"--row {row!r} is not a selecting rule row (rule execution with selector heads)")
    available = getattr(e, spec.episodes_field)
    if not 1 <= episodes <= available:
        raise ValueError(
            f"--episodes must be in 1..evaluation.{spec.episodes_field} ({available}), got {episodes}"
        )
    return profile, spec


def evaluate_held(
    profile: Profile,
    spec: MethodSpec,
    models: Models,
    plans: tuple,
    hold: int,
    episodes: int,
    sticky: bool = False,
    epistemic: bool = False,
) -> MethodEvaluation:
    """The row's first `episodes` paired episodes on `plans` with each choice held `hold` decisions (with
    `sticky`, its LCB switching only when the intervals part: `StickyLCBDecider`; with `epistemic`, on the
    std of the heads' means: `VBLLHeads.epistemic`); the evaluation's name says the hold, the rule, the std
    and its lambda.

    Raises:
        ValueError: `sticky` for a row whose rule is not LCB or whose heads learn online; `epistemic` for
            heads that are not VBLL's.
    """
    if epistemic:
        if not isinstance(models.selector, VBLLHeads):
            raise ValueError(f"--epistemic needs VBLL heads, {spec.selector_asset} holds another selector")
        models = dataclasses.replace(models, selector=models.selector.epistemic())
    if sticky and (spec.rule != "lcb" or spec.learning != "offline"):
        raise ValueError(f"--sticky needs an offline LCB row, not {spec.name}")
    inner = (
        StickyLCBDecider(models.selector, models.conditioned, spec.lam)
        if sticky
        else make_decider(spec, models, None)
    )
    rule = (", sticky LCB" if sticky else "") + (", epistemic std" if epistemic else "")
    name = f"{spec.name}, each choice held {hold} decisions{rule}, lambda {spec.lam:g}"
    return evaluate_rule(name, HeldDecider(inner, hold), plans, profile, episodes)


def run(
    profile_arg: str,
    store: Path,
    row: str,
    hold: int,
    episodes: int,
    heldout: bool,
    out: Path,
    lam: float | None = None,
    sticky: bool = False,
    epistemic: bool = False,
) -> dict[str, float]:
    """Evaluate the held row (at LCB weight `lam`, default the profile's; with `epistemic`, its rule on the
    std of the heads' means) from the store's heads and checkpoint and save it to `out`; its mean NLL,
    episodes and CPU seconds."""
    profile, spec = held_row(profile_arg, row, episodes, lam)
    chosen = store_plans(store, heldout)
    heads: FittedSelector = load_artifact(store / spec.selector_asset, expected_kind=FittedSelector.KIND)
    ckpt: PolicyCheckpoint = load_artifact(
        store / "diffusion_checkpoint", expected_kind=PolicyCheckpoint.KIND
    )
    models = Models(conditioned=ckpt.policy, selector=heads.selector)
    return run_and_save(
        lambda: evaluate_held(profile, spec, models, chosen, hold, episodes, sticky, epistemic), out
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", required=True, help="profile name or YAML path")
    parser.add_argument("--store", type=Path, required=True, help="the profile's assets store")
    parser.add_argument("--row", required=True, help="a selecting rule row's method key, e.g. vbll_cf_rule")
    parser.add_argument("--hold", type=int, required=True, help="decisions each choice holds")
    parser.add_argument("--episodes", type=int, required=True, help="first paired episodes to run")
    parser.add_argument("--heldout", action="store_true", help="the held-out plans (default: training plans)")
    parser.add_argument("--out", type=Path, required=True, help="folder to save the evaluation in")
    parser.add_argument(
        "--lam", type=float, default=None, help="the rule's lambda (default: the profile's evaluation.lam)"
    )
    parser.add_argument(
        "--sticky", action="store_true", help="switch only when the intervals part (StickyLCBDecider)"
    )
    parser.add_argument(
        "--epistemic", action="store_true", help="the rule on the std of the heads' means (VBLL heads only)"
    )
    args = parser.parse_args(argv)
    r = run(
        args.profile,
        args.store,
        args.row,
        args.hold,
        args.episodes,
        args.heldout,
        args.out,
        args.lam,
        args.sticky,
        args.epistemic,
    )
    print(f"{args.row}_hold_{args.hold}_nll: {r['nll']:.3f} nats over {int(r['episodes'])} episodes")
    print(f"{args.row}_hold_{args.hold}_cpu: {r['cpu_s'] / 60:.1f} CPU min ({cpu_model()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
