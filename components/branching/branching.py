"""Counterfactual branching [R] (DESIGN.md section 7): every expert's future from one simulator state.

From the state of a `TrackingEnv` at step t, a branch copies the simulator (`TrackingEnv.clone`: robot,
targets, beliefs, seen mask, visits, observation history and both random streams, sharing the static plan
arrays) and the expert (`Expert.clone`: goal, path, timers, random stream, sharing the per-plan maps), lets
that expert drive the copy for H steps, and scores eq. (8) `eq:reward_target` over the H states reached,

    r_k(t, H) = -(1/H) sum_{s=t+1}^{t+H} NLL_s        (NLL_s of eq. (2) `eq:nll_aggregate`).

Target motion and sensor noise are drawn from copies of the episode's own streams, which draw a fixed
number of variates per step whatever the robot does, so every branch from one state sees the same target
trajectories and the same measurement noise: rewards of different experts differ only by what the experts
do. The original simulator and expert are never touched, and a branch of expert k equals continuing the
original with expert k (tests/components/branching/test_branching.py).

That future is the episode's own: a branch knows the target motion and noise that will happen. With a
`future_seed` the branch draws both from other streams (`TrackingEnv.clone(future_seed)`), a future a
controller could expect without knowing the episode's draws; branches with one seed again share it.
A branch also knows where every target truly is; with `targets` it starts from other targets instead, e.g.
ones drawn from what the robot knows (`belief_targets`: its beliefs, detections and views).

Its own floor, above the experts and below the data (`components/` imports only downward): it reads the
world and the experts, and both the demonstrations and the evaluation build on it.

Uses:
- `takeover_experts` + `counterfactual_rewards`: counterfactual labels of demonstration states
  (`components/data/collect.py`), every expert's reward from the same state.
- `evaluation/oracle.py::OracleDecider`, the Oracle-rule row (ours, not the paper's): at every decision
  branch every expert's planner for H steps and execute the best for T_act steps.
- `evaluation/diagnostics.py::CounterfactualProbe`: counterfactual labels of evaluation states.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from components.experts.experts import EXPERT_NAMES, Expert, make_expert
from components.tracking.metrics import step_nlls
from components.tracking.rewards import reward_labels
from components.world.env import EnvTrace, TrackingEnv, stack_snapshots
from params.experts import ExpertParams
from params.world import WorldParams

__all__ = [
    "Branch",
    "belief_future_rewards",
    "belief_targets",
    "branch",
    "branch_experts",
    "counterfactual_labels",
    "counterfactual_rewards",
    "horizon_reward",
    "takeover_experts",
]


@dataclass(frozen=True)
class Branch:
    """One expert's H-step future from a simulator state (the state itself is not included)."""

    k: int
    """The expert that drove the branch."""
    actions: np.ndarray
    """(H, 2) (v px/s, omega rad/s) the expert took, one per step."""
    trace: EnvTrace
    """The H states reached, steps t+1 .. t+H."""
    nll_t: np.ndarray
    """(H,) eq. (2) NLL of each reached state, nats."""

    @property
    def H(self) -> int:
        """Steps in the branch."""
        return len(self.nll_t)

    def reward(self, h: int | None = None) -> float:
        """Eq. (8) over the first h steps of the branch (all H when None), nats."""
        return horizon_reward(self.nll_t, self.H if h is None else h)


def horizon_reward(nll_t: np.ndarray, h: int) -> float:
    """Eq. (8) `eq:reward_target` over the first h of the states reached: -(1/h) sum_{s=1}^{h} nll_t[s-1].

    Args:
        nll_t: (H,) NLL of the states t+1 .. t+H, nats.
        h: window, 1 <= h <= H.

    Returns:
        The reward, nats.

    Raises:
        ValueError: if h is outside 1..H.
    """
    nll_t = np.asarray(nll_t, dtype=np.float64)
    if nll_t.ndim != 1 or isinstance(h, bool) or not 1 <= h <= len(nll_t):
        raise ValueError(f"need nll_t (H,) and 1 <= h <= H = {len(nll_t)}, got h = {h!r}")
    # reward_labels indexes states from the current one (t), which eq. (8) does not count: NaN marks it.
    return float(reward_labels(np.concatenate([[np.nan], nll_t[:h]]), h)[0])


def branch(
    env: TrackingEnv,
    expert: Expert,
    H: int,
    future_seed: int | None = None,
    targets: tuple[np.ndarray, np.ndarray] | None = None,
) -> Branch:
    """Run a copy of `expert` on a copy of `env` for H steps; neither original changes.

    Args:
        env: the simulator at step t.
        expert: the expert whose future is wanted, in its current state (bound to `env` or not).
        H: steps to run, >= 1.
        future_seed: None: the episode's own target motion and sensor noise; an int: those of
            `TrackingEnv.clone(future_seed)`.
        targets: None: the true targets; (x_true, exist): these instead (`TrackingEnv.clone`).

    Returns:
        The branch: actions, the H states reached and their NLL.

    Raises:
        ValueError: if H < 1.
    """
    if isinstance(H, bool) or not isinstance(H, int | np.integer) or H < 1:
        raise ValueError(f"branch horizon H must be a positive int, got {H!r}")
    sim = env.clone(future_seed, targets)
    driver = expert.clone(env, sim)
    metrics = env.world.metrics
    actions, snapshots = [], []
    for _ in range(int(H)):
        action = np.asarray(driver.act(sim), dtype=np.float64)
        sim.step(action)
        actions.append(action)
        snapshots.append(sim.snapshot())
    trace = stack_snapshots(snapshots)
    # The H states scored in one pass (equal to scoring each step as it is reached, and cheaper).
    nll = step_nlls(trace.mu, trace.Sigma, trace.x_true, trace.exist, p=metrics)
    return Branch(int(expert.k), np.stack(actions), trace, nll)


def branch_experts(
    env: TrackingEnv,
    experts: Sequence[Expert],
    H: int,
    future_seed: int | None = None,
    targets: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Branch]:
    """`branch` of every expert from the same state, in the order given, all with one future.

    Args:
        env: the simulator at step t.
        experts: one expert per k, e.g. the K planners of a rule-based rollout.
        H: steps per branch.
        future_seed: None: the episode's own future; an int: one other future, shared by every branch.
        targets: None: the true targets; (x_true, exist): these, for every branch.

    Returns:
        One Branch per expert.
    """
    if not experts:
        raise ValueError("branch_experts needs at least one expert")
    return [branch(env, x, H, future_seed, targets) for x in experts]


def counterfactual_rewards(
    env: TrackingEnv, experts: Sequence[Expert], horizons: Sequence[int]
) -> np.ndarray:
    """Every expert's eq. (8) reward from the current state, for several windows of one branch each.

    Each expert is branched once for max(horizons) steps; the reward of window h averages its first h
    steps (a shorter branch would run exactly those steps, the branches being deterministic).

    Args:
        env: the simulator at step t.
        experts: one expert per k.
        horizons: windows h >= 1, e.g. (T_act, H).

    Returns:
        (K, len(horizons)) rewards, nats.
    """
    return counterfactual_labels(env, experts, horizons, 0)[0]


def counterfactual_labels(
    env: TrackingEnv, experts: Sequence[Expert], horizons: Sequence[int], n_actions: int
) -> tuple[np.ndarray, np.ndarray]:
    """`counterfactual_rewards` and, from the same branches, each expert's first `n_actions` actions.

    Each expert is branched once for max(horizons + [n_actions]) steps: the rewards are those of
    `counterfactual_rewards` (a window averages the first h steps of a deterministic branch, however long).

    Args:
        env: the simulator at step t.
        experts: one expert per k.
        horizons: windows h >= 1, e.g. (T_act, H).
        n_actions: actions kept per expert, >= 0 (e.g. T_pred: a training sample's action sequence).

    Returns:
        rewards (K, len(horizons)) nats, and actions (K, n_actions, 2) (v px/s, omega rad/s) float64.
    """
    horizons = [int(h) for h in horizons]
    if not horizons or min(horizons) < 1:
        raise ValueError(f"horizons must be positive ints, got {horizons}")
    if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer) or n_actions < 0:
        raise ValueError(f"n_actions must be an int >= 0, got {n_actions!r}")
    branches = branch_experts(env, experts, max([*horizons, int(n_actions)]))
    rewards = np.array([[b.reward(h) for h in horizons] for b in branches])
    actions = np.stack([b.actions[: int(n_actions)] for b in branches]).reshape(
        len(branches), int(n_actions), 2
    )
    return rewards, actions


def takeover_experts(
    env: TrackingEnv, driver: Expert, p: ExpertParams, world: WorldParams, n_experts: int = len(EXPERT_NAMES)
) -> list[Expert]:
    """The experts whose branches label a demonstration state: the driver as it is, the others taking over.

    Expert `driver.k` is the demonstrator in its current state (its branch continues the demonstration,
    so its short-window reward is the recorded eq. (8) label). Every other expert is new and takes control
    at this step [MD] (no goal, path or timers yet), drawing from a copy of the driver's random stream so
    that the labels need no stream of their own.

    Args:
        env: the demonstration's simulator at step t (the driver is bound to it).
        driver: the demonstrating expert.
        p: expert parameters.
        world: world parameters.
        n_experts: K.

    Returns:
        K experts indexed by k; the driver itself at index driver.k (`branch` copies it).
    """
    out = []
    for k in range(n_experts):
        if k == driver.k:
            out.append(driver)
            continue
        x = make_expert(k, p, world, copy.deepcopy(driver.rng))
        x.reset(env)
        out.append(x)
    return out


BELIEF_DRAWS = 32
"""Gaussian draws per remembered target before the free cell centre nearest its mean stands in."""


def belief_targets(env: TrackingEnv, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Targets drawn from what the robot knows (ours): a world a selector could imagine without the truth.

    The robot knows its beliefs N(mu_j, Sigma_j), which slots it has ever detected, the cells it has ever
    seen, and the count rule (`world.targets`). So: the count is uniform over n_min .. n_max, at least one
    past the highest slot ever detected (slots fill from 0, so a detected slot j means n > j); a slot ever
    detected is drawn from its belief, keeping the first of `BELIEF_DRAWS` draws that lands on a free cell
    (the belief mean's nearest free cell centre when none does); a slot never detected is drawn uniformly
    from the cell centres with the spawn clearance that were never seen (the targets move about a pixel a
    step, so one in a seen cell would have been detected: an approximation), or outside the current view
    when every such cell has been seen. Not the true posterior over targets, which would weigh every past
    view; the spawn's pairwise and robot distances are not imposed.

    Args:
        env: the simulator at a decision (read only: beliefs, detections, `seen`, `fov`, the plan).
        rng: the stream to draw from.

    Returns:
        x_true (J, 2) px (NaN where a slot does not exist) and exist (J,) bool, for `TrackingEnv.clone`.
    """
    p = env.world.targets
    known = env.last_detect_t >= 0
    lowest = max(p.n_min, int(np.flatnonzero(known).max()) + 1 if known.any() else 0)
    n = int(rng.integers(lowest, p.n_max + 1))
    exist = np.arange(env.J) < n
    x_true = np.full((env.J, 2), np.nan)
    free = env.plan.free
    H, W = free.shape
    spawnable = env.clearance >= p.clearance_px
    unseen = np.flatnonzero(spawnable & ~env.seen)
    cells = unseen if unseen.size else np.flatnonzero(spawnable & ~env.fov)
    if cells.size == 0:
        cells = np.flatnonzero(spawnable)
    for j in range(n):
        if known[j]:
            draws = rng.multivariate_normal(env.mu[j], env.Sigma[j], size=BELIEF_DRAWS)
            col, row = np.floor(draws[:, 0]).astype(np.int64), np.floor(draws[:, 1]).astype(np.int64)
            inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
            ok = inside & free[np.clip(row, 0, H - 1), np.clip(col, 0, W - 1)]
            x_true[j] = draws[np.argmax(ok)] if ok.any() else _nearest_free_centre(free, env.mu[j])
        else:
            row, col = divmod(int(cells[rng.integers(cells.size)]), W)
            x_true[j] = (col + 0.5, row + 0.5)
    return x_true, exist


def belief_future_rewards(
    env: TrackingEnv, experts: Sequence[Expert], horizon: int, seeds: Sequence[int]
) -> np.ndarray:
    """Every expert's mean eq. (8) reward over other futures from targets the robot imagines (ours).

    The score of the model-predictive selector, `OracleDecider(futures=M, knows='belief')`, as a label: for
    each seed one future (`TrackingEnv.clone(seed)`: target motion and sensor noise) started from targets
    drawn by `belief_targets` from the third child of that seed (its first two are the future's own streams),
    shared by every expert; each expert's H-step reward averaged over the futures in seed order. Reads no
    true target position, and no draw of the episode's own future.

    Args:
        env: the simulator at step t.
        experts: one expert per k, in their current states (`branch` copies them).
        horizon: steps per branch, >= 1.
        seeds: the futures' seeds, at least one.

    Returns:
        (K,) mean reward per expert, nats.
    """
    if len(seeds) == 0:
        raise ValueError("belief_future_rewards needs at least one future seed")
    per_future = []
    for s in seeds:
        stream = np.random.default_rng(np.random.SeedSequence(int(s)).spawn(3)[2])
        targets = belief_targets(env, stream)
        per_future.append([b.reward() for b in branch_experts(env, experts, horizon, int(s), targets)])
    return np.mean(per_future, axis=0)


def _nearest_free_centre(free: np.ndarray, xy: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(free)
    i = int(np.argmin((cols + 0.5 - xy[0]) ** 2 + (rows + 0.5 - xy[1]) ** 2))
    return np.array([cols[i] + 0.5, rows[i] + 0.5])
