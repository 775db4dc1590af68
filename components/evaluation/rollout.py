"""Receding-horizon closed loop, Algorithm 1 `alg:inference`, for every method of the registry.

Every T_act steps: observe the T_obs history (s1), choose an expert k (s2), generate T_pred actions with
the diffusion policy or let expert k's planner act (s3), execute T_act steps (s4); the Kalman beliefs are
updated inside the environment at every step.

Paired protocol: episode i of every method uses the same environment seed stream (same plan, target
spawns and target motion noise); only the method's own draws (denoising noise, random expert choice,
Thompson samples, the experts' planners) come from a second stream, also the same for every method.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import pandas as pd

from components.evaluation.executors import EpisodeExecutor, LocalExecutor
from components.experts.experts import EXPERT_NAMES, K, make_expert
from components.seeding import children
from components.tracking.metrics import episode_metrics
from components.world.env import TrackingEnv, stack_snapshots
from components.world.grid import FloorPlan
from components.world.observation import Observation
from params.evaluation import EvaluationParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.world import WorldParams


@dataclass(frozen=True)
class Decision:
    """What a method decided at a re-planning step."""

    k: int | None
    """Selected expert, None for MATT-Diff's implicit selection."""
    actions: np.ndarray | None
    """(T_pred, 2) generated (v px/s, omega rad/s), or None when expert k's planner acts."""
    rule_changed: bool | None = None
    """Whether the selection rule chose another expert than argmax of the predicted mean (Greedy); None
    when no selector scored the experts (fixed, random, MATT-Diff)."""


class Decider(Protocol):
    """A method's decision at each re-planning step (steps s2-s3 of Algorithm 1).

    A decider with `reads_simulator = True` (Oracle-rule, `branching.OracleDecider`) is called as
    `decide_in(env, planners, obs, rng)` instead: it reads the simulator and the planners but changes neither.
    """

    def decide(self, obs: Observation, rng: np.random.Generator) -> Decision: ...


@dataclass(frozen=True)
class EpisodeSeeds:
    """The two streams of one paired episode."""

    index: int
    env: np.random.SeedSequence
    method: np.random.SeedSequence

    @property
    def env_entropy(self) -> str:
        """A printable identity of the environment stream (same for every method)."""
        return f"{self.env.entropy}:{'/'.join(map(str, self.env.spawn_key))}"


def paired_seeds(p: EvaluationParams) -> list[EpisodeSeeds]:
    """Episode seed streams shared by every method: (environment, method) per episode."""
    out = []
    for i, ss in enumerate(children(np.random.SeedSequence(p.seed), p.episodes)):
        env, method = children(ss, 2)
        out.append(EpisodeSeeds(i, env, method))
    return out


def episode_plan(plans: tuple[FloorPlan, ...], i: int) -> FloorPlan:
    """Episodes cycle through the plans in order."""
    return plans[i % len(plans)]


def run_episode(
    plan: FloorPlan,
    seeds: EpisodeSeeds,
    decider: Decider,
    execution: str,
    world: WorldParams,
    horizons: HorizonParams,
    experts: ExpertParams | None,
    steps: int,
) -> tuple[dict, pd.DataFrame]:
    """One closed-loop episode of Algorithm 1.

    Args:
        experts: the expert planners' params; read by rule-based execution only (None for learned).

    Returns:
        (summary, per_step): episode metrics, selection counts and timings; one row per step with the
        robot pose, selected expert and step metrics (for figures).
    """
    if execution not in ("rule", "learned"):
        raise ValueError(f"execution must be 'rule' or 'learned', got {execution!r}")
    if execution == "rule" and experts is None:
        raise ValueError("rule-based execution needs the experts params (its planners act)")
    env = TrackingEnv(plan, world, horizons, seeds.env)
    expert_seed, decide_seed = children(seeds.method, 2)
    expert_rngs = [np.random.default_rng(s) for s in children(expert_seed, K)]
    # Only rule-based execution runs the planners; building them costs inflated maps and OMPL set-up.
    planners = (
        [make_expert(k, experts, world, expert_rngs[k]) for k in range(K)] if execution == "rule" else []
    )
    for pl in planners:
        pl.reset(env)
    rng = np.random.default_rng(decide_seed)
    J = env.J
    snapshots = []
    ks = np.full(steps, -1, dtype=np.int64)
    decision_ms, step_ms, changed = [], [], []
    t = 0
    while t < steps:
        t0 = time.perf_counter()
        if getattr(decider, "reads_simulator", False):
            decision = decider.decide_in(env, planners, env.observation(), rng)
        else:
            decision = decider.decide(env.observation(), rng)
        t_decide = time.perf_counter() - t0
        if execution == "learned" and decision.actions is None:
            raise RuntimeError("a learned method returned no actions")
        if execution == "rule" and decision.k is None:
            raise RuntimeError("a rule-based method returned no expert")
        window = min(horizons.T_act, steps - t)
        acting = 0.0
        for j in range(window):
            if execution == "rule":
                ta = time.perf_counter()
                action = planners[decision.k].act(env)
                acting += time.perf_counter() - ta
            else:
                action = decision.actions[j]
            env.step(np.asarray(action, dtype=np.float64))
            snapshots.append(env.snapshot())
            ks[t] = -1 if decision.k is None else decision.k
            t += 1
        if decision.rule_changed is not None:
            changed.append(decision.rule_changed)
        decision_ms.append(1e3 * t_decide)
        step_ms.append(1e3 * (t_decide + acting) / window)
    trace = stack_snapshots(snapshots)
    x_true, exist, poses = trace.x_true, trace.exist, trace.pose
    m = episode_metrics(trace.mu, trace.Sigma, x_true, exist, detected_mask=trace.detected, p=world.metrics)
    decided = ks[:: horizons.T_act]
    summary = {
        "episode": seeds.index,
        "seed": seeds.env_entropy,
        "plan": plan.name,
        "steps": steps,
        "n_targets": int(exist[0].sum()),
        "rmse": m["rmse"],
        "nll": m["nll"],
        "entropy": m["entropy"],
        "rmse_step_mean": m["rmse_step_mean"],
        "rmse_detected": m["rmse_detected"],
        "rmse_detected_step_mean": m["rmse_detected_step_mean"],
        "nll_detected": m["nll_detected"],
        "entropy_detected": m["entropy_detected"],
        "decisions": len(decision_ms),
        "rule_changed_share": float(np.mean(changed)) if changed else float("nan"),
        "decision_ms_median": float(np.median(decision_ms)),
        "step_ms_median": float(np.median(step_ms)),
        "step_ms_mean": float(np.mean(step_ms)),
    }
    for k, name in enumerate(EXPERT_NAMES):
        summary[f"selected_{name}"] = float(np.mean(decided == k)) if (decided >= 0).any() else float("nan")
    per_step = pd.DataFrame(
        {
            "episode": seeds.index,
            "t": np.arange(1, steps + 1),
            "x": poses[:, 0],
            "y": poses[:, 1],
            "theta": poses[:, 2],
            "k": ks,
            "nll": m["nll_t"],
            "rmse": m["rmse_t"],
            "entropy": m["entropy_t"],
        }
    )
    for j in range(J):
        per_step[f"target{j}_x"] = x_true[:, j, 0]
        per_step[f"target{j}_y"] = x_true[:, j, 1]
        per_step[f"target{j}_exists"] = exist[:, j]
    return summary, per_step


@dataclass(frozen=True)
class MethodEvaluation:
    """Every paired episode of one method: one row per episode, one row per step."""

    KIND = "method_evaluation"

    method: str
    """Row label, e.g. 'VBLL'."""
    episodes: pd.DataFrame
    """One row per episode: seed, metrics and detected-only variants, selection frequencies, timings."""
    steps: pd.DataFrame
    """One row per step of every episode: pose, chosen expert, step metrics, target truth."""

    def save(self, folder: Path) -> None:
        """`episodes.parquet` and `steps.parquet`."""
        self.episodes.assign(method=self.method).to_parquet(folder / "episodes.parquet", index=False)
        self.steps.to_parquet(folder / "steps.parquet", index=False)

    @classmethod
    def load(cls, folder: Path) -> MethodEvaluation:
        """Read both tables back."""
        episodes = pd.read_parquet(folder / "episodes.parquet")
        method = str(episodes["method"].iloc[0])
        return cls(method, episodes.drop(columns="method"), pd.read_parquet(folder / "steps.parquet"))


@dataclass(frozen=True)
class EpisodeJob:
    """Everything one paired episode reads: the unit an `EpisodeExecutor` ships to a worker."""

    plan: FloorPlan
    """The episode's plan (`episode_plan`)."""
    seeds: EpisodeSeeds
    """Its environment and method streams; the only randomness the episode draws from."""
    decider: Decider
    """The method's decider, with any torch weights it holds (CPU)."""
    execution: str
    """'rule' or 'learned'."""
    world: WorldParams
    """World params slice."""
    horizons: HorizonParams
    """T_obs, T_pred, T_act."""
    experts: ExpertParams | None
    """Expert planner params (read by rule-based execution only; None for learned execution)."""
    steps: int
    """Simulator steps of the episode."""


def run_job(job: EpisodeJob) -> tuple[dict, pd.DataFrame]:
    """`run_episode` on one job (module-level, so workers unpickle it by reference)."""
    return run_episode(
        job.plan, job.seeds, job.decider, job.execution, job.world, job.horizons, job.experts, job.steps
    )


def evaluate_method(
    name: str,
    decider: Decider,
    execution: str,
    plans: tuple[FloorPlan, ...],
    world: WorldParams,
    horizons: HorizonParams,
    experts: ExpertParams | None,
    p: EvaluationParams,
    log: Callable[[str], None] | None = None,
    executor: EpisodeExecutor | None = None,
) -> MethodEvaluation:
    """Run every paired episode of one method.

    Args:
        experts: the expert planners' params; rule-based execution only (None for learned).
        executor: where the episodes run (`LocalExecutor` when None); the results do not depend on it.
    """
    if not plans:
        raise ValueError(f"{name}: no floor plan to evaluate on")
    jobs = [
        EpisodeJob(
            episode_plan(plans, seeds.index), seeds, decider, execution, world, horizons, experts, p.steps
        )
        for seeds in paired_seeds(p)
    ]

    def finished(i: int, result: tuple[dict, pd.DataFrame]) -> None:
        summary, job = result[0], jobs[i]
        if not np.isfinite([summary["rmse"], summary["nll"], summary["entropy"]]).all():
            raise RuntimeError(f"{name}: episode {job.seeds.index} produced non-finite metrics {summary}")
        if log is not None:
            log(
                f"{name}: episode {job.seeds.index + 1}/{p.episodes} on {job.plan.name}: "
                f"RMSE {summary['rmse']:.1f}, NLL {summary['nll']:.2f}, entropy {summary['entropy']:.2f}, "
                f"{summary['step_ms_median']:.2f} ms/step"
            )

    # Progress is logged per episode as it finishes (in completion order on Dask).
    results = (executor or LocalExecutor()).map(run_job, jobs, on_result=finished)
    return MethodEvaluation(
        name, pd.DataFrame([r for r, _ in results]), pd.concat([s for _, s in results], ignore_index=True)
    )
