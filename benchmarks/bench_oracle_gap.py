"""Oracle-rule against every fixed rule row on the same paired episodes (issue 9: the oracle gap).

Runs Track-rule, Reacq-rule, Explore-rule and Oracle-rule for each look-ahead H on the first E paired
evaluation episodes of a profile (default: the paper profile, its map and seeds), each episode of each
method in a fresh process (`max_tasks_per_child=1`), so that no result depends on what ran before it.
Prints one `name: value unit` line per method (mean NLL, RMSE, entropy over the episodes), the paired
difference of every oracle row from the best fixed row, the smallest H whose oracle beats it (or that none
does), the wall time, and the machine; `--csv` also writes the per-episode rows.

Run (niced, from the repository root):

    PYTHONPATH=. nice python benchmarks/bench_oracle_gap.py --episodes 3 --steps 1000 --horizons 4 20 50 100
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness import machine_description, report  # noqa: E402

FIXED = {"Explore-rule": 0, "Reacq-rule": 1, "Track-rule": 2}


def _job(args: tuple[str, str, int | None, int, int]) -> dict:
    """One (method, episode) of the paired protocol; runs in its own process."""
    from components.evaluation.oracle import OracleDecider
    from components.evaluation.rollout import (
        Decision,
        EpisodeDecider,
        episode_plan,
        paired_seeds,
        run_episode,
    )
    from components.world.floorplan import load_floorplans
    from params import load_profile, profile_path

    profile, method, horizon, episode, steps = args

    class Fixed(EpisodeDecider):
        def __init__(self, k: int) -> None:
            self.k = k

        def decide(self, context):
            return Decision(self.k, None)

    prof = load_profile(profile_path(profile))
    plans = tuple(load_floorplans(prof.floorplans))
    seeds = paired_seeds(prof.evaluation.model_copy(update={"episodes": episode + 1}))[episode]
    decider = OracleDecider(horizon) if horizon is not None else Fixed(FIXED[method])
    t0 = time.perf_counter()
    summary, _ = run_episode(
        episode_plan(plans, episode), seeds, decider, "rule", prof.world, prof.horizons, prof.experts, steps
    )
    keep = ("episode", "rmse", "nll", "entropy", "selected_explore", "selected_reacquire", "selected_track")
    return {"method": method, "H": horizon, "wall_s": time.perf_counter() - t0} | {
        k: summary[k] for k in keep
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--horizons", type=int, nargs="+", default=[4, 20, 50, 100])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--csv", type=Path, default=None)
    args = parser.parse_args()
    start = time.perf_counter()
    jobs = [(args.profile, name, None, e, args.steps) for name in FIXED for e in range(args.episodes)]
    jobs += [
        (args.profile, f"Oracle-rule H={h}", h, e, args.steps)
        for h in args.horizons
        for e in range(args.episodes)
    ]
    with ProcessPoolExecutor(max_workers=args.workers, max_tasks_per_child=1) as pool:
        futures = {pool.submit(_job, job): i for i, job in enumerate(jobs)}
        rows = [None] * len(jobs)
        for future in as_completed(futures):
            rows[futures[future]] = r = future.result()
            print(
                f"done {r['method']} episode {r['episode']}: NLL {r['nll']:.3f}, {r['wall_s']:.0f} s",
                file=sys.stderr,
            )
    df = pd.DataFrame(rows)
    if args.csv is not None:
        df.to_csv(args.csv, index=False)
    print(f"settings: {args.profile}, {args.episodes} paired episodes x {args.steps} steps (rule execution)")
    means = df.groupby("method", sort=False)[["nll", "rmse", "entropy"]].mean()
    for method, r in means.iterrows():
        key = method.lower().replace(" ", "_").replace("=", "")
        report(f"{key}_nll", r["nll"], "nats")
        report(f"{key}_rmse", r["rmse"], "px")
        report(f"{key}_entropy", r["entropy"], "nats")
    nll = df.pivot(index="episode", columns="method", values="nll")
    best = min(FIXED, key=lambda m: nll[m].mean())
    print(f"best fixed row: {best}")
    winner = None
    for h in args.horizons:
        d = (nll[f"Oracle-rule H={h}"] - nll[best]).to_numpy()
        report(f"oracle_h{h}_minus_{best.lower()}_nll", float(d.mean()), "nats")
        report(f"oracle_h{h}_episodes_better", float((d < 0).sum()), f"of {len(d)}")
        if winner is None and d.mean() < 0:
            winner = h
    print(f"smallest H beating {best}: {winner if winner is not None else 'none'}")
    shares = df[df["H"].notna()].groupby("H")[["selected_explore", "selected_reacquire", "selected_track"]]
    print("oracle selection shares:\n" + shares.mean().to_string(float_format=lambda v: f"{v:.2f}"))
    report("wall_s", time.perf_counter() - start, "s")
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
