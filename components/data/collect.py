"""Demonstration collection: run each expert on each training plan and record every step (section IV-A).

Paired worlds [R] (DESIGN.md section 7, as the evaluation's `rollout.paired_seeds`): the root
`DataParams.seed` is split with `seeding.children` into one stream per plan, and each plan's into one per
world i < episodes_per_expert; world i is split into the environment's stream (robot start, targets,
target motion and sensor noise: `env._STREAMS`) and one stream per expert (its planner seeds). The i-th
episode of every expert on a plan runs in world i: it starts from the same state and sees the same
target trajectories and measurement noise (the targets do not react to the robot), so the differences
between the experts' labels are expert effects, not episode luck. Each episode is reproducible on its
own and independent of where it runs: episodes run on the same episode executor as the evaluation
(components/executors.py: a local loop or one Dask task each).

Counterfactual labels (ours, `DataParams.counterfactual_every`): at every n-th step that starts a training
sample, before the demonstrator acts, every expert is branched from the state (components/branching/
branching.py: the demonstrator as it is, the others taking over) and its eq. (8) reward is recorded over
T_act and over the long window H, with the first T_pred actions each expert took (`cf_actions`: what every
expert would do from this very state, the counterfactual training samples of `PolicySamples`). Branches
leave the episode untouched, so every other column is the same with or without them, and the
demonstrator's own short-window label equals the row's `reward` (its actions, the recorded ones).
With `DataParams.counterfactual_futures` = M > 0 (an experiment, ours) the long label is instead each
expert's mean reward over M other futures from imagined targets (`belief_future_rewards`, the
model-predictive selector's score), their seeds from the episode's label stream (`label_futures_stream`),
which no other draw reads.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm import tqdm

from components.branching.branching import belief_future_rewards, counterfactual_labels, takeover_experts
from components.data.dataset import ARRAYS, CF_ACTIONS, CF_FLAG, Demonstrations, cf_columns
from components.executors import EpisodeExecutor, LocalExecutor
from components.experts.experts import EXPERT_NAMES, K, make_expert
from components.seeding import children
from components.tracking.metrics import step_metrics
from components.tracking.rewards import reward_labels
from components.world.env import TrackingEnv, stack_snapshots
from components.world.grid import FloorPlan
from params.data import DataParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.world import WorldParams


@dataclass(frozen=True)
class EpisodeSpec:
    """One demonstration episode to record."""

    episode: int
    """Global episode index in the dataset."""
    plan: FloorPlan
    """Where it runs."""
    expert: int
    """Expert k in {0, 1, 2} (pi_1..pi_3) that controls the robot for the whole episode."""
    world: int
    """Paired world i on the plan: episodes with the same plan and world share env_seed."""
    env_seed: np.random.SeedSequence
    """The world's environment stream, the same for every expert."""
    expert_seed: np.random.SeedSequence
    """The expert's own stream in this world (planner seeds)."""


def episode_specs(plans: tuple[FloorPlan, ...], p: DataParams, n_experts: int = K) -> list[EpisodeSpec]:
    """Every (plan, expert, episode) of a dataset with its seed streams, in a fixed order (see the module)."""
    worlds = []
    for plan_seed in children(np.random.SeedSequence(p.seed), len(plans)):
        worlds.append([children(w, 1 + n_experts) for w in children(plan_seed, p.episodes_per_expert)])
    specs = []
    for plan, plan_worlds in zip(plans, worlds, strict=True):
        for k in range(n_experts):
            for i, (env_seed, *expert_seeds) in enumerate(plan_worlds):
                specs.append(EpisodeSpec(len(specs), plan, k, i, env_seed, expert_seeds[k]))
    return specs


def frame_to_uint8(frame: np.ndarray) -> np.ndarray:
    """(4, S, S) map frame in [0, 1] -> uint8, the dataset's storage."""
    return np.clip(np.rint(frame * 255.0), 0, 255).astype(np.uint8)


LABEL_FUTURES_KEY = 0x1ABE1
"""Spawn-key word that sets the label stream of `label_futures_stream` apart from the episode's other ones."""


def label_futures_stream(spec: EpisodeSpec) -> np.random.Generator:
    """The stream the seeds of an episode's long-label futures come from (`counterfactual_futures` > 0).

    A child of the expert's stream under a key its own spawns never reach, built without spawning (which
    would change the stream's later children), so the episode's other draws are those of a run without it.
    """
    s = spec.expert_seed
    return np.random.default_rng(
        np.random.SeedSequence(s.entropy, spawn_key=(*s.spawn_key, LABEL_FUTURES_KEY), pool_size=s.pool_size)
    )


def counterfactual_steps(steps: int, every: int, horizons: HorizonParams) -> set[int]:
    """Steps t that get counterfactual labels: t = 0, every, 2 every, ... that start a training sample."""
    if every == 0:
        return set()
    last = steps - max(horizons.T_pred, horizons.T_act + 1)
    return set(range(0, last + 1, every))


def record_episode(
    spec: EpisodeSpec,
    world: WorldParams,
    horizons: HorizonParams,
    experts: ExpertParams,
    steps: int,
    cf_every: int = 0,
    cf_horizon: int | None = None,
    cf_futures: int = 0,
) -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    """Run one expert for `steps` steps in the episode's world and record every state and action.

    Args:
        cf_every: label every n-th step with counterfactual rewards (`counterfactual_steps`); 0: none.
        cf_horizon: long window H of those labels, steps; required when cf_every > 0 (no default, so that
            a direct call cannot silently label with a window other than the params' one).
        cf_futures: 0: the long labels are each expert's reward in the episode's own future; M >= 1: its
            mean over M other futures from imagined targets (`belief_future_rewards`).

    Returns:
        (table, arrays): `steps` rows with the dataset's scalar columns (and the counterfactual columns
        when cf_every > 0), and per-step arrays keyed by ARRAYS (plus CF_ACTIONS, one entry per branched
        row, when cf_every > 0).
    """
    if cf_every and cf_horizon is None:
        raise ValueError(f"record_episode: cf_every = {cf_every} needs cf_horizon (the long window H, steps)")
    env = TrackingEnv(spec.plan, world, horizons, spec.env_seed)
    expert = make_expert(spec.expert, experts, world, np.random.default_rng(spec.expert_seed))
    expert.reset(env)
    rows: list[dict] = []
    frames, targets, target_mask, snapshots, cf_actions = [], [], [], [], []
    cf_at = counterfactual_steps(steps, cf_every, horizons)
    futures_rng = label_futures_stream(spec) if cf_futures else None
    short, long = cf_columns(EXPERT_NAMES, False), cf_columns(EXPERT_NAMES, True)
    for _ in range(steps):
        obs = env.observation()
        m = step_metrics(env.mu, env.Sigma, env.x_true, env.exist, p=world.metrics)
        cf = {}
        if cf_every:
            cf = {CF_FLAG: env.t in cf_at} | dict.fromkeys(short + long, np.nan)
        if env.t in cf_at:
            branched = takeover_experts(env, expert, experts, world)
            r, a = counterfactual_labels(env, branched, (horizons.T_act, cf_horizon), horizons.T_pred)
            if futures_rng is not None:
                seeds = futures_rng.integers(0, 2**63 - 1, size=cf_futures)
                r[:, 1] = belief_future_rewards(env, branched, cf_horizon, [int(x) for x in seeds])
            cf |= dict(zip(short, r[:, 0], strict=True)) | dict(zip(long, r[:, 1], strict=True))
            cf_actions.append(a.astype(np.float32))
        action = np.asarray(expert.act(env), dtype=np.float64)
        rows.append(
            {
                "episode": spec.episode,
                "plan": spec.plan.name,
                "expert": spec.expert,
                "world": spec.world,
                "t": env.t,
                "x": env.pose[0],
                "y": env.pose[1],
                "theta": env.pose[2],
                "v": action[0],
                "omega": action[1],
                "mode": expert.mode,
                "n_targets": int(env.exist.sum()),
                "nll": m["nll"],
                "rmse": m["rmse"],
                "entropy": m["entropy"],
            }
            | cf
        )
        frames.append(frame_to_uint8(obs.map[-1]))
        targets.append(obs.targets[-1])
        target_mask.append(obs.target_mask[-1])
        snapshots.append(env.snapshot())
        env.step(action)
    table = pd.DataFrame(rows)
    table["reward"] = reward_labels(table["nll"].to_numpy(), horizons.T_act)
    trace = stack_snapshots(snapshots)
    arrays = {
        "frames": np.stack(frames),
        "targets": np.stack(targets),
        "target_mask": np.stack(target_mask),
        "x_true": trace.x_true.astype(np.float32),
        "mu": trace.mu.astype(np.float32),
        "Sigma": trace.Sigma.astype(np.float32),
        "exist": trace.exist,
        "detected": trace.detected,
    }
    assert set(arrays) == set(ARRAYS)
    if cf_every:
        K = len(EXPERT_NAMES)
        arrays[CF_ACTIONS] = (
            np.stack(cf_actions) if cf_actions else np.zeros((0, K, horizons.T_pred, 2), np.float32)
        )
    return table, arrays


def _record(args: tuple) -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    """`record_episode` on one job (module-level, so Dask workers unpickle it by reference)."""
    return record_episode(*args)


def collect_demonstrations(
    plans: tuple[FloorPlan, ...],
    world: WorldParams,
    horizons: HorizonParams,
    experts: ExpertParams,
    p: DataParams,
    log: Callable[[str], None] | None = None,
    executor: EpisodeExecutor | None = None,
) -> Demonstrations:
    """Record `episodes_per_expert` episodes of every expert on every plan.

    Args:
        log: called with one line per finished episode (the Dagster run log, say).
        executor: where the episodes run (`LocalExecutor` when None); the dataset does not depend on it.
    """
    if not plans:
        raise ValueError("collect_demonstrations: no floor plan given")
    specs = episode_specs(plans, p)
    jobs = [
        (
            s,
            world,
            horizons,
            experts,
            p.steps_per_episode,
            p.counterfactual_every,
            p.counterfactual_horizon,
            p.counterfactual_futures,
        )
        for s in specs
    ]
    bar = tqdm(total=len(jobs), desc="demonstrations", unit="episode")

    def finished(i: int, result: tuple[pd.DataFrame, dict[str, np.ndarray]]) -> None:
        _log_episode(specs[i], result[0], log)
        bar.update()

    # Progress is logged per episode as it finishes (in completion order on Dask).
    try:
        results = (executor or LocalExecutor()).map(_record, jobs, on_result=finished)
    finally:
        bar.close()
    steps = pd.concat([r[0] for r in results], ignore_index=True)
    arrays = {name: np.concatenate([r[1][name] for r in results]) for name in ARRAYS}
    if p.counterfactual_every:
        # in row order, as the episodes' tables are concatenated: row i of it is counterfactual_rows()[i]
        arrays[CF_ACTIONS] = np.concatenate([r[1][CF_ACTIONS] for r in results])
    S = arrays["frames"].shape[-1]
    J, F = arrays["targets"].shape[1:]
    meta = {
        "T_obs": horizons.T_obs,
        "T_pred": horizons.T_pred,
        "T_act": horizons.T_act,
        "S": int(S),
        "J": int(J),
        "F": int(F),
        "v_max": world.robot.v_max,
        "omega_max": world.robot.omega_max,
        "experts": list(EXPERT_NAMES),
        "plans": [pl.name for pl in plans],
        "counterfactual_every": p.counterfactual_every,
        "counterfactual_horizon": p.counterfactual_horizon,
    }
    if p.counterfactual_futures:
        meta["counterfactual_futures"] = p.counterfactual_futures
    return Demonstrations(steps, arrays, meta)


def _log_episode(spec: EpisodeSpec, table: pd.DataFrame, log: Callable[[str], None] | None) -> None:
    if log is None:
        return
    modes = table["mode"].value_counts(normalize=True).round(2).to_dict()
    log(
        f"episode {spec.episode}: plan {spec.plan.name}, expert {EXPERT_NAMES[spec.expert]}, "
        f"{len(table)} steps, mean NLL {table['nll'].mean():.2f}, modes {modes}"
    )


def summarize(demos: Demonstrations) -> pd.DataFrame:
    """Per expert: samples, episodes, and the reward distribution (for asset metadata)."""
    rows = demos.sample_rows()
    s = demos.steps.iloc[rows]
    g = s.groupby("expert")["reward"]
    out = pd.DataFrame(
        {
            "expert": [EXPERT_NAMES[k] for k in g.mean().index],
            "samples": g.size().to_numpy(),
            "episodes": s.groupby("expert")["episode"].nunique().to_numpy(),
            "reward_mean": g.mean().to_numpy(),
            "reward_std": g.std().to_numpy(),
            "reward_p10": g.quantile(0.1).to_numpy(),
            "reward_p90": g.quantile(0.9).to_numpy(),
        }
    )
    return out
