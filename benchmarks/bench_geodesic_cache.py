"""Rule-based evaluation with and without the explorer's per-source geodesic distance cache.

The frontier explorer asks for the geodesic distances from the robot's block whenever it chooses a goal
(`FrontierExplorer._best_goal`, and in MATT-Diff v1's world the fallback of every nearest-frontier choice
that finds no candidate). `GeodesicGrid.distances_from` keeps the distances of its last
`DISTANCE_CACHE_SIZE` source blocks (components/experts/frontier.py); the baseline sets the size to 0, the
Dijkstra run on every call as before. Both runs evaluate the same E paired Random-rule episodes (it runs all
three experts) on the profile's first plan, shortened to `--steps`, after the per-plan maps are built, each
timed by the process's CPU time; their episode NLLs must be identical (it raises otherwise).

Prints (`name: value unit`) per profile (`paper_v1`: MATT-Diff v1's world, `paper`: as described): cpu_s and
Dijkstra runs of each run, `cached_over_uncached` (CPU-time ratio), then the machine.

Needs ../shared/data (the paper's map). Run:
`python benchmarks/bench_geodesic_cache.py [--episodes 4] [--steps 400] [--profiles paper_v1 paper]`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import machine_description, report  # noqa: E402

from components.evaluation.deciders import Models, make_decider  # noqa: E402
from components.evaluation.registry import all_methods, by_key  # noqa: E402
from components.evaluation.rollout import EpisodeJob, paired_seeds, run_lockstep  # noqa: E402
from components.experts import frontier  # noqa: E402
from components.world.plan_set import load_plan_set  # noqa: E402
from params import load_profile, profile_path  # noqa: E402

_dijkstra = frontier.dijkstra
_build = frontier.GeodesicGrid.build
_runs = 0
_grids: list[frontier.GeodesicGrid] = []


def _counted_dijkstra(*args, **kwargs):
    global _runs
    _runs += 1
    return _dijkstra(*args, **kwargs)


def _registered_build(*args, **kwargs) -> frontier.GeodesicGrid:
    grid = _build(*args, **kwargs)
    _grids.append(grid)
    return grid


def _forget_distances() -> None:
    for grid in _grids:
        grid._distances.clear()


def _jobs(prof, plan, decider, episodes: int, steps: int) -> list[EpisodeJob]:
    return [
        EpisodeJob(plan, s, decider, "rule", prof.world, prof.horizons, prof.experts, steps)
        for s in paired_seeds(prof.evaluation, episodes)
    ]


def _run(jobs: list[EpisodeJob], cache_size: int) -> tuple[float, int, list[float]]:
    global _runs
    frontier.DISTANCE_CACHE_SIZE = cache_size
    _forget_distances()
    _runs = 0
    t0 = time.process_time()
    results = run_lockstep(jobs)
    return time.process_time() - t0, _runs, [summary["nll"] for summary, _ in results]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--profiles", nargs="+", default=["paper_v1", "paper"])
    args = ap.parse_args()
    frontier.dijkstra = _counted_dijkstra
    frontier.GeodesicGrid.build = staticmethod(_registered_build)
    default_size = frontier.DISTANCE_CACHE_SIZE
    for name in args.profiles:
        prof = load_profile(profile_path(name))
        plan = load_plan_set(prof.floorplans).plans[0]
        decider = make_decider(by_key(all_methods(prof.evaluation))["random_rule"], Models(), None)
        run_lockstep(_jobs(prof, plan, decider, args.episodes, 1))  # build the plan's maps untimed
        uncached_s, uncached_runs, uncached = _run(_jobs(prof, plan, decider, args.episodes, args.steps), 0)
        cached_s, cached_runs, cached = _run(
            _jobs(prof, plan, decider, args.episodes, args.steps), default_size
        )
        if not np.array_equal(uncached, cached):
            raise RuntimeError(f"{name}: episode NLLs differ with the cache: {uncached} / {cached}")
        report(f"{name} uncached cpu_s", uncached_s, "s")
        report(f"{name} uncached dijkstra runs", uncached_runs, "runs")
        report(f"{name} cached cpu_s", cached_s, "s")
        report(f"{name} cached dijkstra runs", cached_runs, "runs")
        report(f"{name} cached_over_uncached", cached_s / uncached_s, "x")
    report("episodes", args.episodes, "episodes")
    report("steps_per_episode", args.steps, "steps")
    print(f"machine: {machine_description()}")


if __name__ == "__main__":
    main()
