"""Where the CPU seconds of the three heaviest stages go (issue 22 item 3): a learned evaluation, a rule-based
evaluation and diffusion training, each run briefly under a profiler on the profile's sizes.

Definitions.
- learned: VBLL (LCB, learned execution, Algorithm 1) over `--episodes` lockstep episodes of `--steps`
  steps, networks of the profile's sizes with seeded random weights (as bench_evaluation.py: the cost of a
  forward pass does not depend on the weights). Parts, by cProfile's cumulative time of the function that
  does each: the sampler (`ddim_sample`: the U-Net's denoising steps), the encoder (`policy.features`, eq.
  (3)), the selector (`VBLLHeads.scores`; the LCB itself is counted in the rest), the observation
  (`env.observation`), the world's step (`env.step`: motion, sensor, filter) and the episode's start
  (`EpisodeRun.__init__`: plan maps, target spawn); the rest is the loop's Python.
- rule: Random-rule (it runs all three experts) over the same episodes; parts: the experts' `act`
  (planning, frontier choice, pursuit), the world's step, the observation, the episode's start.
- train: `--train-steps` optimizer steps of `train_policy` at the profile's precision on demonstrations of
  the profile's first plan; parts by torch's profiler, self CPU time per operator family: matrix products
  (mm, addmm, bmm, linear), convolutions (forward and backward), normalization, elementwise and the rest,
  plus the autograd backward's share of the step's wall time from cProfile.

Shares are of the profiled call's own total, so they do not depend on the load beside it; the seconds
themselves do, and include the profiler's overhead (a few percent). One torch and one BLAS thread.

Prints (`name: value unit`) per stage: total cpu_s and each part's share in %, then the machine.
Run: `python benchmarks/profile_stages.py [--profile paper_v1] [--episodes 20] [--steps 200]
[--train-steps 10] [--only learned rule train]`.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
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

from components.data.collect import collect_demonstrations  # noqa: E402
from components.data.dataset import PolicySamples  # noqa: E402
from components.evaluation.deciders import Models, make_decider  # noqa: E402
from components.evaluation.registry import all_methods, by_key, by_name, table_i  # noqa: E402
from components.evaluation.rollout import EpisodeRun, RolloutSetting, evaluate_method  # noqa: E402
from components.experts.experts import Expert  # noqa: E402
from components.models.ddpm import ddim_sample  # noqa: E402
from components.models.policy import ExpertConditionedPolicy  # noqa: E402
from components.models.train import train_policy  # noqa: E402
from components.selectors.vbll import VBLLHeads  # noqa: E402
from components.world.env import TrackingEnv  # noqa: E402
from components.world.plan_set import load_plan_set  # noqa: E402
from params.profile import load_profile, profile_path  # noqa: E402

LEARNED_PARTS = {
    "sampler (U-Net)": ddim_sample,
    "encoder": ExpertConditionedPolicy.features,
    "selector (VBLL scores)": VBLLHeads.scores,
    "observation": TrackingEnv.observation,
    "world step": TrackingEnv.step,
    "episode start": EpisodeRun.__init__,
}
RULE_PARTS = {
    "experts": Expert.act,
    "world step": TrackingEnv.step,
    "observation": TrackingEnv.observation,
    "episode start": EpisodeRun.__init__,
}
TRAIN_FAMILIES = {
    "matrix products": ("aten::mm", "aten::addmm", "aten::bmm", "aten::linear", "aten::matmul"),
    "convolutions": ("aten::convolution_backward", "aten::mkldnn_convolution", "aten::conv", "aten::_conv"),
    "normalization": ("aten::native_group_norm", "aten::native_layer_norm", "aten::group_norm"),
}


def _cumulative(stats: pstats.Stats, fn) -> float:
    """Cumulative seconds of one function (cProfile's cumtime counts a recursive call once)."""
    code = fn.__code__
    for (path, line, name), (_cc, _nc, _tt, ct, _callers) in stats.stats.items():
        if (path, line, name) == (code.co_filename, code.co_firstlineno, code.co_name):
            return ct
    return 0.0


def _builtin_cumulative(stats: pstats.Stats, name: str) -> float:
    """Cumulative seconds of a built-in (C) function, by the name cProfile gives it."""
    return sum(
        ct for (path, _l, n), (_cc, _nc, _tt, ct, _c) in stats.stats.items() if path == "~" and n == name
    )


def _profiled(call) -> tuple[float, pstats.Stats]:
    profiler = cProfile.Profile()
    t0 = time.process_time()
    profiler.enable()
    call()
    profiler.disable()
    return time.process_time() - t0, pstats.Stats(profiler)


def _report_parts(stage: str, cpu_s: float, stats: pstats.Stats, parts: dict) -> None:
    total = max(stats.total_tt, 1e-9)
    report(f"{stage} cpu_s", cpu_s, "s")
    covered = 0.0
    for part, where in parts.items():
        share = _cumulative(stats, where) / total
        covered += share
        report(f"{stage} {part}", 100.0 * share, "%")
    report(f"{stage} rest (loop, Python)", 100.0 * max(0.0, 1.0 - covered), "%")


def _evaluation(profile, key: str | None, episodes: int, steps: int) -> tuple[float, pstats.Stats]:
    plans = load_plan_set(profile.floorplans).plans
    p = profile.evaluation.model_copy(update={"episodes": episodes, "steps": steps, "lockstep": episodes})
    setting = RolloutSetting(profile.world, profile.horizons, profile.experts)
    if key is None:
        spec = by_name(table_i())["VBLL"].bind(profile.evaluation)
        decider = make_decider(spec, _models(profile), profile.models.diffusion)
        decider.chooser.selector.scores(np.zeros((1, profile.models.encoder.d), dtype=np.float32))
        execution = "learned"
    else:
        spec = by_key(all_methods(profile.evaluation))[key]
        decider, execution = make_decider(spec, Models(), None), "rule"
    # The per-plan maps (planning map, expert maps, bands) are built once per process, outside the profile:
    # an asset pays them once for all its episodes.
    evaluate_method(spec.name, decider, execution, plans, setting, p.model_copy(update={"steps": 1}))
    return _profiled(lambda: evaluate_method(spec.name, decider, execution, plans, setting, p))


def _training(profile, steps: int) -> None:
    plans = tuple(load_plan_set(profile.floorplans).plans[:1])
    data = profile.data.model_copy(update={"episodes_per_expert": 1, "steps_per_episode": 120})
    samples = PolicySamples(
        collect_demonstrations(plans, profile.world, profile.horizons, profile.experts, data)
    )
    train = profile.models.train.model_copy(update={"steps": steps, "warmup_steps": 1})
    models = profile.models.model_copy(update={"train": train})

    def run() -> None:
        train_policy(samples, models, profile.horizons, profile.world.robot, conditioned=True, device="cpu")

    cpu_s, stats = _profiled(run)
    report("train cpu_s per step", cpu_s / steps, "s")
    backward = _builtin_cumulative(stats, "<method 'run_backward' of 'torch._C._EngineBase' objects>")
    report("train backward (autograd)", 100.0 * backward / max(stats.total_tt, 1e-9), "%")
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        run()
    rows = [(e.key, e.self_cpu_time_total) for e in prof.key_averages()]
    total = max(sum(t for _, t in rows), 1e-9)
    covered = 0.0
    for family, names in TRAIN_FAMILIES.items():
        share = sum(t for k, t in rows if k.startswith(names)) / total
        covered += share
        report(f"train {family}", 100.0 * share, "%")
    report("train elementwise and the rest", 100.0 * (1.0 - covered), "%")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper_v1", choices=["paper", "paper_v1", "smoke", "paper_full"])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--train-steps", type=int, default=10)
    parser.add_argument(
        "--only", nargs="+", default=["learned", "rule", "train"], choices=["learned", "rule", "train"]
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    profile = load_profile(profile_path(args.profile))
    report("episodes", args.episodes, "episodes")
    report("steps_per_episode", args.steps, "steps")
    if "learned" in args.only:
        _report_parts("learned", *_evaluation(profile, None, args.episodes, args.steps), LEARNED_PARTS)
    if "rule" in args.only:
        _report_parts("rule", *_evaluation(profile, "random_rule", args.episodes, args.steps), RULE_PARTS)
    if "train" in args.only:
        _training(profile, args.train_steps)
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
