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

Note: the diffusion policy trains on every demonstration episode; only the selectors keep the held-out
episodes out. These states measure how well the trained network separates the experts on demonstration
states, not generalization to unseen worlds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch
from torch.utils.data import DataLoader

from components.data.dataset import Demonstrations, PolicySamples
from components.evaluation.deciders import torch_generator
from components.models.policy import ExpertConditionedPolicy, normalize_actions

__all__ = ["ActionErrors", "action_errors", "diagonal_rows", "probe_rows", "separation"]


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
    generator = torch_generator(np.random.default_rng(seed), policy.device)
    loader = DataLoader(PolicySamples(demos, rows), batch_size=batch_size, shuffle=False)
    out = []
    for batch in loader:
        phi = policy.features({k: batch[k] for k in ("map", "targets", "target_mask")})
        recorded = normalize_actions(batch["actions"][:, :T_act].float(), policy.robot)  # (B, T_act, 2)
        B = phi.shape[0]
        rep = phi.repeat_interleave(samples, dim=0)
        errs = []
        for k in conditions:
            ks = None if k is None else torch.full((B * samples,), k, dtype=torch.int64)
            # The guidance weight is passed only when it guides (w = 1 is the plain conditioned policy).
            w = guidance if k is not None else 1.0
            extra = {} if w == 1.0 else {"guidance": w}
            a = policy.sample_from_features(rep, ks, generator, sampler, ddim_steps, **extra)[:, :T_act]
            a = normalize_actions(a.float(), policy.robot).reshape(B, samples, T_act, 2)
            errs.append(((a - recorded[:, None]) ** 2).mean(dim=(1, 2, 3)))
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
    cols = [f"e{j}" for j in range(K)]

    def score(weights: np.ndarray) -> tuple[float, float]:
        M = np.empty((K, K))
        for i in range(K):
            sel = per["expert"].to_numpy() == i
            w = weights[sel]
            M[i] = (per.loc[sel, cols].to_numpy() * w[:, None]).sum(axis=0) / (
                per.loc[sel, "n"].to_numpy() * w
            ).sum()
        hits = (per["hit"].to_numpy() * weights).sum() / (per["n"].to_numpy() * weights).sum()
        return float(diagonal_rows(M).mean()), float(hits)

    observed = score(np.ones(len(per)))
    rng = np.random.default_rng(seed)
    groups = [np.flatnonzero(per["expert"].to_numpy() == i) for i in range(K)]
    boot = np.empty((n_boot, 2))
    for b in range(n_boot):
        w = np.zeros(len(per))
        for g in groups:
            np.add.at(w, g[rng.integers(0, len(g), len(g))], 1.0)
        boot[b] = score(w)
    lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
    return {
        "separation": observed[0],
        "separation_lo": float(lo[0]),
        "separation_hi": float(hi[0]),
        "hit_share": observed[1],
        "hit_share_lo": float(lo[1]),
        "hit_share_hi": float(hi[1]),
        "chance": 1.0 / K,
        "states": int(len(errors.errors)),
        "episodes": int(len(per)),
    }
