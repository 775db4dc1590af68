"""What the tools that run a rule-execution row outside the pipeline share (issue 23, ours): the plans from a
store, and one evaluation run, timed and saved as its asset would be."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from components.artifacts import load_artifact, save_artifact
from components.evaluation.rollout import MethodEvaluation, RolloutSetting, evaluate_method
from components.world.plan_set import FloorPlanSet
from params import Profile


def store_plans(store: Path, heldout: bool) -> tuple:
    """The store's training plans, or its held-out ones.

    Raises:
        ValueError: the store's `floorplans` asset has none of the plans asked for (named).
    """
    plans: FloorPlanSet = load_artifact(store / "floorplans", expected_kind=FloorPlanSet.KIND)
    chosen = plans.heldout if heldout else plans.plans
    if not chosen:
        raise ValueError(f"{store / 'floorplans'} has no {'held-out' if heldout else 'training'} plans")
    return chosen


def evaluate_rule(name: str, decider, plans: tuple, profile: Profile, episodes: int) -> MethodEvaluation:
    """`decider` under rule execution on the profile's first `episodes` paired episodes on `plans` (the
    seeds, look-ahead and evaluation code of the profile's `eval_<row>` assets)."""
    return evaluate_method(
        name,
        decider,
        "rule",
        plans,
        RolloutSetting(profile.world, profile.horizons, profile.experts),
        profile.evaluation,
        episodes=episodes,
    )


def run_and_save(evaluate: Callable[[], MethodEvaluation], out: Path) -> dict[str, float]:
    """Run `evaluate`, save its evaluation into `out` with its CPU seconds, and return its mean NLL, episodes
    and CPU seconds."""
    cpu = time.process_time()
    result = evaluate()
    cpu = time.process_time() - cpu
    save_artifact(result, out, {"cpu_s": round(cpu, 1)})
    return {
        "nll": float(result.episodes["nll"].mean()),
        "episodes": float(len(result.episodes)),
        "cpu_s": cpu,
    }
