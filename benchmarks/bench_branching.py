"""Cost of counterfactual branching on the paper map (components/branching/branching.py).

The state is the paper profile's first paired evaluation episode after 200 steps of the explore expert.
Prints

    env_deepcopy_ms / env_deepcopy_mb   `copy.deepcopy(env)`: every array, static plan arrays included
    env_clone_ms / env_clone_mb         `env.clone()`: episode state only, static arrays shared
    expert_clone_ms_<name>              `Expert.clone` of each expert after it drove 200 steps
    branch_ms_<H>                       one `branch` of the explore expert for H steps (copies included)
    steps_ms_<H>                        the same H steps without any copy (on a clone made beforehand)
    scoring_ms_<H>_per_step / _batched  eq. (2) NLL of the branch's H states: `step_nll` on each state (the
                                        scoring before 2026-12-22) against one `step_nlls` pass (now);
                                        `scoring_speedup_<H>` is their ratio, and the values are equal
    machine                             CPU, cores, load, numpy/torch versions

Run: `PYTHONPATH=. python benchmarks/bench_branching.py` from the repository root.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness import machine_description, report, time_call  # noqa: E402

from components.branching.branching import branch  # noqa: E402
from components.evaluation.rollout import paired_seeds  # noqa: E402
from components.experts.experts import EXPERT_NAMES, make_expert  # noqa: E402
from components.tracking.metrics import step_nll, step_nlls  # noqa: E402
from components.world.env import TrackingEnv  # noqa: E402
from components.world.floorplan import load_floorplans  # noqa: E402
from params import load_profile, profile_path  # noqa: E402


def _nbytes(obj, seen: set[int]) -> int:
    """Bytes of the numpy arrays reachable from obj (each counted once)."""
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, dict):
        return sum(_nbytes(v, seen) for v in obj.values())
    if isinstance(obj, list | tuple | set | frozenset) or type(obj).__name__ == "deque":
        return sum(_nbytes(v, seen) for v in obj)
    if hasattr(obj, "__dict__") and type(obj).__module__.startswith("components."):
        return _nbytes(vars(obj), seen)
    return 0


def _private_mb(copy_env: TrackingEnv, original: TrackingEnv) -> float:
    """MB of arrays held by the copy that are not the original's own objects."""
    shared: set[int] = set()
    _nbytes(original, shared)
    seen = set(shared)
    return _nbytes(copy_env, seen) / 2**20


def main() -> None:
    prof = load_profile(profile_path("paper"))
    plan = load_floorplans(prof.floorplans)[0]
    seeds = paired_seeds(prof.evaluation)[0]
    env = TrackingEnv(plan, prof.world, prof.horizons, seeds.env)
    rngs = [np.random.default_rng(s) for s in seeds.method.spawn(len(EXPERT_NAMES))]
    experts = [make_expert(k, prof.experts, prof.world, rngs[k]) for k in range(len(EXPERT_NAMES))]
    for x in experts:
        x.reset(env)
    for t in range(200):
        if t % prof.horizons.T_act == 0:
            env.observation()
        env.step(experts[0].act(env))
    env.observation()
    for x in experts[1:]:  # give every expert a goal and a path of its own, on a clone
        sim = env.clone()
        for _ in range(2):
            sim.step(x.act(sim))

    stats = time_call(lambda: copy.deepcopy(env), repeats=10)
    report("env_deepcopy_ms", stats["median_ms"], "ms")
    report("env_deepcopy_mb", _nbytes(copy.deepcopy(env), set()) / 2**20, "MB")
    stats = time_call(env.clone, repeats=20)
    report("env_clone_ms", stats["median_ms"], "ms")
    report("env_clone_mb", _private_mb(env.clone(), env), "MB")
    for x in experts:
        stats = time_call(lambda x=x: x.clone(env, env), repeats=20)
        report(f"expert_clone_ms_{x.name}", stats["median_ms"], "ms")
    metrics = prof.world.metrics
    for H in (4, 20, 100):
        stats = time_call(lambda H=H: branch(env, experts[0], H), repeats=5)
        report(f"branch_ms_{H}", stats["median_ms"], "ms")

        def steps(H=H) -> None:
            sim = env.clone()
            x = experts[0].clone(env, sim)
            for _ in range(H):
                sim.step(x.act(sim))

        stats_steps = time_call(steps, repeats=5)
        clone = time_call(lambda: experts[0].clone(env, env.clone()), repeats=5)
        report(f"steps_ms_{H}", stats_steps["median_ms"] - clone["median_ms"], "ms")

        t = branch(env, experts[0], H).trace

        def per_step(t=t) -> np.ndarray:
            return np.array(
                [step_nll(t.mu[i], t.Sigma[i], t.x_true[i], t.exist[i], p=metrics) for i in range(len(t.t))]
            )

        def batched(t=t) -> np.ndarray:
            return step_nlls(t.mu, t.Sigma, t.x_true, t.exist, p=metrics)

        if not np.array_equal(per_step(), batched()):
            raise SystemExit(f"H = {H}: the batched NLLs differ from the per-step ones")
        one, both = time_call(per_step, repeats=20)["median_ms"], time_call(batched, repeats=20)["median_ms"]
        report(f"scoring_ms_{H}_per_step", one, "ms")
        report(f"scoring_ms_{H}_batched", both, "ms")
        report(f"scoring_speedup_{H}", one / both, "x")
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
