"""Training throughput of the diffusion policy (eq. (6) `eq:diffusion_loss`): fp32 against the chosen setting.

Definitions.
- A training step is one optimizer step of `components/models/train.py::train_policy` on a mini-batch:
  loading the batch from the dataset, encoder + U-Net forward and the loss (eq. (6)), backward, AdamW, the
  EMA update. Samples per second = batch size / median step time, over the steps after the first two
  (which include one-off allocations).
- fp32: `TrainParams.precision = 'fp32'`. Chosen: the profile's own setting resolved on this machine
  (`resolve_precision`: 'auto' is bf16 on a CPU with AMX-BF16 or AVX512-BF16, or a CUDA GPU with bf16),
  or `--precision`.

The network and batch have the paper profile's sizes (params/paper.yaml: models, map_px, J, T_obs, T_pred)
and the data path is the real one: `PolicySamples` over expert demonstrations recorded on the profile's
first floor plan (one short episode per expert, `--demo-steps`), memory layout as in the pipeline.
The expert-conditioned policy is trained, as for `diffusion_checkpoint`. One torch thread by default.

Prints (`name: value unit`):

    threads, batch_size, precision_chosen, cpu_bf16 (1 if /proc/cpuinfo lists amx_bf16 or avx512_bf16)
    training samples per second, fp32: X samples/s
    training samples per second, chosen: Y samples/s
    training speedup: Z x
    step_ms_fp32, step_ms_chosen          median wall ms per optimizer step
    machine: ...

Run: `python benchmarks/bench_training.py [--profile paper] [--steps 12] [--threads 1] [--precision auto]`.
Aim: a speedup of at least 2 x.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see bench_inference.py

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness import machine_description, report  # noqa: E402

from components.data.collect import collect_demonstrations  # noqa: E402
from components.data.dataset import PolicySamples  # noqa: E402
from components.models.train import cpu_has_bf16, resolve_precision, train_policy  # noqa: E402
from components.world.floorplan import load_floorplans  # noqa: E402
from params.profile import load_profile, profile_path  # noqa: E402


def _step_ms(samples, profile, precision: str, steps: int, device: str) -> float:
    """Median wall ms of the optimizer steps after the first two, from `train_policy`'s per-step log."""
    train = profile.models.train.model_copy(
        update={"steps": steps, "precision": precision, "warmup_steps": 1}
    )
    models = profile.models.model_copy(update={"train": train})
    stamps: list[float] = []
    train_policy(
        samples, models, profile.horizons, profile.world.robot, conditioned=True, device=device,
        log=lambda step, loss: stamps.append(time.perf_counter()),
    )  # fmt: skip
    if len(stamps) != steps:
        raise RuntimeError(f"expected a log call per step ({steps} steps), got {len(stamps)}")
    return 1e3 * statistics.median(b - a for a, b in zip(stamps[2:], stamps[3:], strict=False))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper", choices=["paper", "smoke", "paper_full"])
    parser.add_argument("--steps", type=int, default=12, help="optimizer steps per precision (<= 20)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--precision", default=None, help="the chosen precision (default: the profile's)")
    parser.add_argument("--demo-steps", type=int, default=120, help="steps of each expert's demonstration")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args(argv)
    if not 4 <= args.steps <= 20:
        raise SystemExit("--steps must be in [4, 20] (train_policy logs every step up to 20 steps)")
    torch.set_num_threads(args.threads)
    profile = load_profile(profile_path(args.profile))
    chosen = args.precision or profile.models.train.precision
    plans = tuple(load_floorplans(profile.floorplans)[:1])
    data = profile.data.model_copy(update={"episodes_per_expert": 1, "steps_per_episode": args.demo_steps})
    demos = collect_demonstrations(plans, profile.world, profile.horizons, profile.experts, data)
    samples = PolicySamples(demos)
    batch = profile.models.train.batch_size
    report("threads", torch.get_num_threads(), "threads")
    report("batch_size", batch, "samples")
    report("cpu_bf16", int(cpu_has_bf16()), "flag")
    print(
        f"precision_chosen: {chosen} -> {resolve_precision(chosen, args.device)} on {args.device}", flush=True
    )

    ms = {
        name: _step_ms(samples, profile, p, args.steps, args.device)
        for name, p in (("fp32", "fp32"), ("chosen", chosen))
    }
    for name in ("fp32", "chosen"):
        report(f"training samples per second, {name}", 1e3 * batch / ms[name], "samples/s")
    report("training speedup", ms["fp32"] / ms["chosen"], "x")
    for name in ("fp32", "chosen"):
        report(f"step_ms_{name}", ms[name], "ms")
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
