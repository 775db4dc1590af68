"""Inference speed of one decision of Algorithm 1 `alg:inference`: MATT-Diff against VBLL, DDPM and DDIM.

Definitions.
- A decision is one re-planning step, the steps of `components/evaluation/deciders.py::LearnedDecider` on a
  batch of one observation (repeated in `_decide` so that this file does not import the evaluation
  package, which pulls in the experts and the simulator rollout): encode phi_W(o) (eq. (3)); for VBLL
  also score the K heads (eq. (14)-(15)), the LCB (eq. (16)) and the argmax (eq. (17)); condition
  (eq. (4)) and denoise T_pred actions, with DDPM (eq. (7), I_diff network evaluations) or DDIM (eta = 0,
  ddim_steps evaluations).
- A control step is one simulator step. A decision happens every T_act steps and its actions are executed
  for T_act steps, so per control step = per decision / T_act (the simulator's own cost is in
  bench_env.py, not here).

The networks have the sizes of the chosen profile (params/<profile>.yaml: the models section, map_px from
world.observation, J = world.targets.n_max, F = TARGET_FEATURES, T_obs / T_pred / T_act from horizons) and
seeded random weights: the cost of a forward pass does not depend on the weight values, so no training is
needed. The VBLL heads are fitted briefly (``BRIEF_FIT``) on random features of dimension d, only to get
heads of the right shape. The observation is a real one: the profile's first floor plan, a seeded random
walk of the robot, then `env.observation()`.

The two methods' timing loops are interleaved (a MATT-Diff and a VBLL decision back to back, in alternating
order), so machine load hits both alike; the ratio is the median of the per-pair ratios. Every call runs
under torch.inference_mode, with the thread count set (default 1: at B = 1 a second thread on a shared
2-core machine mostly adds OpenMP stalls) and printed.

Prints (`name: value unit`, median over the repeats):

    threads                                   torch intra-op threads
    openblas_threads                          numpy's BLAS threads (OPENBLAS_NUM_THREADS, default 1)
    encoder_ms                                phi_W(o) alone, conditioned policy, B = 1
    unet_bind_ms                              the U-Net's per-decision set-up for one condition (FiLM c-part)
    unet_step_ms                              one noise prediction of the conditioned U-Net's fast path, B = 1
    unet_step_reference_ms                    the same through `ConditionalUnet1D.forward` (training path)
    vbll_selection_ms                         VBLL scores + LCB + argmax alone, B = 1
    {mattdiff,vbll}_{ddim,ddpm}_decision_ms   one decision, end to end
    {mattdiff,vbll}_{ddim,ddpm}_control_step_ms  the same / T_act
    vbll_over_mattdiff_{ddim,ddpm}_ratio      median of the paired ratios VBLL / MATT-Diff
    vbll_overhead_{ddim,ddpm}_percent         (ratio - 1) * 100
    machine                                   CPU, cores, load, numpy/torch versions

Run: `python benchmarks/bench_inference.py [--profile paper|smoke] [--threads N] [--repeats N]`.
Aims (paper profile): VBLL overhead < 3 % (the paper reports 15.21 vs 16.25 ms, 6.8 %), and with DDIM
< 16 ms per control step on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

# numpy's OpenBLAS pool is sized when numpy loads. Left at one thread per core, its threads spin after the
# VBLL matmul and take the second core from torch: a decision then costs about twice as long.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import BRIEF_FIT, machine_description, report, time_call  # noqa: E402

from components.models.policy import ExpertConditionedPolicy  # noqa: E402
from components.selectors.base import Selector  # noqa: E402
from components.selectors.registry import choose_expert, fit_selector  # noqa: E402
from components.world.env import TrackingEnv  # noqa: E402
from components.world.floorplan import load_floorplans  # noqa: E402
from components.world.observation import TARGET_FEATURES, Observation  # noqa: E402
from params.models import DiffusionParams  # noqa: E402
from params.profile import Profile, load_profile, profile_path  # noqa: E402

LAM = 1.0
"""lambda of the LCB rule (the paper's value for every uncertainty-aware selector)."""
WALK_STEPS = 40
"""Random-walk steps before the observation is taken."""


def _observation(profile: Profile) -> Observation:
    """A real observation of the profile's first floor plan after a seeded random walk."""
    plan = load_floorplans(profile.floorplans)[0]
    env = TrackingEnv(plan, profile.world, profile.horizons, seed=0)
    rng = np.random.default_rng(0)
    robot = profile.world.robot
    for _ in range(WALK_STEPS):
        env.step(np.array([rng.uniform(0.5, 1.0) * robot.v_max, rng.uniform(-1.0, 1.0) * robot.omega_max]))
    return env.observation()


def _policies(profile: Profile, S: int, J: int) -> tuple[ExpertConditionedPolicy, ExpertConditionedPolicy]:
    """(MATT-Diff, expert-conditioned) policies of the profile's sizes, seeded random weights, eval mode."""
    args = (profile.models, profile.horizons, profile.world.robot, S, J, TARGET_FEATURES)
    mattdiff = ExpertConditionedPolicy(*args, conditioned=False, generator=torch.Generator().manual_seed(1))
    conditioned = ExpertConditionedPolicy(*args, conditioned=True, generator=torch.Generator().manual_seed(2))
    return mattdiff.eval(), conditioned.eval()


def _vbll(profile: Profile, d: int):
    """VBLL heads of feature dimension d, fitted briefly on random features (shapes only)."""
    rng = np.random.default_rng(0)
    N = 300
    phi = rng.standard_normal((N, d)).astype(np.float32)
    r = rng.normal(-12.0, 2.0, N)
    k = np.arange(N) % 3
    p = profile.selectors.model_copy(update={"vbll": profile.selectors.vbll.model_copy(update=BRIEF_FIT)})
    return fit_selector("vbll", phi, r, k, p)


def _obs_batch(obs: Observation) -> dict[str, torch.Tensor]:
    """One observation as a batch of one (as `deciders.obs_batch`)."""
    return {
        "map": torch.from_numpy(np.ascontiguousarray(obs.map))[None],
        "targets": torch.from_numpy(np.ascontiguousarray(obs.targets))[None],
        "target_mask": torch.from_numpy(np.ascontiguousarray(obs.target_mask))[None],
    }


def _decide(
    policy: ExpertConditionedPolicy,
    selector: Selector | None,
    sampling: DiffusionParams,
    obs: Observation,
    rng: np.random.Generator,
) -> np.ndarray:
    """One decision as `LearnedDecider.decide`: encode, [VBLL + LCB], seed, denoise -> (T_pred, 2) raw."""
    phi = policy.features(_obs_batch(obs))
    k = None if selector is None else int(choose_expert(selector, "lcb", LAM, phi.numpy(), rng)[0])
    generator = torch.Generator().manual_seed(int(rng.integers(0, 2**63 - 1)))
    actions = policy.sample_from_features(phi, k, generator, sampling.sampler, sampling.ddim_steps)
    return actions[0].numpy().astype(np.float64)


def _median_ms(fn: Callable[[], object], repeats: int) -> float:
    with torch.inference_mode():
        return time_call(fn, repeats=repeats, warmup=3)["median_ms"]


def _paired(fa: Callable[[], object], fb: Callable[[], object], repeats: int) -> tuple[float, float, float]:
    """Interleaved timing (AB BA AB ...): median ms of fa, of fb, and the median of the paired ratios fb / fa.

    Each pair runs back to back, so a change of machine load hits both; the order alternates so that neither
    always runs first (warm caches)."""
    ta, tb = [], []
    with torch.inference_mode():
        for _ in range(3):
            fa(), fb()
        for n in range(repeats):
            first, second = (fa, fb) if n % 2 == 0 else (fb, fa)
            t1 = time_call(first, repeats=1, warmup=0)["median_ms"]
            t2 = time_call(second, repeats=1, warmup=0)["median_ms"]
            ta.append(t1 if n % 2 == 0 else t2)
            tb.append(t2 if n % 2 == 0 else t1)
    ratios = [b / a for a, b in zip(ta, tb, strict=True)]
    return statistics.median(ta), statistics.median(tb), statistics.median(ratios)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper", choices=["paper", "smoke"])
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=60, help="DDIM decision pairs (DDPM: a third)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    profile = load_profile(profile_path(args.profile))
    S, J, T_act = profile.world.observation.map_px, profile.world.targets.n_max, profile.horizons.T_act
    diffusion = profile.models.diffusion
    report("threads", torch.get_num_threads(), "threads")
    report("openblas_threads", int(os.environ["OPENBLAS_NUM_THREADS"]), "threads")

    obs = _observation(profile)
    mattdiff, conditioned = _policies(profile, S, J)
    selector = _vbll(profile, profile.models.encoder.d)
    batch = _obs_batch(obs)
    with torch.inference_mode():
        phi = conditioned.features(batch)
        c = conditioned.condition(phi, 0)
    phi_np = phi.numpy()
    a = torch.randn(1, profile.horizons.T_pred, 2, generator=torch.Generator().manual_seed(0))
    t = torch.tensor([diffusion.I_diff // 2])
    report("encoder_ms", _median_ms(lambda: conditioned.features(batch), 4 * args.repeats), "ms")
    with torch.inference_mode():
        eps = conditioned.unet.bind(c)
    report("unet_bind_ms", _median_ms(lambda: conditioned.unet.bind(c), 4 * args.repeats), "ms")
    report("unet_step_ms", _median_ms(lambda: eps(a, t), 4 * args.repeats), "ms")
    report("unet_step_reference_ms", _median_ms(lambda: conditioned.unet(a, t, c), args.repeats), "ms")
    report(
        "vbll_selection_ms",
        _median_ms(lambda: choose_expert(selector, "lcb", LAM, phi_np), 4 * args.repeats),
        "ms",
    )

    for sampler, repeats in (("ddim", args.repeats), ("ddpm", max(6, args.repeats // 3))):
        sampling = diffusion.model_copy(update={"sampler": sampler})
        t_md, t_vb, ratio = _paired(
            functools.partial(_decide, mattdiff, None, sampling, obs, np.random.default_rng(3)),
            functools.partial(_decide, conditioned, selector, sampling, obs, np.random.default_rng(3)),
            repeats,
        )
        for name, ms in (("mattdiff", t_md), ("vbll", t_vb)):
            report(f"{name}_{sampler}_decision_ms", ms, "ms")
            report(f"{name}_{sampler}_control_step_ms", ms / T_act, "ms")
        report(f"vbll_over_mattdiff_{sampler}_ratio", ratio, "x")
        report(f"vbll_overhead_{sampler}_percent", (ratio - 1.0) * 100.0, "%")
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
