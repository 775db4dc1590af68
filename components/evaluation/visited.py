"""Why rule-execution selectors fail: their choices scored on the states they visit (ours, issue 23).

`selector_diagnostics` scores the selectors on held-out demonstration states and Random-rule states. Here
every selecting rule row (VBLL-rule, VBLL-CF-rule, Online-VBLL-rule) drives its own paired evaluation
episodes, and every `every`-th decision is probed: each expert planner is branched from the state the row
reached (`SimulatorView.counterfactual_rewards`, copies only), which gives every expert's eq. (8) reward over
T_act and the long window H. Branching changes neither the simulator, the planners nor the method stream, so
the probed episode is exactly the row's own evaluation episode (tests/components/evaluation/test_visited.py).
`oracle_states` probes Oracle-rule's episodes the same way, each row choosing at the oracle's states without
acting (`OracleStateProbe`).

Per probed decision: the chosen expert, the counterfactual best, the regret max_k r_k - r_chosen, the
selector's mean and std, the step and the frozen features. `visited_report` summarizes them: regret and
accuracy per row, regret by third of the episode (early exploration, the middle, late tracking), the
(best, chosen) confusion, and the shift of the visited states from the demonstrations each head was fitted on:
the distance of a visited state's standardized features to the nearest training state of expert k, over the
same distance for held-out demonstration states (1: as close as unseen demonstrations; more: farther out), and
the head's epistemic std there against at held-out demonstration states.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
import torch

from components.evaluation.deciders import Models, RuleDecider, make_decider, obs_batch
from components.evaluation.diagnostics import ProbeEpisodes
from components.evaluation.oracle import OracleDecider
from components.evaluation.registry import MethodSpec, oracle_rule
from components.evaluation.rollout import Decision, DecisionContext, EpisodeDecider, episode_plan, run_episode
from components.models import batch_invariant as bi
from components.models.policy import ExpertConditionedPolicy
from components.selectors.base import Selector
from components.selectors.vbll import VBLLHeads


class VisitedStateProbe(EpisodeDecider):
    """A selecting rule row's own decider that records counterfactual labels every `every` decisions.

    The decision is the row's `RuleDecider` on the context, after the probe has branched the planners (which
    draws nothing from the method stream), so the episode is the row's evaluation episode. One probe drives
    one episode (it counts its decisions).
    """

    def __init__(
        self,
        decider: RuleDecider,
        policy: ExpertConditionedPolicy,
        selector: Selector,
        every: int,
        windows: Sequence[int],
        T_act: int,
    ) -> None:
        if every < 1:
            raise ValueError(f"probe interval must be >= 1 decision, got {every}")
        self.decider, self.policy, self.selector = decider, policy, selector
        self.every, self.windows, self.T_act = int(every), tuple(int(w) for w in windows), int(T_act)
        self.rows: list[dict] = []
        self.phi: list[np.ndarray] = []
        self._decisions = 0

    def decide(self, context: DecisionContext) -> Decision:
        """The row's decision; on probed decisions also every expert's branch rewards and the scores."""
        probed = self._decisions % self.every == 0
        rewards = context.simulator.counterfactual_rewards(self.windows) if probed else None
        (decision,) = self.decider.decide_batch([context])
        if probed:
            _, phi = _features(self.policy, context)
            row = {"episode": context.episode, "t": self._decisions * self.T_act, "k": decision.k}
            row |= _reward_cells(rewards, self.windows) | _score_cells(self.selector, phi, rewards.shape[0])
            self.rows.append(row)
            self.phi.append(phi[0])
        self._decisions += 1
        return decision


def _features(policy: ExpertConditionedPolicy, context: DecisionContext) -> tuple[torch.Tensor, np.ndarray]:
    """The frozen encoder features of the context's observation: the tensor a chooser reads, and float32."""
    with torch.inference_mode():
        phi = policy.features(obs_batch([context.obs], policy.device))
    return phi, phi.detach().cpu().numpy().astype(np.float32)


def _reward_cells(rewards: np.ndarray, windows: Sequence[int]) -> dict[str, float]:
    """r<j>_w<window>: every expert's counterfactual reward (K, len(windows)) as row cells."""
    return {
        f"r{j}_w{window}": float(rewards[j, w])
        for w, window in enumerate(windows)
        for j in range(len(rewards))
    }


def _score_cells(selector: Selector | None, phi: np.ndarray, K: int) -> dict[str, float]:
    """mean<j>, std<j>: the selector's scores at the state (NaN without a selector or an std)."""
    if selector is None:
        return {f"{x}{j}": float("nan") for x in ("mean", "std") for j in range(K)}
    mean, std = selector.scores(bi.pad_rows(phi))
    cells = {f"mean{j}": float(mean[0, j]) for j in range(K)}
    return cells | {f"std{j}": float(std[0, j]) if std is not None else float("nan") for j in range(K)}


class OracleStateProbe(EpisodeDecider):
    """Oracle-rule drives; on probed decisions every selecting rule row's choice at the oracle's state is
    recorded beside the oracle's own, and not executed.

    The question it answers (issue 23): would the row choose well on the states a better policy reaches? Each
    row decides on a copy of the context's method stream (LCB draws nothing, a sampling rule would), and the
    counterfactual branches copy the simulator, so the episode is Oracle-rule's own evaluation episode.
    """

    def __init__(
        self,
        oracle: OracleDecider,
        shadows: Mapping[str, tuple[RuleDecider, Selector]],
        policy: ExpertConditionedPolicy,
        every: int,
        windows: Sequence[int],
        T_act: int,
    ) -> None:
        if every < 1:
            raise ValueError(f"probe interval must be >= 1 decision, got {every}")
        self.oracle, self.shadows, self.policy = oracle, dict(shadows), policy
        self.every, self.windows, self.T_act = int(every), tuple(int(w) for w in windows), int(T_act)
        self.rows: list[dict] = []
        self.phi: list[np.ndarray] = []
        self._decisions = 0

    def decide(self, context: DecisionContext) -> Decision:
        """The oracle's decision; on probed decisions also every expert's branch rewards and each row's
        choice."""
        decision = self.oracle.decide(context)
        if self._decisions % self.every == 0:
            rewards = context.simulator.counterfactual_rewards(self.windows)
            phi_t, phi = _features(self.policy, context)
            K = rewards.shape[0]
            base = {"episode": context.episode, "t": self._decisions * self.T_act}
            base |= _reward_cells(rewards, self.windows)
            self.rows.append({**base, **_score_cells(None, phi, K), "method": ORACLE, "k": decision.k})
            self.phi.append(phi[0])
            for name, (decider, selector) in self.shadows.items():
                # The row's own chooser on the features already computed, on a copy of the method stream.
                ((k, _),) = decider.chooser.choose(lambda: phi_t, [copy.deepcopy(context.rng)])
                self.rows.append({**base, **_score_cells(selector, phi, K), "method": name, "k": k})
                self.phi.append(phi[0])
        self._decisions += 1
        return decision


ORACLE = oracle_rule().name
"""The method name of the oracle's own decisions in `oracle_states` (its regret over its look-ahead is 0)."""


@dataclass(frozen=True)
class VisitedStates:
    """Every probed decision of every selecting rule row."""

    decisions: pd.DataFrame
    """One row per probed decision: method, episode, t, k, r<j>_w<window>, mean<j>, std<j>."""
    phi: np.ndarray
    """(N, D) frozen features of those decisions, in the same order."""
    windows: tuple[int, ...]
    """The reward windows, steps (T_act, H)."""
    steps: int
    """Steps per episode (for the thirds)."""

    def only(self, methods: Sequence[str]) -> VisitedStates:
        """The decisions of `methods` alone, re-indexed, with their features (e.g. the rows with heads)."""
        mine = self.decisions["method"].isin(list(methods)).to_numpy()
        return replace(self, decisions=self.decisions[mine].reset_index(drop=True), phi=self.phi[mine])


def visited_states(
    specs: Sequence[MethodSpec],
    selectors: Mapping[str, Selector],
    policy: ExpertConditionedPolicy,
    episodes: ProbeEpisodes,
    long_window: int,
) -> VisitedStates:
    """Run every selecting rule row's probed episodes.

    Args:
        specs: the rows, bound to the profile (`MethodSpec.bind`); each must select under rule execution.
        selectors: selector asset name -> the fitted selector (for `OnlineRun`, its last round's heads).
        policy: the conditioned checkpoint (frozen encoder).
        episodes: where and how often to probe (its seeds: the first paired evaluation seeds).
        long_window: the long window H, steps.
    """
    setting = episodes.setting
    windows = (setting.horizons.T_act, int(long_window))
    frames, phis = [], []
    for spec in specs:
        if spec.execution != "rule" or spec.selector_asset is None:
            raise ValueError(f"{spec.name}: visited-state diagnostics need a selecting rule row")
        selector = selectors[spec.selector_asset]
        decider = make_decider(spec, Models(conditioned=policy, selector=selector), None)
        for s in episodes.seeds:
            probe = VisitedStateProbe(
                decider, policy, selector, episodes.every, windows, setting.horizons.T_act
            )
            plan = episode_plan(episodes.plans, s.index)
            run_episode(
                plan, s, probe, "rule", setting.world, setting.horizons, setting.experts, episodes.steps
            )
            frames.append(pd.DataFrame(probe.rows).assign(method=spec.name))
            phis += probe.phi
    return VisitedStates(pd.concat(frames, ignore_index=True), np.stack(phis), windows, episodes.steps)


def oracle_states(
    specs: Sequence[MethodSpec],
    selectors: Mapping[str, Selector],
    policy: ExpertConditionedPolicy,
    episodes: ProbeEpisodes,
    long_window: int,
    horizon: int,
) -> VisitedStates:
    """Run Oracle-rule's probed episodes (look-ahead `horizon`), every selecting rule row choosing beside it.

    Per probed decision, one row for the oracle (method `ORACLE`, its own choice, no scores) and one per spec
    (the expert the row would have chosen at that state, its scores): `regret_table` then scores every row's
    choices on the oracle's states, the oracle's own over the window `horizon` being 0 when it equals
    `long_window`.

    Args:
        specs, selectors, policy, episodes, long_window: as `visited_states`.
        horizon: Oracle-rule's look-ahead H, steps (`evaluation.oracle_horizon`).
    """
    setting = episodes.setting
    windows = (setting.horizons.T_act, int(long_window))
    shadows = {}
    for spec in specs:
        if spec.execution != "rule" or spec.selector_asset is None:
            raise ValueError(f"{spec.name}: oracle-state diagnostics need a selecting rule row")
        selector = selectors[spec.selector_asset]
        decider = make_decider(spec, Models(conditioned=policy, selector=selector), None)
        shadows[spec.name] = (decider, selector)
    frames, phis = [], []
    for s in episodes.seeds:
        probe = OracleStateProbe(
            OracleDecider(horizon), shadows, policy, episodes.every, windows, setting.horizons.T_act
        )
        plan = episode_plan(episodes.plans, s.index)
        run_episode(plan, s, probe, "rule", setting.world, setting.horizons, setting.experts, episodes.steps)
        frames.append(pd.DataFrame(probe.rows))
        phis += probe.phi
    # Grouped by method in the order of the rows (the oracle first), as `visited_states` gives them.
    order = {m: i for i, m in enumerate([ORACLE, *shadows])}
    d = pd.concat(frames, ignore_index=True)
    idx = np.argsort(d["method"].map(order).to_numpy(), kind="stable")
    return VisitedStates(d.iloc[idx].reset_index(drop=True), np.stack(phis)[idx], windows, episodes.steps)


def _rewards(frame: pd.DataFrame, window: int, K: int) -> np.ndarray:
    return frame[[f"r{j}_w{window}" for j in range(K)]].to_numpy()


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def regret_table(visited: VisitedStates, K: int, experts: Sequence[str]) -> pd.DataFrame:
    """Per (row, window): probed decisions, regret, accuracy, the share of states with a unique best expert
    and with every expert tied, the regret where not every expert ties and the accuracy where one is best,
    and per expert the share of decisions that chose it and the share of states where it was the best (ties
    to the lowest k), plus the regret by third of the episode."""
    rows = []
    d = visited.decisions
    third = np.minimum((d["t"].to_numpy() * 3) // visited.steps, 2)
    for method, block in d.groupby("method", sort=False):
        idx = block.index.to_numpy()
        for window in visited.windows:
            r = _rewards(block, window, K)
            chosen = r[np.arange(len(r)), block["k"].to_numpy()]
            regret = r.max(1) - chosen
            top = r == r.max(1, keepdims=True)
            row = {
                "method": method,
                "window": window,
                "decisions": len(r),
                "regret": float(regret.mean()),
                "accuracy": float((regret <= 0).mean()),
                # On a tie every tied choice is correct; when all tie, no choice changes the window's NLL.
                "unique_best": float((top.sum(1) == 1).mean()),
                "all_tied": float(top.all(1).mean()),
                # The same two scores on the states where the choice can matter: regret where not every
                # expert ties, accuracy where exactly one is best (NaN where there are none).
                "regret_untied": _mean(regret[~top.all(1)]),
                "accuracy_unique": _mean(regret[top.sum(1) == 1] <= 0),
            }
            best = r.argmax(1)
            for j, name in enumerate(experts):
                row[f"chose_{name}"] = float((block["k"].to_numpy() == j).mean())
                row[f"best_{name}"] = float((best == j).mean())
            for p, label in enumerate(("early", "middle", "late")):
                mine = third[idx] == p
                row[f"regret_{label}"] = float(regret[mine].mean()) if mine.any() else float("nan")
            rows.append(row)
    return pd.DataFrame(rows)


def confusion(visited: VisitedStates, K: int, window: int) -> pd.DataFrame:
    """Per row, the (best, chosen) counts over probed decisions and the regret each cell carries (nats)."""
    rows = []
    for method, block in visited.decisions.groupby("method", sort=False):
        r = _rewards(block, window, K)
        k = block["k"].to_numpy()
        regret = r.max(1) - r[np.arange(len(r)), k]
        best = r.argmax(1)
        for b in range(K):
            for c in range(K):
                mine = (best == b) & (k == c)
                rows.append(
                    {
                        "method": method,
                        "best": b,
                        "chosen": c,
                        "count": int(mine.sum()),
                        "regret_sum": float(regret[mine].sum()),
                    }
                )
    return pd.DataFrame(rows)


def nearest_distance(x: np.ndarray, ref: np.ndarray, chunk: int = 256) -> np.ndarray:
    """(N,) Euclidean distance of each row of x (N, D) to its nearest row of ref (M, D), in float64."""
    if len(ref) == 0:
        raise ValueError("nearest_distance needs at least one reference row")
    ref = np.asarray(ref, dtype=np.float64)
    ref_sq = (ref**2).sum(1)
    out = np.empty(len(x))
    for i in range(0, len(x), chunk):
        xb = np.asarray(x[i : i + chunk], dtype=np.float64)
        d2 = (xb**2).sum(1)[:, None] - 2.0 * xb @ ref.T + ref_sq[None, :]
        out[i : i + chunk] = np.sqrt(np.maximum(d2.min(1), 0.0))
    return out


REFERENCE_ROWS = 4000
"""At most this many training states per expert serve as the nearest-neighbour reference (every n-th, in
order: no draw), the same reference for the visited and the held-out states."""


def _epistemic(x: np.ndarray, Sigma: np.ndarray) -> np.ndarray:
    """(N,) sqrt(x_n^T Sigma x_n), the epistemic part of eq. (15)'s predictive std (standardized units)."""
    return np.sqrt(np.maximum(np.einsum("nd,de,ne->n", x, Sigma, x), 0.0))


def feature_shift(
    visited: VisitedStates,
    heads: Mapping[str, VBLLHeads],
    train_phi: np.ndarray,
    train_k: np.ndarray,
    heldout_phi: np.ndarray,
    experts: Sequence[str],
) -> pd.DataFrame:
    """Per (row, expert k): how far the row's visited states lie from expert k's demonstration states.

    In the standardized feature units of the row's own heads (`heads[method]`): `distance_ratio` is the median
    distance of the visited states to their nearest training state of expert k over that of the held-out
    demonstration states (the in-distribution baseline; 1: as close as unseen demonstrations), and
    `std_ratio` head k's median epistemic std sqrt(phi^T Sigma_k phi) at the visited states over at the
    held-out states (in units of the reward standardization).
    """
    rows = []
    for method, block in visited.decisions.groupby("method", sort=False):
        h = heads[method]
        std, Sigma = h.standardizer, h.Sigma.astype(np.float64)
        vis_s = std.features(visited.phi[block.index.to_numpy()]).astype(np.float64)
        held_s = std.features(heldout_phi).astype(np.float64)
        for k, name in enumerate(experts):
            ref = train_phi[train_k == k]
            ref = std.features(ref[:: max(1, -(-len(ref) // REFERENCE_ROWS))])
            dist, base = nearest_distance(vis_s, ref), nearest_distance(held_s, ref)

            rows.append(
                {
                    "method": method,
                    "expert": name,
                    "visited_distance": float(np.median(dist)),
                    "heldout_distance": float(np.median(base)),
                    "distance_ratio": float(np.median(dist) / np.median(base)),
                    "std_ratio": float(
                        np.median(_epistemic(vis_s, Sigma[k])) / np.median(_epistemic(held_s, Sigma[k]))
                    ),
                }
            )
    return pd.DataFrame(rows)
