"""Cost per row of the frozen encoder features (`demonstration_features`: `extract_features` over every
training sample) against the rows encoded per pass.

The encoder has the profile's sizes and seeded random weights (as bench_evaluation.py: the cost of a forward
pass does not depend on the weights); the rows are real observations: the profile's first floor plan, a
seeded random walk of the robot, `env.observation()` every step. Each batch size encodes the same rows, in
interleaved rounds so that machine load hits them alike, and the features must be equal across batch sizes
(the encoder is batch invariant, components/models/batch_invariant.py).

Prints (`name: value unit`): `cpu_ms_per_row_<B>` (median over the rounds of process CPU time / rows),
`ratio_<B>_vs_128`, then the machine. One torch thread, as a pipeline step.
Run: `python benchmarks/bench_features.py [--profile paper_v1] [--rows 512] [--rounds 3]`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see bench_inference.py

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_evaluation import _models  # noqa: E402
from harness import machine_description, report  # noqa: E402

from components.evaluation.deciders import obs_batch  # noqa: E402
from components.world.env import TrackingEnv  # noqa: E402
from components.world.floorplan import load_floorplans  # noqa: E402
from params import load_profile, profile_path  # noqa: E402

BATCHES = (20, 32, 128)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper_v1")
    parser.add_argument("--rows", type=int, default=512)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    profile = load_profile(profile_path(args.profile))
    policy = _models(profile).conditioned
    plan = load_floorplans(profile.floorplans)[0]
    env = TrackingEnv(plan, profile.world, profile.horizons, 0)
    rng = np.random.default_rng(0)
    v_max, w_max = profile.world.robot.v_max, profile.world.robot.omega_max
    obs = []
    for _ in range(args.rows):
        env.step(np.array([rng.uniform(0, v_max), rng.uniform(-w_max, w_max)]))
        obs.append(env.observation())
    cpu: dict[int, list[float]] = {b: [] for b in BATCHES}
    features: dict[int, np.ndarray] = {}
    with torch.inference_mode():
        for _ in range(args.rounds):
            for b in BATCHES:
                batches = [obs_batch(obs[i : i + b]) for i in range(0, len(obs), b)]
                t0 = time.process_time()
                phi = np.concatenate([policy.features(x).numpy() for x in batches])
                cpu[b].append((time.process_time() - t0) * 1000 / len(obs))
                features[b] = phi
    for b in BATCHES:
        if not np.array_equal(features[b], features[BATCHES[-1]]):
            raise SystemExit(f"features at {b} rows a pass differ from those at {BATCHES[-1]}")
    for b in BATCHES:
        report(f"cpu_ms_per_row_{b}", float(np.median(cpu[b])), "ms")
    for b in BATCHES:
        report(f"ratio_{b}_vs_128", float(np.median(cpu[b]) / np.median(cpu[128])), "x")
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
