"""Conditioning fidelity of the diffusion policy: does it act like the expert it is told to imitate? (ours)

A selector can only matter if the policy conditioned on k acts like expert k. On demonstration states of
expert i (every `every`-th sample row of the held-out demonstration episodes, `selectors.heldout_episodes`),
the policy conditioned on each expert j draws `samples` action sequences with the deployment sampler, and
each is compared with the actions expert i recorded there, over the first T_act (executed) actions:

    err(s, j) = mean over samples and the T_act actions of mean over (v, omega) of (a_j - a_i)^2

in the policy's [-1, 1] action scaling (`normalize_actions`), so v and omega weigh alike (0: the recorded
action; 4: the opposite corner of the box). The action-error matrix is

    M[i, j] = mean over the states s of expert i's episodes of err(s, j)

and the separation score of row i is mean_{j != i} M[i, j] - M[i, i]: how much closer the policy told to
imitate i comes to i than the policy told to imitate another expert. The overall separation is the mean of
the K row scores; it is 0 for a policy that ignores its condition and positive for one that follows it.
Its interval is an episode (cluster) bootstrap: the held-out episodes of each expert are resampled with
replacement, since the states of one episode are not independent. `hit_share` is the share of states whose
closest condition, argmin_j err(s, j), is the state's own expert (chance: 1/K).

The unconditioned MATT-Diff policy has one column (no condition): its row i says how close it comes to
expert i's actions on expert i's states.

Counterfactual fidelity (ours; demonstrations with `cf_actions`): at a branched demonstration state every
expert's own first actions from that very state are known (components/data/collect.py), so the question can
be asked exactly: told j, does the policy act like j, here? At the branched rows of the held-out episodes

    cf_err(s, j, i) = mean over samples and the T_act actions of mean over (v, omega) of (a_j - a_i^cf(s))^2

and the counterfactual separation is mean over s and i of (mean_{j != i} cf_err(s, j, i) - cf_err(s, i, i)),
with the hit share of (s, i) pairs whose closest condition is i; both with an episode bootstrap over the
held-out episodes (every state carries all K references). Unlike the recorded-action scores above, the state
cannot tell the policy whose actions to expect: a policy that ignores its condition scores 0 here.

Note: the diffusion policy trains on every demonstration episode; only the selectors (and the counterfactual
training samples, `dataset.training_samples`) keep the held-out episodes out. The recorded-action scores
measure how well the trained network separates the experts on demonstration states, not generalization to
unseen worlds; the counterfactual ones score states whose counterfactual actions it never trained on.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch
from torch.utils.data import DataLoader

from components.data.dataset import Demonstrations, PolicySamples
from components.evaluation.deciders import torch_generator
from components.models.policy import ExpertConditionedPolicy, normalize_actions

__all__ = [
    "ActionErrors",
    "action_errors",
    "counterfactual_errors",
    "counterfactual_matrix",
    "counterfactual_probe_rows",
    "counterfactual_separation",
    "exact_imitator_errors",
    "diagonal_rows",
    "probe_rows",
    "separation",
]


@dataclass(frozen=True)
class ActionErrors:
    """err(s, j) of every probed state (module docstring)."""

    errors: np.ndarray
    """(N, C) float64 err(s, j); C = K for the conditioned policy, 1 for the unconditioned one."""
    expert: np.ndarray
    """(N,) int64 expert i whose episode state s belongs to."""
    episode: np.ndarray
    """(N,) int64 demonstration episode of state s."""
    conditioned: bool
    """Columns are conditions j (True) or the single unconditioned policy (False)."""

    def __post_init__(self) -> None:
        N = len(self.errors)
        if self.errors.ndim != 2 or len(self.expert) != N or len(self.episode) != N:
            raise ValueError(
                f"ActionErrors: need errors (N, C), expert (N,), episode (N,); got {self.errors.shape}, "
                f"{self.expert.shape}, {self.episode.shape}"
            )
        if not np.isfinite(self.errors).all():
            raise ValueError("ActionErrors: errors must be finite")

    def matrix(self, K: int) -> np.ndarray:
        """(K, C) M[i, j]: mean err over the states of expert i (NaN for an expert without states)."""
        out = np.full((K, self.errors.shape[1]), np.nan)
        for i in range(K):
            rows = self.expert == i
            if rows.any():
                out[i] = self.errors[rows].mean(axis=0)
        return out


def probe_rows(demos: Demonstrations, heldout: int, every: int) -> np.ndarray:
    """Every `every`-th complete sample row (in row order) of each held-out demonstration episode.

    Args:
        demos: the demonstrations.
        heldout: held-out episodes per (plan, expert) (`selectors.heldout_episodes`), >= 1.
        every: stride over an episode's sample rows, >= 1.

    Raises:
        ValueError: for heldout < 1 or every < 1, or when no held-out episode has a sample row.
    """
    if heldout < 1 or every < 1:
        raise ValueError(f"need heldout >= 1 and every >= 1, got heldout={heldout}, every={every}")
    rows = demos.sample_rows()
    episode = demos.steps["episode"].to_numpy()[rows]
    keep = np.isin(episode, demos.heldout_episodes(heldout))
    rows, episode = rows[keep], episode[keep]
    if len(rows) == 0:
        raise ValueError("the held-out demonstration episodes have no complete sample row")
    # position of each row within its episode's sample rows (rows are in episode order within an episode)
    first = np.r_[True, episode[1:] != episode[:-1]]
    start = np.maximum.accumulate(np.where(first, np.arange(len(rows)), 0))
    return rows[(np.arange(len(rows)) - start) % every == 0]


def _sampled_actions(
    policy: ExpertConditionedPolicy,
    demos: Demonstrations,
    rows: np.ndarray,
    conditions: list[int | None],
    samples: int,
    seed: int,
    sampler: str,
    ddim_steps: int,
    batch_size: int,
    guidance: float,
) -> Iterator[tuple[dict[str, torch.Tensor], list[torch.Tensor]]]:
    """Per batch of rows (in row order): the batch and, per condition in order, the policy's `samples` action
    sequences at each state, first T_act actions in the [-1, 1] scaling, (B, samples, T_act, 2). One torch
    generator seeded with `seed` draws all the noise, batch by batch, condition by condition."""
    T_act = int(demos.meta["T_act"])
    generator = torch_generator(np.random.default_rng(seed), policy.device)
    loader = DataLoader(PolicySamples(demos, rows), batch_size=batch_size, shuffle=False)
    for batch in loader:
        phi = policy.features({k: batch[k] for k in ("map", "targets", "target_mask")})
        B = phi.shape[0]
        rep = phi.repeat_interleave(samples, dim=0)
        acted = []
        for k in conditions:
            ks = None if k is None else torch.full((B * samples,), k, dtype=torch.int64)
            # The guidance weight is passed only when it guides (w = 1 is the plain conditioned policy).
            w = guidance if k is not None else 1.0
            extra = {} if w == 1.0 else {"guidance": w}
            a = policy.sample_from_features(rep, ks, generator, sampler, ddim_steps, **extra)[:, :T_act]
            acted.append(normalize_actions(a.float(), policy.robot).reshape(B, samples, T_act, 2))
        yield batch, acted


@torch.no_grad()
def action_errors(
    policy: ExpertConditionedPolicy,
    demos: Demonstrations,
    rows: np.ndarray,
    samples: int,
    seed: int,
    sampler: str,
    ddim_steps: int,
    batch_size: int = 64,
    guidance: float = 1.0,
) -> ActionErrors:
    """err(s, j) at every row (module docstring), every condition j (or none for MATT-Diff).

    Noise comes from one torch generator seeded with `seed`, drawn batch by batch in row order, so the same
    rows, policy and seed give the same errors.

    Args:
        policy: EMA checkpoint (eval mode).
        demos: the demonstrations the rows index.
        rows: sample rows (`probe_rows`).
        samples: action sequences drawn per (state, condition), >= 1.
        seed: noise seed.
        sampler: 'ddpm' or 'ddim'; ddim_steps: DDIM steps (the deployment sampler).
        batch_size: states per encoder pass.
        guidance: classifier-free guidance weight of the conditioned samples (ours; 1 = none).
    """
    if samples < 1:
        raise ValueError(f"samples per state must be >= 1, got {samples}")
    rows = np.asarray(rows, dtype=np.int64)
    T_act = int(demos.meta["T_act"])
    K = len(demos.meta["experts"])
    conditions: list[int | None] = list(range(K)) if policy.conditioned else [None]
    draws = _sampled_actions(policy, demos, rows, conditions, samples, seed, sampler, ddim_steps, batch_size,
                             guidance)  # fmt: skip
    out = []
    for batch, acted in draws:
        recorded = normalize_actions(batch["actions"][:, :T_act].float(), policy.robot)  # (B, T_act, 2)
        errs = [((a - recorded[:, None]) ** 2).mean(dim=(1, 2, 3)) for a in acted]
        out.append(torch.stack(errs, dim=1).double().numpy())
    steps = demos.steps
    return ActionErrors(
        np.concatenate(out),
        steps["expert"].to_numpy(dtype=np.int64)[rows],
        steps["episode"].to_numpy(dtype=np.int64)[rows],
        policy.conditioned,
    )


def diagonal_rows(M: np.ndarray) -> np.ndarray:
    """(K,) separation of each row: mean_{j != i} M[i, j] - M[i, i] (NaN for a row without states)."""
    K = M.shape[0]
    if M.shape != (K, K):
        raise ValueError(f"the separation needs a square (K, K) matrix, got {M.shape}")
    off = (M.sum(axis=1) - np.diag(M)) / (K - 1)
    return off - np.diag(M)


def separation(errors: ActionErrors, K: int, n_boot: int, seed: int) -> dict[str, float]:
    """The overall separation and hit share, each with its episode-bootstrap 95 % interval.

    Args:
        errors: of the conditioned policy (C = K).
        K: experts.
        n_boot: bootstrap resamples, >= 1; seed: bootstrap seed.

    Returns:
        separation, separation_lo, separation_hi, hit_share, hit_share_lo, hit_share_hi, chance (1 / K),
        states, episodes.

    Raises:
        ValueError: for an unconditioned policy's errors, or an expert without states.
    """
    if not errors.conditioned or errors.errors.shape[1] != K:
        raise ValueError("the separation needs the expert-conditioned policy's errors, one column per expert")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    if len(set(errors.expert.tolist())) < K:
        raise ValueError(
            f"the separation needs states of every expert, got experts {sorted(set(errors.expert))}"
        )
    hit = (errors.errors.argmin(axis=1) == errors.expert).astype(np.float64)
    # per-episode sums, so a resample of episodes is a weighted sum
    frame = pd.DataFrame(errors.errors, columns=[f"e{j}" for j in range(K)])
    frame["hit"], frame["n"], frame["expert"], frame["episode"] = hit, 1.0, errors.expert, errors.episode
    per = frame.groupby(["expert", "episode"], sort=True).sum(numeric_only=True).reset_index()
    X = per[[f"e{j}" for j in range(K)]].to_numpy()
    n, hits = per["n"].to_numpy(), per["hit"].to_numpy()
    groups = [np.flatnonzero(per["expert"].to_numpy() == i) for i in range(K)]

    def scores(W: np.ndarray) -> np.ndarray:
        """(B, 2) separation and hit share under each row of episode weights W (B, len(per)), all resamples
        in one pass: every sum runs over the same elements in the same order as for one weight vector, so
        each row is the value a resample alone gives, to the bit."""
        M = np.empty((len(W), K, K))
        for i, g in enumerate(groups):
            w = np.ascontiguousarray(W[:, g])
            M[:, i] = (X[g][None] * w[:, :, None]).sum(axis=1) / (n[g][None] * w).sum(axis=1)[:, None]
        diag = np.diagonal(M, axis1=1, axis2=2)
        separation = ((M.sum(axis=2) - diag) / (K - 1) - diag).mean(axis=1)  # diagonal_rows, per resample
        return np.stack([separation, (hits[None] * W).sum(axis=1) / (n[None] * W).sum(axis=1)], axis=1)

    observed = scores(np.ones((1, len(per))))[0]
    rng = np.random.default_rng(seed)
    W = np.zeros((n_boot, len(per)))
    for b in range(n_boot):
        for g in groups:
            np.add.at(W[b], g[rng.integers(0, len(g), len(g))], 1.0)
    boot = scores(W)
    lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
    return {
        "separation": float(observed[0]),
        "separation_lo": float(lo[0]),
        "separation_hi": float(hi[0]),
        "hit_share": float(observed[1]),
        "hit_share_lo": float(lo[1]),
        "hit_share_hi": float(hi[1]),
        "chance": 1.0 / K,
        "states": int(len(errors.errors)),
        "episodes": int(len(per)),
    }


def counterfactual_probe_rows(demos: Demonstrations, heldout: int) -> np.ndarray:
    """The branched rows of the held-out demonstration episodes that start a full sample, in row order.

    Raises:
        ValueError: for heldout < 1, demonstrations without counterfactual actions, or no such row.
    """
    if heldout < 1:
        raise ValueError(f"need heldout >= 1, got {heldout}")
    demos.counterfactual_actions(np.zeros(0, dtype=np.int64))  # refuses demonstrations without them
    rows = demos.branched_sample_rows(heldout, held_out=True)
    if len(rows) == 0:
        raise ValueError("the held-out demonstration episodes have no branched row that starts a full sample")
    return rows


@torch.no_grad()
def counterfactual_errors(
    policy: ExpertConditionedPolicy,
    demos: Demonstrations,
    rows: np.ndarray,
    samples: int,
    seed: int,
    sampler: str,
    ddim_steps: int,
    batch_size: int = 64,
    guidance: float = 1.0,
) -> np.ndarray:
    """(N, K, K) cf_err(s, j, i) (module docstring): condition j, reference expert i, at each branched row.

    Noise as in `action_errors`: one torch generator seeded with `seed`, batch by batch in row order.
    """
    if not policy.conditioned:
        raise ValueError("counterfactual errors need the expert-conditioned policy")
    if samples < 1:
        raise ValueError(f"samples per state must be >= 1, got {samples}")
    rows = np.asarray(rows, dtype=np.int64)
    T_act = int(demos.meta["T_act"])
    K = len(demos.meta["experts"])
    reference = torch.from_numpy(demos.counterfactual_actions(rows)[:, :, :T_act])  # (N, K, T_act, 2)
    reference = normalize_actions(reference.float(), policy.robot)
    draws = _sampled_actions(policy, demos, rows, list(range(K)), samples, seed, sampler, ddim_steps,
                             batch_size, guidance)  # fmt: skip
    out, start = [], 0
    for batch, acted in draws:
        B = len(batch["actions"])
        ref = reference[start : start + B, None]  # (B, 1, K refs, T_act, 2)
        start += B
        # each condition j against every reference i: (B, K refs)
        per_condition = [((a[:, :, None] - ref) ** 2).mean(dim=(1, 3, 4)) for a in acted]
        out.append(torch.stack(per_condition, dim=1).double().numpy())  # (B, K conditions, K refs)
    errors = np.concatenate(out)
    if not np.isfinite(errors).all():
        raise ValueError("counterfactual errors must be finite")
    return errors


def counterfactual_separation(
    errors: np.ndarray, episode: np.ndarray, n_boot: int, seed: int
) -> dict[str, float]:
    """Counterfactual separation and hit share (module docstring) with episode-bootstrap 95 % intervals.

    Args:
        errors: (N, K, K) cf_err(s, j, i) of `counterfactual_errors`.
        episode: (N,) demonstration episode of each state.
        n_boot: bootstrap resamples, >= 1; seed: bootstrap seed.

    Returns:
        separation, separation_lo, separation_hi, hit_share, hit_share_lo, hit_share_hi, chance, states,
        episodes.
    """
    errors, episode = np.asarray(errors, dtype=np.float64), np.asarray(episode)
    if errors.ndim != 3 or errors.shape[1] != errors.shape[2] or len(episode) != len(errors):
        raise ValueError(f"need errors (N, K, K) and episode (N,), got {errors.shape}, {episode.shape}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    K = errors.shape[1]
    diag = np.einsum("nii->ni", errors)  # (N, K refs): told i, against i
    off = (errors.sum(axis=1) - diag) / (K - 1)  # (N, K refs): told another, against i
    gap = (off - diag).mean(axis=1)  # per state
    hit = (errors.argmin(axis=1) == np.arange(K)[None, :]).mean(axis=1)  # per state: share of references
    episodes, inverse = np.unique(episode, return_inverse=True)
    n = np.bincount(inverse).astype(np.float64)
    gap_sum, hit_sum = np.bincount(inverse, gap), np.bincount(inverse, hit)
    rng = np.random.default_rng(seed)
    w = np.stack([np.bincount(rng.integers(0, len(episodes), len(episodes)), minlength=len(episodes))
                  for _ in range(n_boot)]).astype(np.float64)  # fmt: skip
    boot_gap = (w @ gap_sum) / (w @ n)
    boot_hit = (w @ hit_sum) / (w @ n)
    return {
        "separation": float(gap.mean()),
        "separation_lo": float(np.percentile(boot_gap, 2.5)),
        "separation_hi": float(np.percentile(boot_gap, 97.5)),
        "hit_share": float(hit.mean()),
        "hit_share_lo": float(np.percentile(boot_hit, 2.5)),
        "hit_share_hi": float(np.percentile(boot_hit, 97.5)),
        "chance": 1.0 / K,
        "states": int(len(errors)),
        "episodes": int(len(episodes)),
    }


def counterfactual_matrix(errors: np.ndarray) -> np.ndarray:
    """(K, K) M_cf[i, j] = mean over states of cf_err(s, j, i): rows the reference expert i whose own
    actions at the state are compared, columns the condition j (the diagonal should be its row's lowest)."""
    errors = np.asarray(errors, dtype=np.float64)
    if errors.ndim != 3 or errors.shape[1] != errors.shape[2]:
        raise ValueError(f"need errors (N, K, K), got {errors.shape}")
    return errors.mean(axis=0).T


def exact_imitator_errors(demos: Demonstrations, rows: np.ndarray, robot) -> np.ndarray:
    """(N, K, K) cf_err(s, j, i) of an exact imitator: told j it takes expert j's own actions, so
    cf_err(s, j, i) = mean over the T_act actions of mean over (v, omega) of (a_j^cf - a_i^cf)^2. Its
    counterfactual separation is the most a policy can reach on these states (experts that act alike at a
    state leave nothing to separate there), the scale to read a policy's against.

    Args:
        demos: demonstrations with counterfactual actions; rows: branched rows; robot: the action limits.
    """
    T_act = int(demos.meta["T_act"])
    a = torch.from_numpy(demos.counterfactual_actions(np.asarray(rows, dtype=np.int64))[:, :, :T_act])
    a = normalize_actions(a.float(), robot).double().numpy()  # (N, K, T_act, 2)
    return ((a[:, :, None] - a[:, None, :]) ** 2).mean(axis=(3, 4))
