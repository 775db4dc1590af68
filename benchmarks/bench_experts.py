"""Planning cost of the three experts per control step on the paper's map (1909 x 955 px).

Each expert drives one 1000-step episode (seed 0, default world and expert parameters) on MATT-Diff's
first-version map. Only `expert.act(env)` is timed (frontier scoring, RRT* calls, pure pursuit and the
`seen` read it triggers included; `env.step` excluded). The per-plan maps are built before timing, as they
are once per plan in the pipeline. Prints, per expert name,

    <name>_mean_ms_per_step     mean ms of act() over the episode (RRT* calls included)
    <name>_median_ms_per_step   median ms of act()
    <name>_max_ms_per_step      slowest step, ms
    <name>_plan_calls           plan_path calls (line-of-sight and cached-path cases included)
    <name>_seen_fraction        fraction of free cells seen at the end
    plan_maps_ms                one-off per-plan precomputation, ms
    machine                     CPU, cores, load, numpy/torch versions

Run: `python benchmarks/bench_experts.py [path/to/map.png] [steps]`. Aim: mean < 18 ms per step for every
expert on a 2-core machine.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import machine_description, report  # noqa: E402

from components.experts.experts import EXPERT_NAMES, make_expert, plan_maps  # noqa: E402
from components.world.env import TrackingEnv  # noqa: E402
from components.world.floorplan import load_png  # noqa: E402
from params.experts import ExpertParams  # noqa: E402
from params.horizons import HorizonParams  # noqa: E402
from params.world import WorldParams  # noqa: E402

DEFAULT_MAP = (
    Path(__file__).resolve().parents[2] / "shared/data/mattdiff_maps/0a1a5807d65749c1194ce1840354be39.png"
)


def run_episode(
    k: int, env: TrackingEnv, p: ExpertParams, world: WorldParams, steps: int
) -> dict[str, float]:
    """Drive one episode with expert k and time each act() call.

    Args:
        k: expert index.
        env: a freshly built environment (reset state).
        p: expert parameters.
        world: world parameters.
        steps: control steps.

    Returns:
        A uniform map of statistics: mean_ms, median_ms, max_ms, rrt_calls, seen_fraction.
    """
    expert = make_expert(k, p, world, np.random.default_rng(k))
    times = np.empty(steps)
    for i in range(steps):
        t0 = time.perf_counter()
        action = expert.act(env)
        times[i] = (time.perf_counter() - t0) * 1e3
        env.step(action)
    free = env.plan.free
    return {
        "mean_ms": float(times.mean()),
        "median_ms": float(np.median(times)),
        "max_ms": float(times.max()),
        "plan_calls": float(expert.nav.plans),
        "seen_fraction": float((env.seen & free).sum() / free.sum()),
    }


def main(argv: list[str]) -> None:
    path = Path(argv[1]) if len(argv) > 1 else DEFAULT_MAP
    steps = int(argv[2]) if len(argv) > 2 else 1000
    plan = load_png(path)
    world, horizons, p = WorldParams(), HorizonParams(), ExpertParams()
    t0 = time.perf_counter()
    plan_maps(plan.free, p, world)
    report("plan_maps_ms", (time.perf_counter() - t0) * 1e3, "ms")
    for k, name in enumerate(EXPERT_NAMES):
        stats = run_episode(k, TrackingEnv(plan, world, horizons, seed=0), p, world, steps)
        report(f"{name}_mean_ms_per_step", stats["mean_ms"], "ms")
        report(f"{name}_median_ms_per_step", stats["median_ms"], "ms")
        report(f"{name}_max_ms_per_step", stats["max_ms"], "ms")
        report(f"{name}_plan_calls", stats["plan_calls"], "calls")
        report(f"{name}_seen_fraction", stats["seen_fraction"], "of free cells")
    print(f"machine: {machine_description()}")


if __name__ == "__main__":
    main(sys.argv)
