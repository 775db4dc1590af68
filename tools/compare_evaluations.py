"""Paired comparison of two stored method evaluations, e.g. one row of two experiment stores (ours).

    python tools/compare_evaluations.py /work/store_fp32/eval_oracle_rule /work/store_h60/eval_oracle_rule

Each argument is an evaluation asset's folder in an assets store (`eval_<method>` or its `_heldout` twin).
The two are paired on the episode seeds both ran (`components/reports/stats.py` `pair_episodes`, the
pipeline's one pairing rule), and the difference mean(A) - mean(B) of a metric (default NLL) gets the paired
bootstrap 95 % interval the claims use (`paired_bootstrap_ci`, `--samples` resamples from `--seed`). Prints
`name: value unit` lines. For what no asset compares: the same row under two profiles (two look-aheads of
Oracle-rule, two checkpoints), each in its own store.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from components.artifacts import load_artifact
from components.evaluation.rollout import MethodEvaluation
from components.reports.stats import episode_values, pair_episodes, paired_bootstrap_ci


def compare(a: Path, b: Path, metric: str = "nll", samples: int = 2000, seed: int = 0) -> dict[str, float]:
    """Mean of `metric` of each, their paired difference A - B with its 95 % interval, and the pair count.

    Raises:
        FileNotFoundError: a folder with no materialized version (named).
        ValueError: a folder that holds no method evaluation, a bad metric, or no shared seed (named).
    """
    runs = {}
    for label, folder in (("A", a), ("B", b)):
        if not (folder / "current").exists():
            raise FileNotFoundError(
                f"{folder}: no materialized evaluation (its 'current' version is missing)"
            )
        ev = load_artifact(folder, expected_kind=MethodEvaluation.KIND)
        runs[label] = ev.episodes
    values = pair_episodes(
        {k: episode_values(runs, k, str(p)) for k, p in zip(runs, (a, b), strict=True)}, metric
    )
    diff, lo, hi = paired_bootstrap_ci(
        values["A"].to_numpy(), values["B"].to_numpy(), samples, np.random.default_rng(seed)
    )
    return {
        "paired_episodes": float(len(values)),
        "mean_a": float(values["A"].mean()),
        "mean_b": float(values["B"].mean()),
        "diff": diff,
        "ci_lo": lo,
        "ci_hi": hi,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="evaluation asset folder A")
    parser.add_argument("b", type=Path, help="evaluation asset folder B")
    parser.add_argument("--metric", default="nll", help="per-episode column (default nll)")
    parser.add_argument("--samples", type=int, default=2000, help="bootstrap resamples (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    args = parser.parse_args(argv)
    try:
        r = compare(args.a, args.b, args.metric, args.samples, args.seed)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"paired_episodes: {int(r['paired_episodes'])} episodes")
    unit = " nats" if args.metric == "nll" else ""
    print(f"mean_a: {r['mean_a']:.3f}{unit}")
    print(f"mean_b: {r['mean_b']:.3f}{unit}")
    print(f"a_minus_b: {r['diff']:+.3f}{unit} [{r['ci_lo']:+.3f}, {r['ci_hi']:+.3f}] (paired bootstrap 95 %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
