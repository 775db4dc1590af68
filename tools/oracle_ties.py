"""Oracle-rule with its ties sent to another expert (issue 23, ours): how much of its gain is its tie rule?

    python tools/oracle_ties.py --profile docs/experiments/paper_fp32.yaml --store /work/store_fp32 \
        --ties highest --episodes 10 --out /work/store_ties/eval_oracle_rule [--heldout]

At about half of Oracle-rule's decisions every expert's H-step reward is equal (`oracle_state_diagnostics`:
no expert detects a target within the look-ahead), and the row's rule sends such a tie to the lowest k,
explore. This runs the same episodes as the profile's `eval_oracle_rule` (or `_heldout`: the same seeds,
plans, look-ahead and evaluation code, its first `--episodes` paired episodes) with ties sent to the highest
k (track) instead, and saves the evaluation as that asset would, into `--out`, so that
`tools/compare_evaluations.py` pairs it with the row's own run or with Track-rule. The floor plans are read
from the profile's store (`--store`, the `floorplans` asset). Prints `name: value unit` lines.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from components.artifacts import load_artifact, save_artifact
from components.evaluation.oracle import OracleDecider
from components.evaluation.rollout import RolloutSetting, evaluate_method
from components.reports.machine import cpu_model
from components.world.plan_set import FloorPlanSet
from params import load_profile, profile_path


def run(
    profile_arg: str, store: Path, ties: str, episodes: int, heldout: bool, out: Path
) -> dict[str, float]:
    """Evaluate the tie-sent oracle on the profile's paired episodes and save it to `out`; its mean NLL,
    episodes and CPU seconds."""
    profile = load_profile(Path(profile_arg) if Path(profile_arg).suffix else profile_path(profile_arg))
    e = profile.evaluation
    if not 1 <= episodes <= e.oracle_episodes:
        raise ValueError(
            f"--episodes must be in 1..evaluation.oracle_episodes ({e.oracle_episodes}), got {episodes}"
        )
    plans: FloorPlanSet = load_artifact(store / "floorplans", expected_kind=FloorPlanSet.KIND)
    chosen = plans.heldout if heldout else plans.plans
    if not chosen:
        raise ValueError(f"{store / 'floorplans'} has no {'held-out' if heldout else 'training'} plans")
    name = f"Oracle-rule, ties to the {ties} k (ours)"
    cpu = time.process_time()
    result = evaluate_method(
        name,
        OracleDecider(e.oracle_horizon, ties=ties),
        "rule",
        chosen,
        RolloutSetting(profile.world, profile.horizons, profile.experts),
        e,
        episodes=episodes,
    )
    cpu = time.process_time() - cpu
    save_artifact(result, out, {"cpu_s": round(cpu, 1)})
    return {
        "nll": float(result.episodes["nll"].mean()),
        "episodes": float(len(result.episodes)),
        "cpu_s": cpu,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", required=True, help="profile name or YAML path")
    parser.add_argument("--store", type=Path, required=True, help="the profile's assets store (floorplans)")
    parser.add_argument("--ties", choices=("lowest", "highest"), default="highest")
    parser.add_argument("--episodes", type=int, required=True, help="first paired episodes to run")
    parser.add_argument("--heldout", action="store_true", help="the held-out plans (default: training plans)")
    parser.add_argument("--out", type=Path, required=True, help="folder to save the evaluation in")
    args = parser.parse_args(argv)
    r = run(args.profile, args.store, args.ties, args.episodes, args.heldout, args.out)
    print(f"oracle_ties_{args.ties}_nll: {r['nll']:.3f} nats over {int(r['episodes'])} episodes")
    print(f"oracle_ties_{args.ties}_cpu: {r['cpu_s'] / 60:.1f} CPU min ({cpu_model()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
