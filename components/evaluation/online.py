"""Online VBLL under rule execution (ours; the paper's future work, issue 23).

Deployment, round r = 1..R: `episodes_per_round` rule-execution episodes on seeds of their own
(`deployment_seeds`, disjoint from the evaluation and demonstration seeds: the profile refuses equal roots),
choosing the expert every T_act steps with the heads after round r - 1 and the deployment rule
(`selectors.online.rule`, `weight`). After each decision the chosen expert's eq. (8) reward (bandit feedback,
nothing is branched, as a robot would have it) updates the episode's own copy of that head in closed form
(`rank_one_update`), and the episode's later decisions use it. The reward's window is the one the heads were
fitted on (`feedback_window`): the T_act steps the decision ran (the paper's labels), or, for heads fitted
on h-step counterfactual labels, the h steps of the chosen expert alone: the decision holds its expert for h
steps (the later decisions inside them keep it and learn nothing), so the observed reward is a draw of the
very label the head predicts (`branching.counterfactual_labels`: expert k driving all h steps) and no two
rewards share a step (`_EpisodeHeads`).
At the end of the round every episode's observations update the round's heads at once
(`VBLLHeads.updated`, the same conjugate posterior from the same prior), in (episode, decision) order: the
round's heads depend on neither the lockstep batches, the executor nor the order episodes ran in.

The last layer is conjugate, so no gradient step is taken: the posterior after round r is the offline
posterior times the likelihood of every reward observed so far (the noise variances and the standardization
stay as fitted offline). Each round's heads are plain VBLL heads: the pipeline evaluates them like VBLL-rule
(LCB with `evaluation.lam`) on the paired evaluation seeds.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from components.branching.branching import horizon_reward
from components.evaluation.deciders import obs_batch
from components.evaluation.rollout import (
    Decider,
    Decision,
    DecisionContext,
    EpisodeJob,
    EpisodeSeeds,
    Outcome,
    RolloutSetting,
    episode_plan,
    lockstep_batches,
    run_lockstep,
)
from components.executors import EpisodeExecutor, LocalExecutor
from components.models.policy import ExpertConditionedPolicy
from components.seeding import children
from components.selectors import rules
from components.selectors.registry import load_selector, save_selector
from components.selectors.vbll import VBLLHeads, rank_one_update
from components.world.grid import FloorPlan


def feedback_window(labels: str, counterfactual_label: str, counterfactual_horizon: int) -> int | None:
    """The window online feedback averages for heads fitted on `labels` (`run_online`'s `window`): the one
    their training labels averaged.

    Args:
        labels: the heads' labels, 'demonstration' (eq. (8) over the T_act steps the demonstrating expert
            ran) or 'counterfactual' (each expert branched: `selectors.counterfactual_label`'s window).
        counterfactual_label: 'short' (T_act steps) or 'long' (`counterfactual_horizon` steps).
        counterfactual_horizon: H, steps of a long label (`data.counterfactual_horizon`).

    Returns:
        None for a T_act window, else H.
    """
    if labels not in ("demonstration", "counterfactual"):
        raise ValueError(f"labels must be 'demonstration' or 'counterfactual', got {labels!r}")
    if labels == "counterfactual" and counterfactual_label == "long":
        return int(counterfactual_horizon)
    return None


def deployment_seeds(seed: int, round_: int, n: int) -> list[EpisodeSeeds]:
    """The n episodes of deployment round `round_` (1-based): (environment, method) streams under
    `SeedSequence(seed, spawn_key=(round_,))`, so the rounds never share a world and episode i of a round does
    not depend on how many episodes the round runs (as `rollout.paired_seeds`)."""
    if round_ < 1 or n < 1:
        raise ValueError(f"need round >= 1 and n >= 1, got round {round_}, n {n}")
    root = np.random.SeedSequence(seed, spawn_key=(round_,))
    out = []
    for i, ss in enumerate(children(root, n)):
        env, method = children(ss, 2)
        out.append(EpisodeSeeds(i, env, method))
    return out


@dataclass(frozen=True)
class Observations:
    """Bandit feedback: one row per deployment decision (the chosen expert and its eq. (8) reward)."""

    episode: np.ndarray
    """(N,) deployment episode index within its round."""
    decision: np.ndarray
    """(N,) decision index within the episode (0, 1, ...)."""
    k: np.ndarray
    """(N,) chosen expert."""
    reward: np.ndarray
    """(N,) eq. (8) reward over the decision's feedback window (the T_act steps it ran, or the h steps it held
    its expert: `_EpisodeHeads`), nats."""
    phi: np.ndarray
    """(N, D) frozen encoder features at the decision."""

    @classmethod
    def empty(cls, d: int) -> Observations:
        """No observation, features of dimension d."""
        ints = np.zeros(0, dtype=np.int64)
        return cls(ints, ints, ints, np.zeros(0), np.zeros((0, d), dtype=np.float32))

    @classmethod
    def concat(cls, parts: Sequence[Observations]) -> Observations:
        """All rows, sorted by (episode, decision): the canonical order of a round's update."""
        if not parts:
            raise ValueError("concat needs at least one Observations")
        cat = {f: np.concatenate([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__}
        order = np.lexsort((cat["decision"], cat["episode"]))
        return cls(**{f: v[order] for f, v in cat.items()})

    def __len__(self) -> int:
        return len(self.k)


class _EpisodeHeads:
    """One deployment episode's own posterior: the round's heads, updated after each of its decisions.

    `window` None: a decision's reward is eq. (8) over the T_act steps it ran (fewer at the episode's end),
    learned as soon as they have run. `window` h: a learning decision holds its expert for h steps (`held`:
    the decisions that start inside them keep it and are not learned), and eq. (8) over those h steps, all
    driven by that expert, is learned once they have run: a bandit draw of the h-step counterfactual label
    the heads were fitted on (an earlier version learned every decision on the h steps that followed it,
    whichever experts the later decisions chose: a label the heads do not predict, on overlapping windows). A
    window the episode's end cuts short is never learned.
    """

    def __init__(self, heads: VBLLHeads, window: int | None = None) -> None:
        self.std = heads.standardizer
        self.mu = heads.mu.astype(np.float64).copy()
        self.Sigma = heads.Sigma.astype(np.float64).copy()
        self.sigma_eta2 = heads.sigma_eta2.astype(np.float64)
        self.window = window
        self.rows: list[tuple[int, int, float, np.ndarray]] = []
        self.pending: tuple[np.ndarray, int] | None = None
        self.decisions = 0
        self.open: tuple[int, np.ndarray, int, list[np.ndarray]] | None = None
        """The learning decision whose window is running: (decision index, phi, k, the NLLs since)."""

    @property
    def held(self) -> int | None:
        """The expert a running window holds (`window` h), else None: the next decision is free."""
        return None if self.open is None else self.open[2]

    def scores(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For one context ``phi (D,)``: eq. (14)'s mean and the epistemic std sqrt(phi_s^T Sigma_k phi_s),
        ``(1, K)`` nats each, in float64 row by row (so an episode's scores do not depend on its batch).

        The deployment rules use the epistemic width, not eq. (15)'s predictive std: the noise variance
        sigma_eta,k^2 is fitted per head and never shrinks with data, so an optimistic rule on the predictive
        std would prefer the noisiest head for good, and a draw from the predictive is not a posterior draw.
        With it, 'ucb' is LinUCB and 'ts' draws phi^T beta_k from the posterior (Thompson sampling) [R].
        """
        phi_s = self.std.features(phi[None, :])[0].astype(np.float64)
        mean_s = self.mu @ phi_s
        var_s = np.einsum("d,kde,e->k", phi_s, self.Sigma, phi_s)
        return self.std.to_reward_units(mean_s[None, :], np.sqrt(np.maximum(var_s, 0.0))[None, :])

    def learn(self, nll_t: np.ndarray) -> None:
        """The pending decision's outcome, eq. (2) NLL of each step it ran: every decision whose reward is
        now known updates its head (`_update`), in decision order (class docstring)."""
        if self.pending is None:
            raise RuntimeError("an outcome arrived for an episode with no pending decision")
        (phi, k), index = self.pending, self.decisions
        self.pending, self.decisions = None, self.decisions + 1
        if self.window is None:
            self._update(index, phi, k, horizon_reward(nll_t, len(nll_t)))
            return
        if self.open is None:
            self.open = (index, phi, k, [])
        elif k != self.open[2]:
            raise RuntimeError(f"decision {index} chose expert {k} inside a window held by {self.open[2]}")
        seen = self.open[3]
        seen.append(nll_t)
        if sum(len(x) for x in seen) >= self.window:
            start, phi0, k0, _ = self.open
            self.open = None
            self._update(start, phi0, k0, horizon_reward(np.concatenate(seen), self.window))

    def _update(self, index: int, phi: np.ndarray, k: int, reward: float) -> None:
        """One decision's reward: update the chosen head in closed form (`rank_one_update`); keep the row."""
        phi_s = self.std.features(phi[None, :])[0].astype(np.float64)
        r_s = float(self.std.rewards(np.array([reward]), np.array([k]))[0])
        self.mu[k], self.Sigma[k] = rank_one_update(self.mu[k], self.Sigma[k], phi_s, r_s, self.sigma_eta2[k])
        self.rows.append((index, k, reward, phi))


class OnlineVBLLDecider(Decider):
    """Deployment decider: LCB / UCB / Thompson on each episode's own posterior (its epistemic width,
    `_EpisodeHeads.scores`), updated from its outcomes.

    What it learns is kept per episode (`DecisionContext.episode`), as `rollout.Decider` requires, so a
    lockstep batch decides as its episodes would alone; `take_observations` hands a finished episode's rows
    back (and forgets them), which is how they leave a Dask worker (`deploy_batch`).

    Args:
        heads: the heads at the start of the round (the prior of every episode).
        policy: the conditioned checkpoint, for its frozen encoder features phi_W(o).
        rule: 'lcb', 'ucb' or 'ts'.
        weight: lambda of 'lcb' / 'ucb'.
        window: the steps a decision's reward averages over (`_EpisodeHeads`): None = the T_act steps it ran;
            h = the h steps it holds its expert for.
    """

    def __init__(
        self,
        heads: VBLLHeads,
        policy: ExpertConditionedPolicy,
        rule: str,
        weight: float,
        window: int | None = None,
    ) -> None:
        if rule not in ("lcb", "ucb", "ts"):
            raise ValueError(f"online rule must be 'lcb', 'ucb' or 'ts', got {rule!r}")
        if window is not None and (isinstance(window, bool) or not isinstance(window, int) or window < 1):
            raise ValueError(f"online feedback window must be None or an int >= 1, got {window!r}")
        self.heads, self.policy, self.rule, self.weight = heads, policy, rule, weight
        self.window = window
        self._episodes: dict[int, _EpisodeHeads] = {}

    def decide_batch(self, contexts: Sequence[DecisionContext]) -> list[Decision]:
        """Encode the batch once; each episode scores and chooses with its own posterior and stream."""
        with torch.inference_mode():
            phi = self.policy.features(obs_batch([c.obs for c in contexts], self.policy.device))
        phi = phi.detach().cpu().numpy().astype(np.float32)
        out = []
        for b, c in enumerate(contexts):
            state = self._episodes.setdefault(c.episode, _EpisodeHeads(self.heads, self.window))
            mean, std = state.scores(phi[b])
            k = state.held
            if k is None:
                k = int(rules.select(self.rule, mean, std, self.weight, c.rng)[0])
            state.pending = (phi[b].copy(), k)
            out.append(Decision(k, None, bool(rules.greedy_changed(mean, np.array([k]))[0])))
        return out

    def observe(self, outcomes: Sequence[Outcome]) -> None:
        """Each outcome's steps go to its own episode's posterior (`_EpisodeHeads.learn`)."""
        for o in outcomes:
            self._episodes[o.context.episode].learn(o.nll_t)

    def take_observations(self, episodes: Sequence[int]) -> Observations:
        """The rows of `episodes` (their decisions in order), removed from the decider."""
        parts = []
        for e in episodes:
            state = self._episodes.pop(e, None)
            if state is None or not state.rows:
                continue
            decision, k, reward, phi = zip(*state.rows, strict=True)
            parts.append(
                Observations(
                    np.full(len(k), e, dtype=np.int64),
                    np.array(decision, dtype=np.int64),
                    np.array(k, dtype=np.int64),
                    np.array(reward, dtype=np.float64),
                    np.stack(phi).astype(np.float32),
                )
            )
        return Observations.concat(parts) if parts else Observations.empty(self.heads.d)


def deploy_batch(jobs: list[EpisodeJob]) -> tuple[list[tuple[dict, pd.DataFrame]], Observations]:
    """One lockstep batch of deployment episodes and the observations its decider gathered (module level, so
    an executor can ship it to a Dask worker by reference)."""
    results = run_lockstep(jobs)
    decider = jobs[0].decider
    if not isinstance(decider, OnlineVBLLDecider):
        raise TypeError(f"deploy_batch needs an OnlineVBLLDecider, got {type(decider).__name__}")
    return results, decider.take_observations([j.seeds.index for j in jobs])


@dataclass(frozen=True)
class OnlineRun:
    """The learning state of online VBLL: the heads after every round and what each round observed."""

    KIND = "online_vbll"

    heads: tuple[VBLLHeads, ...]
    """Round 0 (the offline heads) to round R."""
    observations: pd.DataFrame
    """One row per deployment decision: round, episode, decision, k, reward (features in `features`)."""
    features: np.ndarray
    """(N, D) the features of `observations`' rows, in its order."""
    deployments: pd.DataFrame
    """One row per deployment episode: round, episode, plan, nll, rmse, entropy, selected shares."""

    def __post_init__(self) -> None:
        if not self.heads:
            raise ValueError("an online run holds at least the offline heads (round 0)")
        if len(self.features) != len(self.observations):
            raise ValueError(f"{len(self.features)} feature rows for {len(self.observations)} observations")

    @property
    def rounds(self) -> int:
        """R: the deployment rounds run."""
        return len(self.heads) - 1

    @property
    def selector(self) -> VBLLHeads:
        """The heads after the last round (what Online-VBLL-rule evaluates)."""
        return self.heads[-1]

    def save(self, folder: Path) -> None:
        """`round_<r>/` selector folders, `observations.parquet`, `features.npy`, `deployments.parquet`."""
        for r, h in enumerate(self.heads):
            save_selector(h, folder / f"round_{r}")
        self.observations.to_parquet(folder / "observations.parquet", index=False)
        np.save(folder / "features.npy", self.features)
        self.deployments.to_parquet(folder / "deployments.parquet", index=False)
        (folder / "online.json").write_text(json.dumps({"rounds": self.rounds}))

    @classmethod
    def load(cls, folder: Path) -> OnlineRun:
        """Rebuild from the folder alone."""
        rounds = json.loads((folder / "online.json").read_text())["rounds"]
        heads = tuple(load_selector(folder / f"round_{r}") for r in range(rounds + 1))
        if not all(isinstance(h, VBLLHeads) for h in heads):
            raise ValueError(f"{folder}: every round must hold VBLL heads")
        return cls(
            heads,
            pd.read_parquet(folder / "observations.parquet"),
            np.load(folder / "features.npy"),
            pd.read_parquet(folder / "deployments.parquet"),
        )


DEPLOYMENT_COLUMNS = ("episode", "plan", "nll", "rmse", "entropy", "rule_changed_share")


def run_online(
    heads: VBLLHeads,
    policy: ExpertConditionedPolicy,
    plans: tuple[FloorPlan, ...],
    setting: RolloutSetting,
    *,
    rounds: int,
    episodes_per_round: int,
    rule: str,
    weight: float,
    seed: int,
    steps: int,
    lockstep: int,
    window: int | None = None,
    executor: EpisodeExecutor | None = None,
    log: Callable[[str], None] | None = None,
) -> OnlineRun:
    """Deploy and update for `rounds` rounds (module docstring).

    Args:
        heads: the offline VBLL heads (round 0).
        policy: the conditioned checkpoint (its encoder gives phi_W(o)).
        plans: the plans deployment episodes cycle through (the training plans).
        setting: world, horizons and the expert planners' params (rule execution).
        rounds, episodes_per_round, rule, weight, seed: `selectors.online`.
        steps: simulator steps per deployment episode (`evaluation.steps`).
        lockstep: episodes advanced together (`evaluation.lockstep`; the heads do not depend on it).
        window: the steps each decision's reward averages (`_EpisodeHeads`; None: its own T_act steps, the
            window of the paper's demonstration labels; h: the window of heads fitted on h-step labels, each
            learning decision holding its expert for it).
    """
    if setting.experts is None:
        raise ValueError("online VBLL deploys under rule execution: the setting needs the experts params")
    if not plans:
        raise ValueError("online VBLL needs at least one plan to deploy on")
    out_heads = [heads]
    obs_frames, feature_parts, deployment_rows = [], [], []
    for r in range(1, rounds + 1):
        decider = OnlineVBLLDecider(out_heads[-1], policy, rule, weight, window)
        jobs = [
            EpisodeJob(
                episode_plan(plans, s.index),
                s,
                decider,
                "rule",
                setting.world,
                setting.horizons,
                setting.experts,
                steps,
            )
            for s in deployment_seeds(seed, r, episodes_per_round)
        ]
        batches = lockstep_batches(jobs, lockstep)
        done = (executor or LocalExecutor()).map(deploy_batch, batches)
        seen = Observations.concat([o for _, o in done])
        out_heads.append(out_heads[-1].updated(seen.phi, seen.reward, seen.k))
        obs_frames.append(
            pd.DataFrame(
                {
                    "round": r,
                    "episode": seen.episode,
                    "decision": seen.decision,
                    "k": seen.k,
                    "reward": seen.reward,
                }
            )
        )
        feature_parts.append(seen.phi)
        for results, _ in done:
            for summary, _ in results:
                row = {"round": r, **{c: summary[c] for c in DEPLOYMENT_COLUMNS}}
                row.update({c: v for c, v in summary.items() if c.startswith("selected_")})
                deployment_rows.append(row)
        if log is not None:
            nll = np.mean([row["nll"] for row in deployment_rows if row["round"] == r])
            log(f"online VBLL round {r}/{rounds}: {len(seen)} decisions, deployment NLL {nll:.2f}")
    return OnlineRun(
        tuple(out_heads),
        pd.concat(obs_frames, ignore_index=True),
        np.concatenate(feature_parts).astype(np.float32),
        pd.DataFrame(deployment_rows),
    )
