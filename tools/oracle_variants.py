"""Oracle-rule variants (issue 23, ours): how much of its gain is its tie rule, and how much foreknowledge?

    python tools/oracle_variants.py --profile docs/experiments/paper_fp32.yaml --store /work/store_fp32 \
        --episodes 10 --out /work/store_ties/eval_oracle_rule [--heldout] [--ties highest] [--futures M]

Oracle-rule branches every planner into the episode's own future (the target motion and noise that will
happen) and executes the best, sending ties to the lowest k (explore). This runs the same episodes as the
profile's `eval_oracle_rule` (or `_heldout`: the same seeds, plans, look-ahead and evaluation code, its first
`--episodes` paired episodes) with one or both rules changed:

- `--ties highest`: ties go to the highest k (track). At about half of the oracle's decisions every expert's
  H-step reward is equal (`oracle_state_diagnostics`), so this asks how much of its gain is exploring there.
- `--futures M` (M >= 1): every expert is scored by its mean reward over M futures drawn from other streams
  (`OracleDecider(futures=M)`): the best choice in expectation, without knowing the episode's draws. What
  the row gains beyond this is foreknowledge, which no selector can take.
- `--knows belief` (with `--futures M`): each future also starts from targets drawn from what the robot
  knows (`belief_targets`: its beliefs, the slots it has detected, the cells it has seen), not the true
  ones: a model-predictive selector a robot with a model of the targets could run (ours). What the
  `--futures M` oracle gains beyond it is knowing where the targets are.

It saves the evaluation as the asset would, into `--out`, so that `tools/compare_evaluations.py` pairs it with
the row's own run or with Track-rule. The floor plans are read from the profile's store (`--store`, the
`floorplans` asset). Prints `name: value unit` lines.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# run as a script, the project root is not on the path; the shared tools module is imported from it
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from components.evaluation.oracle import OracleDecider  # noqa: E402
from components.reports.machine import cpu_model  # noqa: E402
from params import load_profile, profile_file  # noqa: E402
from tools.rule_run import evaluate_rule, run_and_save, store_plans  # noqa: E402


def variant_name(ties: str, futures: int, knows: str = "state") -> str:
    """The saved evaluation's row name: Oracle-rule with what differs from the row."""
    parts = (
        ([f"ties to the {ties} k"] if ties != "lowest" else [])
        + ([f"mean over {futures} other futures"] if futures else [])
        + (["targets drawn from the robot's beliefs"] if knows == "belief" else [])
    )
    return "Oracle-rule" + (f", {', '.join(parts)}" if parts else "") + " (ours)"


def run(
    profile_arg: str,
    store: Path,
    ties: str,
    episodes: int,
    heldout: bool,
    out: Path,
    futures: int = 0,
    knows: str = "state",
) -> dict[str, float]:
    """Evaluate the oracle variant on the profile's paired episodes and save it to `out`; its mean NLL,
    episodes and CPU seconds."""
    profile = load_profile(profile_file(profile_arg))
    e = profile.evaluation
    if not 1 <= episodes <= e.oracle_episodes:
        raise ValueError(
            f"--episodes must be in 1..evaluation.oracle_episodes ({e.oracle_episodes}), got {episodes}"
        )
    decider = OracleDecider(e.oracle_horizon, ties=ties, futures=futures, knows=knows)  # refuses bad flags
    chosen = store_plans(store, heldout)
    name = variant_name(ties, futures, knows)
    return run_and_save(lambda: evaluate_rule(name, decider, chosen, profile, episodes), out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", required=True, help="profile name or YAML path")
    parser.add_argument("--store", type=Path, required=True, help="the profile's assets store (floorplans)")
    parser.add_argument("--ties", choices=("lowest", "highest"), default="lowest")
    parser.add_argument("--futures", type=int, default=0, help="0: the episode's own future; M: M others")
    parser.add_argument(
        "--knows", choices=("state", "belief"), default="state", help="belief: needs --futures"
    )
    parser.add_argument("--episodes", type=int, required=True, help="first paired episodes to run")
    parser.add_argument("--heldout", action="store_true", help="the held-out plans (default: training plans)")
    parser.add_argument("--out", type=Path, required=True, help="folder to save the evaluation in")
    args = parser.parse_args(argv)
    r = run(
        args.profile, args.store, args.ties, args.episodes, args.heldout, args.out, args.futures, args.knows
    )
    tag = f"oracle_ties_{args.ties}_futures_{args.futures}_knows_{args.knows}"
    print(f"{tag}_nll: {r['nll']:.3f} nats over {int(r['episodes'])} episodes")
    print(f"{tag}_cpu: {r['cpu_s'] / 60:.1f} CPU min ({cpu_model()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
