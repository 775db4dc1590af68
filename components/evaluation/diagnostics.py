"""Selector diagnostics against counterfactual labels (ours, not the paper's; DESIGN.md section 7).

At a state where every expert's eq. (8) reward r_k is known by branching (`components/branching/`), a
selector that picks k_hat (its mean/std scores and its Table I rule) is scored by

    regret      = mean over states of  max_k r_k - r_{k_hat}                       (nats, >= 0)
    accuracy    = share of states with r_{k_hat} = max_k r_k                       (ties count as correct)
    rank_corr   = mean over states with distinct r_k of the Spearman correlation of predicted and
                  counterfactual rewards across the K experts (the ranking selection acts on)
    rank_corr_pooled = Spearman over every (state, expert) pair (NaN for the MoE gate, whose scores are
                  probabilities)
    coverage_q  = share of (state, expert) pairs whose r_k lies in the central q predictive interval
                  mean +- z_{(1+q)/2} std (Gaussian predictive; selectors with a std only)

for each label window (T_act and the long H) and for two sets of states: held-out demonstration episodes
(`selectors.heldout_episodes`, never seen by any selector; the diffusion encoder did see them), and states of
Random-rule episodes on the paired evaluation seeds, probed every few decisions (`CounterfactualProbe`).
`distinct` is the share of states whose best expert is unique (on the others every choice is correct).

This module collects and scores; components/reports draws the calibration curve (`figures.py`) and stores
the diagnostics (`artifact.py` `SelectorDiagnostics`, made by `report.selector_report`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch
from scipy import stats

from components.data.dataset import Demonstrations
from components.evaluation.deciders import obs_batch
from components.evaluation.registry import MethodSpec
from components.evaluation.rollout import (
    Decision,
    DecisionContext,
    EpisodeDecider,
    EpisodeSeeds,
    RolloutSetting,
    episode_plan,
    run_episode,
)
from components.models.checkpoint import FrozenFeatures
from components.models.policy import ExpertConditionedPolicy
from components.selectors.base import Selector
from components.selectors.rules import select
from components.world.grid import FloorPlan

__all__ = [
    "CALIBRATION_LEVELS",
    "CounterfactualProbe",
    "CounterfactualStates",
    "ProbeEpisodes",
    "SelectorCase",
    "SelectorScores",
    "calibration",
    "cases_from_specs",
    "diagnose",
    "evaluation_states",
    "heldout_states",
    "score_selector",
    "selector_diagnostics",
]

CALIBRATION_LEVELS = tuple(round(q, 2) for q in np.arange(0.1, 1.0, 0.1)) + (0.95,)
"""Nominal central-interval levels of the calibration curve."""


@dataclass(frozen=True)
class CounterfactualStates:
    """States with every expert's counterfactual reward, and their frozen features."""

    source: str
    """Where the states come from: 'heldout_demonstrations' or 'evaluation'."""
    phi: np.ndarray
    """(N, D) float32 features phi_W(o) of the frozen encoder."""
    rewards: np.ndarray
    """(N, K, W) eq. (8) reward of every expert over each window, nats."""
    windows: tuple[int, ...]
    """(W,) the windows, steps (T_act first, then the long H)."""
    episode: np.ndarray
    """(N,) int64 episode of each state."""

    def __post_init__(self) -> None:
        N = len(self.phi)
        if self.phi.ndim != 2 or self.rewards.shape[0] != N or self.rewards.shape[2] != len(self.windows):
            raise ValueError(
                f"CounterfactualStates: need phi (N, D), rewards (N, K, W={len(self.windows)}); "
                f"got {self.phi.shape}, {self.rewards.shape}"
            )
        if len(self.episode) != N or not np.isfinite(self.rewards).all():
            raise ValueError("CounterfactualStates: episode must be (N,) and rewards finite")


def heldout_states(features: FrozenFeatures, demos: Demonstrations, heldout: int) -> CounterfactualStates:
    """The counterfactually labelled states of the held-out demonstration episodes.

    Args:
        features: frozen features of every demonstration sample.
        demos: demonstrations with counterfactual labels.
        heldout: episodes per (plan, expert) held out of selector training (`selectors.heldout_episodes`).

    Returns:
        Their states (possibly none), windows (T_act, H).
    """
    rows = demos.counterfactual_rows()
    episode = demos.steps["episode"].to_numpy()[rows]
    rows = rows[np.isin(episode, demos.heldout_episodes(heldout))]
    idx = features.rows_at(rows)
    r = np.stack(
        [demos.counterfactual_rewards(rows, False), demos.counterfactual_rewards(rows, True)], axis=-1
    )
    windows = (int(demos.meta["T_act"]), int(demos.meta["counterfactual_horizon"]))
    return CounterfactualStates(
        "heldout_demonstrations", features.phi[idx], r, windows, demos.steps["episode"].to_numpy()[rows]
    )


class CounterfactualProbe(EpisodeDecider):
    """Random-rule (uniform k every T_act steps) that records counterfactual labels every `every` decisions.

    Its choices are Random-rule's own draws from the method stream, and branching (`context.simulator`)
    changes neither the simulator nor the planners, so the episode is exactly the Random-rule episode of the
    same seeds. It counts its decisions, so one probe drives one episode (`evaluation_states`).

    Args:
        policy: the expert-conditioned checkpoint whose frozen encoder gives phi_W(o).
        every: decisions between probes (the first decision is probed).
        windows: reward windows, steps, e.g. (T_act, H).
    """

    def __init__(self, policy: ExpertConditionedPolicy, every: int, windows: Sequence[int]) -> None:
        if every < 1:
            raise ValueError(f"probe interval must be >= 1 decision, got {every}")
        self.policy, self.every, self.windows = policy, int(every), tuple(int(w) for w in windows)
        self.phi: list[np.ndarray] = []
        self.rewards: list[np.ndarray] = []
        self._decisions = 0

    def decide(self, context: DecisionContext) -> Decision:
        """Record (phi, every planner's branch rewards) on probed decisions; choose k uniformly."""
        if self._decisions % self.every == 0:
            self.rewards.append(context.simulator.counterfactual_rewards(self.windows))
            with torch.no_grad():
                phi = self.policy.features(obs_batch([context.obs], self.policy.device))
            self.phi.append(phi[0].detach().cpu().numpy().astype(np.float32))
        self._decisions += 1
        return Decision(int(context.rng.integers(context.simulator.n_planners)), None)


@dataclass(frozen=True)
class ProbeEpisodes:
    """The Random-rule episodes that `evaluation_states` probes: where they run and how often they probe."""

    plans: tuple[FloorPlan, ...]
    """Evaluation plans (episode i runs on `episode_plan(plans, i)`)."""
    seeds: tuple[EpisodeSeeds, ...]
    """The paired episode seeds (`rollout.paired_seeds`)."""
    setting: RolloutSetting
    """World, horizons and the expert planners, which Random-rule executes."""
    steps: int
    """Steps per episode."""
    every: int
    """Decisions between probes."""

    def __post_init__(self) -> None:
        if self.setting.experts is None:
            raise ValueError("probe episodes run Random-rule: their setting needs the experts params")


def evaluation_states(
    episodes: ProbeEpisodes, policy: ExpertConditionedPolicy, long_window: int
) -> CounterfactualStates:
    """Counterfactually labelled states of Random-rule episodes on the paired evaluation seeds.

    Args:
        episodes: the probed episodes.
        policy: conditioned checkpoint (frozen encoder).
        long_window: the long window H, steps.

    Returns:
        The probed states, windows (T_act, H).
    """
    setting = episodes.setting
    windows = (setting.horizons.T_act, int(long_window))
    phi, rewards, episode = [], [], []
    for s in episodes.seeds:
        probe = CounterfactualProbe(policy, episodes.every, windows)
        plan = episode_plan(episodes.plans, s.index)
        run_episode(plan, s, probe, "rule", setting.world, setting.horizons, setting.experts, episodes.steps)
        phi += probe.phi
        rewards += probe.rewards
        episode += [s.index] * len(probe.phi)
    return CounterfactualStates(
        "evaluation", np.stack(phi), np.stack(rewards), windows, np.asarray(episode, dtype=np.int64)
    )


@dataclass(frozen=True)
class SelectorCase:
    """One selector as Table I uses it."""

    method: str
    """The Table I row that uses it, e.g. 'VBLL'."""
    selector_asset: str
    """The selector's asset, e.g. 'vbll_heads'."""
    selector: Selector
    """The fitted selector."""
    rule: str
    """Its selection rule ('greedy', 'lcb', ...)."""
    lam: float
    """Lambda of the rule (0 when unused)."""


def cases_from_specs(specs: Sequence[MethodSpec], selectors: dict[str, Selector]) -> list[SelectorCase]:
    """One case per learned-execution method that reads a selector (its rule and lambda), in spec order.

    Args:
        specs: registry specs, e.g. Table I's rows and ours.
        selectors: selector asset name -> fitted selector.
    """
    cases = []
    for s in specs:
        if s.selector_asset is None or s.execution != "learned":
            continue
        if s.selector_asset not in selectors:
            raise ValueError(f"{s.name}: selector {s.selector_asset!r} not given; have {sorted(selectors)}")
        cases.append(
            SelectorCase(s.name, s.selector_asset, selectors[s.selector_asset], s.rule, s.lam or 0.0)
        )
    return cases


def _row_spearman(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) Spearman correlation of the rows of a and b (N, K); NaN for a constant row."""
    ra, rb = stats.rankdata(a, axis=1), stats.rankdata(b, axis=1)
    ra, rb = ra - ra.mean(1, keepdims=True), rb - rb.mean(1, keepdims=True)
    den = np.sqrt((ra**2).sum(1) * (rb**2).sum(1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (ra * rb).sum(1) / np.where(den > 0, den, 1.0), np.nan)


def score_selector(
    mean: np.ndarray, std: np.ndarray | None, choice: np.ndarray, r: np.ndarray, probabilities: bool = False
) -> dict[str, float]:
    """The module docstring's metrics for one selector on one set of states and one window.

    Args:
        mean: (N, K) predicted rewards, nats (MoE: probabilities).
        std: (N, K) predictive stds, nats, or None.
        choice: (N,) the selector's choices k_hat.
        r: (N, K) counterfactual rewards, nats.
        probabilities: the scores are class probabilities (no pooled rank correlation, no coverage).

    Returns:
        regret, accuracy, rank_corr, rank_corr_pooled, coverage_50, coverage_90, distinct.
    """
    N = len(r)
    if N == 0:
        return dict.fromkeys(
            ("regret", "accuracy", "rank_corr", "rank_corr_pooled", "coverage_50", "coverage_90", "distinct"),
            math.nan,
        )
    best = r.max(1)
    got = r[np.arange(N), choice]
    distinct = (r == best[:, None]).sum(1) == 1
    within = _row_spearman(mean, r)[distinct] if distinct.any() else np.array([np.nan])
    out = {
        "regret": float((best - got).mean()),
        "accuracy": float((got == best).mean()),
        "rank_corr": float(np.nanmean(within)) if np.isfinite(within).any() else math.nan,
        "rank_corr_pooled": math.nan if probabilities else float(stats.spearmanr(mean.ravel(), r.ravel())[0]),
        "distinct": float(distinct.mean()),
    }
    for q in (0.5, 0.9):
        out[f"coverage_{int(q * 100)}"] = (
            math.nan if std is None or probabilities else coverage(mean, std, r, q)
        )
    return out


def coverage(mean: np.ndarray, std: np.ndarray, r: np.ndarray, q: float) -> float:
    """Share of r inside the central q interval mean +- z_{(1+q)/2} std of a Gaussian predictive."""
    z = stats.norm.ppf(0.5 + q / 2.0)
    return float((np.abs(r - mean) <= z * std).mean())


def diagnose(cases: Sequence[SelectorCase], states: Sequence[CounterfactualStates]) -> pd.DataFrame:
    """Every case on every set of states and window (module docstring).

    Returns:
        One row per (method, source, window): method, selector, rule, lam, source, window, states, regret,
        accuracy, rank_corr, rank_corr_pooled, coverage_50, coverage_90, distinct.
    """
    rows = []
    for st in states:
        for c in cases:
            if len(st.phi):
                mean, std = c.selector.scores(st.phi)
                choice = select(c.rule, mean, std, c.lam)
            else:
                mean, std, choice = st.rewards[:, :, 0], None, np.zeros(0, dtype=np.int64)
            for w, window in enumerate(st.windows):
                m = score_selector(
                    mean, std, choice, st.rewards[:, :, w], probabilities=c.selector.name == "moe"
                )
                rows.append(
                    {
                        "method": c.method,
                        "selector": c.selector_asset,
                        "rule": c.rule,
                        "lam": c.lam,
                        "source": st.source,
                        "window": int(window),
                        "states": len(st.phi),
                    }
                    | m
                )
    return pd.DataFrame(rows)


def calibration(
    cases: Sequence[SelectorCase],
    states: Sequence[CounterfactualStates],
    levels: Sequence[float] = CALIBRATION_LEVELS,
) -> pd.DataFrame:
    """Observed coverage of every nominal central interval, for the selectors with a predictive std.

    Returns:
        One row per (method, source, window, level): method, source, window, level, coverage.
    """
    rows = []
    for st in states:
        if not len(st.phi):
            continue
        for c in cases:
            mean, std = c.selector.scores(st.phi)
            if std is None or c.selector.name == "moe":
                continue
            for w, window in enumerate(st.windows):
                for q in levels:
                    cov = coverage(mean, std, st.rewards[:, :, w], q)
                    rows.append(
                        {
                            "method": c.method,
                            "source": st.source,
                            "window": int(window),
                            "level": q,
                            "coverage": cov,
                        }
                    )
    return pd.DataFrame(rows, columns=["method", "source", "window", "level", "coverage"])


def selector_diagnostics(
    cases: Sequence[SelectorCase],
    features: FrozenFeatures,
    demos: Demonstrations,
    heldout: int,
    policy: ExpertConditionedPolicy,
    episodes: ProbeEpisodes,
) -> SelectorScores:
    """`diagnose` and `calibration` on the held-out demonstration states and the evaluation states.

    Args:
        cases: the selectors as Table I uses them (`cases_from_specs`).
        features, demos, heldout: for `heldout_states`.
        policy, episodes: for `evaluation_states`; its long window is the demonstrations'
            (`meta['counterfactual_horizon']`).

    Returns:
        The scores and the calibration curve.
    """
    states = [
        heldout_states(features, demos, heldout),
        evaluation_states(episodes, policy, demos.meta["counterfactual_horizon"]),
    ]
    cal = calibration(cases, states)
    return SelectorScores(diagnose(cases, states), cal)


@dataclass(frozen=True)
class SelectorScores:
    """Every selector's regret, accuracy, rank correlation and coverage, with its calibration curve."""

    table: pd.DataFrame
    """`diagnose` output."""
    calibration: pd.DataFrame
    """`calibration` output."""
