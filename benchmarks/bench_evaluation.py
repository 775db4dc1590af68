"""Throughput of a learned method's closed-loop evaluation: the per-episode loop against lockstep.

Definitions.
- The method is VBLL (LCB, lambda = 1; learned execution, Algorithm 1 `alg:inference`): per decision one
  encoder pass phi_W(o) (eq. (3)), the VBLL scores and LCB (eq. (14)-(17)), and DDIM sampling of T_pred
  actions (the profile's sampler and step count); executed for T_act simulator steps.
- Per-episode loop: `evaluate_method` with `lockstep = 1`, every episode alone, one decision at a time.
  Lockstep: the same call with `lockstep = E`: the E episodes advance together and each decision runs the
  encoder, the selector call and the sampler once on the batch of E.
- Episodes per hour = E / wall time of the whole evaluation (simulator, observations, decisions, tables).
  Both runs evaluate the same E paired episodes; the benchmark checks that their episode and step tables
  are identical (it raises otherwise).

The networks have the paper profile's sizes (params/paper.yaml: models, map_px, J = world.targets.n_max)
with seeded random weights, as in bench_inference.py: the cost of a forward pass does not depend on the
weights. The VBLL heads are fitted briefly (``BRIEF_FIT``) on random features of dimension d, only for their
shape. Episodes run on the profile's first floor plan with the paper's seeds, shortened to `--steps`.
One torch thread and one BLAS thread (`--threads`).

Prints (`name: value unit`):

    threads, episodes, steps_per_episode
    learned episodes per hour, per-episode loop: X episodes/h
    learned episodes per hour, lockstep: Y episodes/h
    lockstep speedup: Z x
    learned episodes per CPU hour, {per-episode loop, lockstep}; lockstep speedup, CPU time
                                 the same from the process's CPU time (robust to other load on the cores)
    per_episode_decision_ms / lockstep_decision_ms   mean decision time per episode (lockstep: shared)
    tables identical: yes
    machine: ...

    With `--baseline-lockstep N` (N > 1) the baseline is lockstep batches of N instead of the per-episode
    loop, and its lines say `lockstep N` (e.g. batches of 20 against one batch of 40).
Run: `python benchmarks/bench_evaluation.py [--episodes 20] [--steps 200] [--threads 1]
[--baseline-lockstep 1]`.
Aim: a lockstep speedup of at least 8 x at E = 20 on one thread.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see bench_inference.py

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness import BRIEF_FIT, machine_description, report  # noqa: E402

from components.evaluation.deciders import Models, make_decider  # noqa: E402
from components.evaluation.registry import by_name, table_i  # noqa: E402
from components.evaluation.rollout import (  # noqa: E402
    STEP_TIMING_COLUMNS,
    TIMING_COLUMNS,
    RolloutSetting,
    evaluate_method,
)
from components.models.policy import ExpertConditionedPolicy  # noqa: E402
from components.selectors.registry import fit_selector  # noqa: E402
from components.world.floorplan import load_floorplans  # noqa: E402
from components.world.observation import TARGET_FEATURES  # noqa: E402
from params.profile import load_profile, profile_path  # noqa: E402


def _models(profile) -> Models:
    """Expert-conditioned policy of the profile's sizes (seeded random weights), VBLL heads of its shape."""
    S, J = profile.world.observation.map_px, profile.world.targets.n_max
    policy = ExpertConditionedPolicy(
        profile.models, profile.horizons, profile.world.robot, S, J, TARGET_FEATURES,
        generator=torch.Generator().manual_seed(2),
    )  # fmt: skip
    rng = np.random.default_rng(0)
    N, d = 300, profile.models.encoder.d
    p = profile.selectors.model_copy(update={"vbll": profile.selectors.vbll.model_copy(update=BRIEF_FIT)})
    phi = rng.standard_normal((N, d)).astype(np.float32)
    heads = fit_selector("vbll", phi, rng.normal(-12.0, 2.0, N), np.arange(N) % 3, p)
    return Models(conditioned=policy.eval(), selector=heads)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper", choices=["paper", "smoke", "paper_full"])
    parser.add_argument("--episodes", type=int, default=20, help="E, paired episodes")
    parser.add_argument("--steps", type=int, default=200, help="simulator steps per episode")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument(
        "--baseline-lockstep",
        type=int,
        default=1,
        help="episodes per batch of the baseline run (1: the per-episode loop; 20 against --episodes 40)",
    )
    args = parser.parse_args(argv)
    if not 1 <= args.baseline_lockstep <= args.episodes:
        parser.error(
            f"--baseline-lockstep must be in 1..--episodes ({args.episodes}), got {args.baseline_lockstep}"
        )
    torch.set_num_threads(args.threads)
    profile = load_profile(profile_path(args.profile))
    plans = tuple(load_floorplans(profile.floorplans)[:1])
    spec = by_name(table_i())["VBLL"].bind(profile.evaluation)
    decider = make_decider(spec, _models(profile), profile.models.diffusion)
    report("threads", torch.get_num_threads(), "threads")
    report("episodes", args.episodes, "episodes")
    report("steps_per_episode", args.steps, "steps")

    # The VBLL heads' predictive matrix is built on first use: build it before either run is timed.
    decider.chooser.selector.scores(np.zeros((1, profile.models.encoder.d), dtype=np.float32))
    results, hours, cpu_hours = {}, {}, {}
    base = "per-episode loop" if args.baseline_lockstep == 1 else f"lockstep {args.baseline_lockstep}"
    report("baseline_lockstep", args.baseline_lockstep, "episodes")
    for mode, lockstep in ((base, args.baseline_lockstep), ("lockstep", args.episodes)):
        p = profile.evaluation.model_copy(
            update={"episodes": args.episodes, "steps": args.steps, "lockstep": lockstep}
        )
        t0, c0 = time.perf_counter(), time.process_time()
        setting = RolloutSetting(profile.world, profile.horizons, profile.experts)
        results[mode] = evaluate_method(spec.name, decider, "learned", plans, setting, p)
        hours[mode], cpu_hours[mode] = (time.perf_counter() - t0) / 3600, (time.process_time() - c0) / 3600
        report(f"learned episodes per hour, {mode}", args.episodes / hours[mode], "episodes/h")
    report("lockstep speedup", hours[base] / hours["lockstep"], "x")
    # Process CPU time: less disturbed than wall time when other processes share the cores.
    for mode in hours:
        report(f"learned episodes per CPU hour, {mode}", args.episodes / cpu_hours[mode], "episodes/h")
    report("lockstep speedup, CPU time", cpu_hours[base] / cpu_hours["lockstep"], "x")
    for mode, name in (
        (base, "per_episode" if args.baseline_lockstep == 1 else "baseline"),
        ("lockstep", "lockstep"),
    ):
        report(f"{name}_decision_ms", float(results[mode].episodes["decision_ms_mean"].mean()), "ms")

    loop, lock = results[base], results["lockstep"]
    timing, step_timing = list(TIMING_COLUMNS), list(STEP_TIMING_COLUMNS)
    pd.testing.assert_frame_equal(loop.episodes.drop(columns=timing), lock.episodes.drop(columns=timing))
    pd.testing.assert_frame_equal(loop.steps.drop(columns=step_timing), lock.steps.drop(columns=step_timing))
    print("tables identical: yes", flush=True)
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
