"""Rule-based evaluation on the held-out plans in MATT-Diff v1's world: lockstep against one episode alone.

A lockstep batch steps its episodes in turn, and on the held-out plans consecutive episodes lie on
different plans, so every step touches the per-plan maps of every plan (planning map, expert maps and
v1's two planning bands). This benchmark runs the same E paired Random-rule episodes of
`params/paper_v1.yaml` (seeds, world, experts) on the held-out plans, shortened to `--steps`:

- `alone`: each episode its own lockstep batch of one, after the per-plan maps are built;
- `lockstep`: all E in one batch with the default per-plan cache (`components/plan_cache.py`);
- `lockstep, cache of 8` (the baseline): the same batch with every per-plan cache cut to 8 entries, the
  size the caches had before; five plans x (planning map, expert maps, two bands) no longer fit.

Each run is timed by the process's CPU time. The three runs give identical episode tables (checked).

Prints (`name: value unit`): cpu_s per run, per-plan map builds per run, `lockstep_over_alone` and
`small_cache_over_default` (CPU-time ratios), machine.

Needs ../shared/data (the held-out HouseExpo plans). Run:
`python benchmarks/bench_rule_lockstep.py [--episodes 5] [--steps 200]`.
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
from components.evaluation.rollout import EpisodeJob, episode_plan, paired_seeds, run_lockstep  # noqa: E402
from components.experts import experts as experts_mod  # noqa: E402
from components.experts import mattdiff_v1, planner  # noqa: E402
from components.plan_cache import DEFAULT_SIZE, GridCache  # noqa: E402
from components.world.plan_set import load_plan_set  # noqa: E402
from params import load_profile, profile_path  # noqa: E402

CACHES = ((planner, "_MAP_CACHE"), (experts_mod, "_MAPS"), (mattdiff_v1, "_BANDS"))
"""The per-plan caches an expert reads, by module and name."""


def _fresh_caches(size: int) -> None:
    for module, name in CACHES:
        setattr(module, name, GridCache(size))


def _builds() -> int:
    return sum(getattr(module, name).builds for module, name in CACHES)


def _run(jobs: list[EpisodeJob], together: bool) -> tuple[float, list[float]]:
    t0 = time.process_time()
    results = run_lockstep(jobs) if together else [run_lockstep([j])[0] for j in jobs]
    return time.process_time() - t0, [summary["nll"] for summary, _ in results]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    prof = load_profile(profile_path("paper_v1"))
    plans = load_plan_set(prof.floorplans).heldout
    decider = make_decider(by_key(all_methods(prof.evaluation))["random_rule"], Models(), None)
    jobs = [
        EpisodeJob(
            episode_plan(plans, s.index),
            s,
            decider,
            "rule",
            prof.world,
            prof.horizons,
            prof.experts,
            args.steps,
        )
        for s in paired_seeds(prof.evaluation, args.episodes)
    ]
    _fresh_caches(DEFAULT_SIZE)
    run_lockstep(
        [EpisodeJob(j.plan, j.seeds, j.decider, j.execution, j.world, j.horizons, j.experts, 1) for j in jobs]
    )  # build every plan's maps untimed
    alone_s, alone = _run(jobs, together=False)
    report("alone cpu_s", alone_s, "s")
    builds = _builds()
    lock_s, lock = _run(jobs, together=True)
    report("lockstep cpu_s", lock_s, "s")
    report("lockstep per-plan map builds", _builds() - builds, "builds")
    _fresh_caches(8)
    small_s, small = _run(jobs, together=True)
    report("lockstep, cache of 8 cpu_s", small_s, "s")
    report("lockstep, cache of 8 per-plan map builds", _builds(), "builds")
    if not (np.array_equal(alone, lock) and np.array_equal(alone, small)):
        raise RuntimeError(f"episode NLLs differ between runs: {alone} / {lock} / {small}")
    report("lockstep_over_alone", lock_s / alone_s, "x")
    report("small_cache_over_default", small_s / lock_s, "x")
    report("episodes", len(jobs), "episodes")
    report("steps_per_episode", args.steps, "steps")
    print(f"machine: {machine_description()}")


if __name__ == "__main__":
    main()
