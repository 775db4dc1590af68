"""Rule-based evaluation before and after the explorer stopped recomputing and rescanning per goal choice.

The frontier explorer chooses a goal from the geodesic distances from the robot's block and from the seen
and visited parts of the plan (`FrontierExplorer._best_goal`; in MATT-Diff v1's world also the fallback of
every nearest-frontier choice that finds no candidate, and v1's stall test counts the seen cells each step).
Three runs of the same E paired Random-rule episodes (it runs all three experts) on the profile's first
plan, shortened to `--steps`, after the per-plan maps are built, each timed by the process's CPU time
(`--repeats` rounds of the three runs in turn, the fastest of each kept):

- `before` (the baseline): a Dijkstra run on every distance request (`DISTANCE_CACHE_SIZE` = 0), the seen
  and visited boxes found by scanning the whole grid (`seen_box` / `visits_box` not passed), the seen cells
  counted by `np.count_nonzero` on the whole grid;
- `cache`: the distances of the last `DISTANCE_CACHE_SIZE` source blocks kept
  (components/experts/frontier.py), the scans as before;
- `cache+boxes`: as the pipeline runs, the environment's seen count and boxes also read
  (components/world/env.py).

The episode NLLs of the three runs must be identical (it raises otherwise).

Prints (`name: value unit`) per profile (`paper_v1`: MATT-Diff v1's world, `paper`: as described): cpu_s of
each run, the Dijkstra runs of `before` and `cache`, the CPU-time ratios `cache_over_before` and
`cache+boxes_over_before`, then the machine.

Needs ../shared/data (the paper's map). Run:
`python benchmarks/bench_explorer_scans.py [--episodes 4] [--steps 400] [--profiles paper_v1 paper]
[--repeats 2]`.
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
from components.world.env import TrackingEnv  # noqa: E402
from components.world.plan_set import load_plan_set  # noqa: E402
from params import load_profile, profile_path  # noqa: E402

_dijkstra = frontier.dijkstra
_build = frontier.GeodesicGrid.build
_properties = {name: getattr(TrackingEnv, name) for name in ("seen_count", "seen_box", "visits_box")}
_scanning = {
    "seen_count": property(lambda env: int(np.count_nonzero(env.seen))),
    "seen_box": property(lambda env: None),
    "visits_box": property(lambda env: None),
}
RUNS = (("before", 0, False), ("cache", None, False), ("cache+boxes", None, True))
"""Label, distance cache size (None: the default), whether the environment's count and boxes are read."""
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


def _jobs(prof, plan, decider, episodes: int, steps: int) -> list[EpisodeJob]:
    return [
        EpisodeJob(plan, s, decider, "rule", prof.world, prof.horizons, prof.experts, steps)
        for s in paired_seeds(prof.evaluation, episodes)
    ]


def _run(jobs: list[EpisodeJob], cache_size: int, boxes: bool) -> tuple[float, int, list[float]]:
    global _runs
    frontier.DISTANCE_CACHE_SIZE = cache_size
    for name, prop in (_properties if boxes else _scanning).items():
        setattr(TrackingEnv, name, prop)
    for grid in _grids:
        grid._distances.clear()
    _runs = 0
    t0 = time.process_time()
    results = run_lockstep(jobs)
    return time.process_time() - t0, _runs, [summary["nll"] for summary, _ in results]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--profiles", nargs="+", default=["paper_v1", "paper"])
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    frontier.dijkstra = _counted_dijkstra
    frontier.GeodesicGrid.build = staticmethod(_registered_build)
    size = frontier.DISTANCE_CACHE_SIZE
    for name in args.profiles:
        prof = load_profile(profile_path(name))
        plan = load_plan_set(prof.floorplans).plans[0]
        decider = make_decider(by_key(all_methods(prof.evaluation))["random_rule"], Models(), None)
        run_lockstep(_jobs(prof, plan, decider, args.episodes, 1))  # build the plan's maps untimed
        runs: dict[str, tuple[float, int, list[float]]] = {}
        for _ in range(args.repeats):  # interleaved, the fastest of each kept: less exposed to load drifts
            for label, cache_size, boxes in RUNS:
                jobs = _jobs(prof, plan, decider, args.episodes, args.steps)
                run = _run(jobs, size if cache_size is None else cache_size, boxes)
                if label not in runs or run[0] < runs[label][0]:
                    runs[label] = run
        nll = {label: r[2] for label, r in runs.items()}
        if any(not np.array_equal(nll["before"], v) for v in nll.values()):
            raise RuntimeError(f"{name}: episode NLLs differ between the runs: {nll}")
        for label, (cpu_s, dijkstra_runs, _) in runs.items():
            report(f"{name} {label} cpu_s", cpu_s, "s")
            if label != "cache+boxes":
                report(f"{name} {label} dijkstra runs", dijkstra_runs, "runs")
        for label in ("cache", "cache+boxes"):
            report(f"{name} {label}_over_before", runs[label][0] / runs["before"][0], "x")
    report("episodes", args.episodes, "episodes")
    report("steps_per_episode", args.steps, "steps")
    print(f"machine: {machine_description()}")


if __name__ == "__main__":
    main()
