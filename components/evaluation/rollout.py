"""Receding-horizon closed loop, Algorithm 1 `alg:inference`, for every method of the registry.

Every T_act steps: observe the T_obs history (s1), choose an expert k (s2), generate T_pred actions with
the diffusion policy or let expert k's planner act (s3), execute T_act steps (s4); the Kalman beliefs are
updated inside the environment at every step.

Paired protocol: episode i of every method uses the same environment seed stream (same plan, target
spawns and target motion noise); only the method's own draws (denoising noise, random expert choice,
Thompson samples, the experts' planners) come from a second stream, also the same for every method.

One verb: the rollout drives every method the same way, `decider.decide_batch(contexts)` with one
`DecisionContext` per live episode (its observation, its method stream, a read-only view of its simulator
and planners), then `decider.observe(outcomes)` once those decisions have run (`Decider`). It never asks
what kind of decider it holds.

Lockstep: a method's episodes advance together, `EvaluationParams.lockstep` at a time: every live episode
observes, one `decide_batch` call decides for all of them (one encoder pass, one selector call, one sampler
run on the batch), and each executes its own T_act steps. Each episode keeps its own streams and the
networks' inference paths are batch-invariant (`components/models/batch_invariant.py`), so the episode and
step tables equal the per-episode loop's exactly; only the timing columns change (`TIMING_COLUMNS`).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from components.branching.branching import (
    Branch,
    belief_targets,
    branch_experts,
    counterfactual_rewards,
    horizon_reward,
)
from components.executors import EpisodeError, EpisodeExecutor, LocalExecutor
from components.experts.experts import EXPERT_NAMES, Expert, K, make_expert
from components.seeding import children
from components.tracking.metrics import episode_metrics, step_nlls
from components.world.env import EnvSnapshot, EnvTrace, TrackingEnv, stack_snapshots
from components.world.grid import FloorPlan
from components.world.observation import Observation
from params.evaluation import EvaluationParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.world import MetricParams, WorldParams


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


class SimulatorView:
    """Read-only access to one episode's simulator and its K planners at a re-planning step.

    A decider may branch from them and nothing else: `branches` and `counterfactual_rewards` run copies of
    both (`components/branching/branching.py`), so the episode goes on exactly as if nobody had looked.
    Learned execution builds no planners, so its view has none (`n_planners` 0) and cannot branch.

    Args:
        env: the episode's simulator at the re-planning step.
        planners: its K expert planners, index k (empty under learned execution).
    """

    def __init__(self, env: TrackingEnv, planners: Sequence[Expert]) -> None:
        self._env, self._planners = env, tuple(planners)

    @property
    def n_planners(self) -> int:
        """K under rule-based execution, 0 under learned execution."""
        return len(self._planners)

    def branches(
        self, H: int, future_seed: int | None = None, targets: tuple[np.ndarray, np.ndarray] | None = None
    ) -> list[Branch]:
        """Every planner's H-step future from the current state, index k (`branch_experts`): the episode's
        own future, or with `future_seed` one other future shared by every planner; from the true targets,
        or from `targets` (`belief_targets`)."""
        return branch_experts(self._env, self._planners, H, future_seed, targets)

    def belief_targets(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Targets drawn from what the robot knows at this step (`branching.belief_targets`)."""
        return belief_targets(self._env, rng)

    def counterfactual_rewards(self, windows: Sequence[int]) -> np.ndarray:
        """(K, W) every planner's eq. (8) reward over each window, nats (`counterfactual_rewards`)."""
        return counterfactual_rewards(self._env, self._planners, windows)


@dataclass(frozen=True)
class DecisionContext:
    """What a decider is given for one episode at a re-planning step (the input of steps s2-s3)."""

    episode: int
    """The paired episode's index (it names errors; a decision must not depend on it)."""
    obs: Observation
    """The T_obs history (step s1)."""
    rng: np.random.Generator
    """The episode's method stream: choosers, Thompson draws, denoising seeds."""
    simulator: SimulatorView
    """Its simulator and planners, to branch from (Oracle-rule, the counterfactual probe)."""


@dataclass(frozen=True)
class Outcome:
    """What followed one episode's decision: the T_act steps it ran (fewer at the episode's end)."""

    context: DecisionContext
    """The context the decision was made in."""
    decision: Decision
    """The decision that ran."""
    reached: tuple[EnvSnapshot, ...]
    """The states those steps reached, t+1 .. t+n, in order."""
    metrics: MetricParams
    """The world's metric params, which score the reached states."""

    @property
    def trace(self) -> EnvTrace:
        """The reached states stacked on a leading time axis of length n."""
        return stack_snapshots(list(self.reached))

    @property
    def nll_t(self) -> np.ndarray:
        """(n,) eq. (2) NLL of each reached state, nats (the step table's `nll` of those steps)."""
        t = self.trace
        return step_nlls(t.mu, t.Sigma, t.x_true, t.exist, p=self.metrics)

    @property
    def reward(self) -> float:
        """Eq. (8) `eq:reward_target` over the n steps that ran, nats (the label a demonstration records)."""
        return horizon_reward(self.nll_t, len(self.reached))


class Decider(ABC):
    """A method's decisions at each re-planning step (steps s2-s3 of Algorithm 1), through one verb.

    At every decision window the rollout calls `decide_batch(contexts)` with one context per live episode of
    a lockstep batch (a batch of one in the per-episode loop); once those decisions have run their T_act
    steps it calls `observe(outcomes)`, one outcome per context in the same order. It calls nothing else
    and never asks what kind of decider it holds: what a decider needs comes through its contexts (the
    observation and method stream of every method; the simulator view of Oracle-rule and the probe).

    For every context, `decide_batch` must return what it would return for that context alone: a batch is a
    way to share one encoder pass and one sampler run, never a way for episodes to see one another.

    `observe` is where a decider that learns online (a later issue's online selectors) updates itself from
    the rewards it saw; the default does nothing, since every method here decides from models fitted before
    the evaluation. Such a decider must keep what it learns per episode (by `context.episode`) if its
    episodes are to stay independent of the batch and the order they run in.
    """

    @abstractmethod
    def decide_batch(self, contexts: Sequence[DecisionContext]) -> list[Decision]:
        """One decision per context, in order."""

    def observe(self, outcomes: Sequence[Outcome]) -> None:
        """Learn from the outcomes of the last `decide_batch` call (the default learns nothing)."""
        return None


class EpisodeDecider(Decider):
    """A decider that decides each episode on its own: subclasses implement `decide(context)`.

    `decide_batch` calls it once per context and names the episode of an error (as `EpisodeError`), where a
    batched decider's error names every episode of its batch. Oracle-rule and the counterfactual probe,
    which branch each episode's own simulator, are episode deciders.
    """

    @abstractmethod
    def decide(self, context: DecisionContext) -> Decision:
        """The decision for one episode."""

    def decide_batch(self, contexts: Sequence[DecisionContext]) -> list[Decision]:
        """`decide` for every context, in order."""
        out = []
        for c in contexts:
            with _naming(f"episode {c.episode}"):
                out.append(self.decide(c))
        return out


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


def paired_seeds(p: EvaluationParams, n: int | None = None) -> list[EpisodeSeeds]:
    """Episode seed streams shared by every method: (environment, method) per episode.

    Episode i's streams depend only on `p.seed` and i, not on how many episodes are drawn, so a method
    run for 50 episodes and one run for 20 share their first 20 worlds.

    Args:
        n: episodes (`p.episodes` when None; rule-based methods pass `p.rule_episodes`).
    """
    out = []
    for i, ss in enumerate(children(np.random.SeedSequence(p.seed), p.episodes if n is None else n)):
        env, method = children(ss, 2)
        out.append(EpisodeSeeds(i, env, method))
    return out


def episode_plan(plans: tuple[FloorPlan, ...], i: int) -> FloorPlan:
    """Episodes cycle through the plans in order."""
    return plans[i % len(plans)]


@dataclass(frozen=True)
class EpisodeJob:
    """Everything one paired episode reads (an executor ships a lockstep batch of them to a worker)."""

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


class EpisodeRun:
    """One closed-loop episode of Algorithm 1 while it runs, advanced one decision window at a time.

    The per-episode loop (`run_episode`) and lockstep evaluation (`run_lockstep`) drive the same object:
    `observe()` (s1), a decision from outside (s2-s3), `execute(decision, decide_s)` (s4, T_act steps),
    until `done`; `result()` then gives the tables. Everything random comes from the episode's own seed
    streams, so a batch of episodes advanced together equals each advanced alone.

    Timing: `observe_s` is the last observation's rendering time; the caller passes the decision's own
    time (a lockstep batch's decision time is shared equally among its episodes). Each control step's
    inference time (`infer_ms` in the step table) is the acting time of that step (expert k's planner
    under rule execution, reading the generated action under learned execution) plus, on the step a
    decision is made, the observation and the decision.
    """

    def __init__(self, job: EpisodeJob) -> None:
        if job.execution not in ("rule", "learned"):
            raise ValueError(f"execution must be 'rule' or 'learned', got {job.execution!r}")
        if job.execution == "rule" and job.experts is None:
            raise ValueError("rule-based execution needs the experts params (its planners act)")
        self.job = job
        self.env = TrackingEnv(job.plan, job.world, job.horizons, job.seeds.env)
        # children, not SeedSequence.spawn: the same seeds give the same streams however often they are used.
        expert_seed, decide_seed = children(job.seeds.method, 2)
        expert_rngs = [np.random.default_rng(s) for s in children(expert_seed, K)]
        # Only rule-based execution runs the planners; building them costs inflated maps and OMPL set-up.
        self.planners = (
            [make_expert(k, job.experts, job.world, expert_rngs[k]) for k in range(K)]
            if job.execution == "rule"
            else []
        )
        for pl in self.planners:
            pl.reset(self.env)
        self.rng = np.random.default_rng(decide_seed)
        """The method's own stream: choosers, Thompson draws, denoising seeds."""
        self.simulator = SimulatorView(self.env, self.planners)
        """What a decider may read of this episode's simulator and planners."""
        self.t = 0
        self.observe_s = 0.0
        self._snapshots = []
        self._ks = np.full(job.steps, -1, dtype=np.int64)
        self._infer_ms = np.zeros(job.steps)
        self._decision_ms: list[float] = []
        self._changed: list[bool] = []

    @property
    def done(self) -> bool:
        """All steps taken."""
        return self.t >= self.job.steps

    def observe(self) -> Observation:
        """Step s1: the T_obs history at the current step (its rendering time in `observe_s`)."""
        t0 = time.perf_counter()
        obs = self.env.observation()
        self.observe_s = time.perf_counter() - t0
        return obs

    def context(self, obs: Observation) -> DecisionContext:
        """What the decider is given for this episode at the current step."""
        return DecisionContext(self.job.seeds.index, obs, self.rng, self.simulator)

    def execute(self, decision: Decision, decide_s: float) -> tuple[EnvSnapshot, ...]:
        """Step s4: run the decision for T_act steps (fewer at the episode's end).

        Args:
            decision: the method's decision for this episode.
            decide_s: seconds of the decision attributed to this episode (without the observation).

        Returns:
            The states those steps reached, in order.
        """
        job = self.job
        if job.execution == "learned" and decision.actions is None:
            raise RuntimeError("a learned method returned no actions")
        if job.execution == "rule" and decision.k is None:
            raise RuntimeError("a rule-based method returned no expert")
        if decision.rule_changed is not None:
            self._changed.append(decision.rule_changed)
        decided_ms = 1e3 * (self.observe_s + decide_s)
        self._decision_ms.append(decided_ms)
        self._infer_ms[self.t] += decided_ms
        start = len(self._snapshots)
        for j in range(min(job.horizons.T_act, job.steps - self.t)):
            ta = time.perf_counter()
            action = (
                self.planners[decision.k].act(self.env) if job.execution == "rule" else decision.actions[j]
            )
            self._infer_ms[self.t] += 1e3 * (time.perf_counter() - ta)
            self.env.step(np.asarray(action, dtype=np.float64))
            self._snapshots.append(self.env.snapshot())
            self._ks[self.t] = -1 if decision.k is None else decision.k
            self.t += 1
        return tuple(self._snapshots[start:])

    def result(self, lockstep_batch: int = 1) -> tuple[dict, pd.DataFrame]:
        """(summary, per_step) of the finished episode.

        Args:
            lockstep_batch: episodes that shared each decision call (recorded with the timings).

        Returns:
            episode metrics, selection shares and timings (mean, median and 95th percentile per control
            step and per decision, ms); one row per step with the robot pose, selected expert, step metrics,
            the step's inference time, the targets' truth and whether each was detected (figures and
            `world_fidelity`).
        """
        if not self.done:
            raise RuntimeError(f"episode {self.job.seeds.index} has run {self.t} of {self.job.steps} steps")
        job, world = self.job, self.job.world
        trace = stack_snapshots(self._snapshots)
        x_true, exist, poses = trace.x_true, trace.exist, trace.pose
        m = episode_metrics(
            trace.mu, trace.Sigma, x_true, exist, detected_mask=trace.detected, p=world.metrics
        )
        decided = self._ks[:: job.horizons.T_act]
        summary = {
            "episode": job.seeds.index,
            "seed": job.seeds.env_entropy,
            "plan": job.plan.name,
            "steps": job.steps,
            "n_targets": int(exist[0].sum()),
            "rmse": m["rmse"],
            "nll": m["nll"],
            "entropy": m["entropy"],
            "rmse_step_mean": m["rmse_step_mean"],
            "rmse_detected": m["rmse_detected"],
            "rmse_detected_step_mean": m["rmse_detected_step_mean"],
            "nll_detected": m["nll_detected"],
            "entropy_detected": m["entropy_detected"],
            "decisions": len(self._decision_ms),
            "rule_changed_share": float(np.mean(self._changed)) if self._changed else float("nan"),
            **timing_summary(self._infer_ms, np.asarray(self._decision_ms)),
            "lockstep_batch": lockstep_batch,
        }
        for k, name in enumerate(EXPERT_NAMES):
            summary[f"selected_{name}"] = (
                float(np.mean(decided == k)) if (decided >= 0).any() else float("nan")
            )
        per_step = pd.DataFrame(
            {
                "episode": job.seeds.index,
                "t": np.arange(1, job.steps + 1),
                "x": poses[:, 0],
                "y": poses[:, 1],
                "theta": poses[:, 2],
                "k": self._ks,
                "nll": m["nll_t"],
                "rmse": m["rmse_t"],
                "entropy": m["entropy_t"],
                "infer_ms": self._infer_ms,
            }
        )
        for j in range(self.env.J):
            per_step[f"target{j}_x"] = x_true[:, j, 0]
            per_step[f"target{j}_y"] = x_true[:, j, 1]
            per_step[f"target{j}_exists"] = exist[:, j]
            per_step[f"target{j}_detected"] = trace.detected[:, j]
        return summary, per_step


TIMING_COLUMNS = (
    "step_ms_mean",
    "step_ms_median",
    "step_ms_p95",
    "decision_ms_mean",
    "decision_ms_median",
    "decision_ms_p95",
    "lockstep_batch",
)
"""Episode-table columns that describe how fast and how an episode ran, not what happened in it."""
STEP_TIMING_COLUMNS = ("infer_ms",)
"""Step-table columns of the same kind."""


def timing_summary(step_ms: np.ndarray, decision_ms: np.ndarray) -> dict[str, float]:
    """Mean, median and 95th percentile of per-control-step and per-decision inference times, ms.

    The mean per control step (total inference time / steps, replanning bursts included) is the paper's
    Table IV figure; the median shows a typical step and the 95th percentile the bursts.
    """
    out = {}
    for name, x in (("step", step_ms), ("decision", decision_ms)):
        out[f"{name}_ms_mean"] = float(np.mean(x))
        out[f"{name}_ms_median"] = float(np.median(x))
        out[f"{name}_ms_p95"] = float(np.percentile(x, 95))
    return out


def _decide(decider: Decider, contexts: Sequence[DecisionContext]) -> list[Decision]:
    """The decider's one call for a decision window: a decision per context, the errors named.

    An error is re-raised as `EpisodeError` naming the context's episode, or every episode of the batch.
    """
    with _naming(_label([c.episode for c in contexts])):
        decisions = decider.decide_batch(contexts)
        if len(decisions) != len(contexts):
            raise RuntimeError(
                f"decide_batch returned {len(decisions)} decisions for {len(contexts)} episodes"
            )
    return decisions


def run_lockstep(jobs: Sequence[EpisodeJob]) -> list[tuple[dict, pd.DataFrame]]:
    """Episodes of one method advanced together: at each decision, one `decide_batch` call for all.

    Every job must use the same decider, execution and horizons (one method's episodes). The result of each
    episode equals `run_episode` on its job alone (tests/components/evaluation/test_lockstep.py); only the
    timing columns differ, since a batch's decision time is shared among its episodes.

    Raises:
        EpisodeError: naming the episode whose simulation or decision raised (or the batch's episodes when
            a batched decision or the decider's `observe` did), the original error as its `cause`.
    """
    if not jobs:
        return []
    first = jobs[0]
    for job in jobs[1:]:
        if (
            job.decider is not first.decider
            or job.execution != first.execution
            or job.horizons != first.horizons
        ):
            raise ValueError(
                "a lockstep batch must hold episodes of one method (decider, execution, horizons)"
            )
    runs = []
    for job in jobs:
        with _naming(f"episode {job.seeds.index}"):
            runs.append(EpisodeRun(job))
    while live := [r for r in runs if not r.done]:
        contexts = []
        for r in live:
            with _naming(f"episode {r.job.seeds.index}"):
                contexts.append(r.context(r.observe()))
        t0 = time.perf_counter()
        decisions = _decide(first.decider, contexts)
        share = (time.perf_counter() - t0) / len(live)
        outcomes = []
        for r, c, d in zip(live, contexts, decisions, strict=True):
            with _naming(f"episode {c.episode}"):
                outcomes.append(Outcome(c, d, r.execute(d, share), r.job.world.metrics))
        with _naming(_label([c.episode for c in contexts])):
            first.decider.observe(outcomes)
    return [r.result(len(jobs)) for r in runs]


def _label(indices: Sequence[int]) -> str:
    if len(indices) == 1:
        return f"episode {indices[0]}"
    return f"episodes {', '.join(map(str, indices))} (a lockstep decision)"


@contextmanager
def _naming(label: str) -> Iterator[None]:
    """Re-raise any error as `EpisodeError(label, error)`."""
    try:
        yield
    except EpisodeError:
        raise
    except Exception as err:
        raise EpisodeError(label, err) from err


@dataclass(frozen=True)
class RolloutSetting:
    """The params slices every closed-loop episode of a method reads besides its plan and seeds."""

    world: WorldParams
    """World params slice."""
    horizons: HorizonParams
    """T_obs, T_pred, T_act."""
    experts: ExpertParams | None = None
    """Expert planner params (read by rule-based execution only; None for learned execution)."""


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
    """One closed-loop episode of Algorithm 1 (the per-episode loop: a lockstep batch of one).

    Args:
        experts: the expert planners' params; read by rule-based execution only (None for learned).

    Returns:
        (summary, per_step) as `EpisodeRun.result`.
    """
    return run_lockstep([EpisodeJob(plan, seeds, decider, execution, world, horizons, experts, steps)])[0]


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


def lockstep_batches(jobs: Sequence[EpisodeJob], size: int) -> list[list[EpisodeJob]]:
    """Consecutive batches of at most `size` jobs (the last may be smaller), in episode order."""
    if size < 1:
        raise ValueError(f"lockstep batch size must be >= 1, got {size}")
    return [list(jobs[i : i + size]) for i in range(0, len(jobs), size)]


def evaluate_method(
    name: str,
    decider: Decider,
    execution: str,
    plans: tuple[FloorPlan, ...],
    setting: RolloutSetting,
    p: EvaluationParams,
    *,
    log: Callable[[str], None] | None = None,
    executor: EpisodeExecutor | None = None,
    episodes: int | None = None,
) -> MethodEvaluation:
    """Run every paired episode of one method, `p.lockstep` episodes at a time in lockstep.

    Args:
        setting: the world, horizons and (rule-based execution only) expert planners' params.
        episodes: how many of the paired episodes (`p.episodes` when None; the registry's
            `MethodSpec.episodes_field` names the method's own count).
        executor: where the batches run (`LocalExecutor` when None, one task per batch on Dask); the
            results do not depend on it, nor on the batch size (only the timing columns do).
    """
    if not plans:
        raise ValueError(f"{name}: no floor plan to evaluate on")
    world, horizons, experts = setting.world, setting.horizons, setting.experts
    jobs = [
        EpisodeJob(
            episode_plan(plans, seeds.index), seeds, decider, execution, world, horizons, experts, p.steps
        )
        for seeds in paired_seeds(p, episodes)
    ]
    batches = lockstep_batches(jobs, p.lockstep)

    def finished(i: int, results: list[tuple[dict, pd.DataFrame]]) -> None:
        for job, (summary, _) in zip(batches[i], results, strict=True):
            if not np.isfinite([summary["rmse"], summary["nll"], summary["entropy"]]).all():
                raise RuntimeError(f"{name}: episode {job.seeds.index} produced non-finite metrics {summary}")
            if log is not None:
                log(
                    f"{name}: episode {job.seeds.index + 1}/{len(jobs)} on {job.plan.name}: "
                    f"RMSE {summary['rmse']:.1f}, NLL {summary['nll']:.2f}, "
                    f"entropy {summary['entropy']:.2f}, {summary['step_ms_mean']:.2f} ms/step"
                )

    # Progress is logged per episode as its batch finishes (in completion order on Dask).
    results = [
        r
        for batch in (executor or LocalExecutor()).map(run_lockstep, batches, on_result=finished)
        for r in batch
    ]
    return MethodEvaluation(
        name, pd.DataFrame([r for r, _ in results]), pd.concat([s for _, s in results], ignore_index=True)
    )
