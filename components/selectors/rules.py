"""Selection rules: LCB score Eq. (16) `eq:lcb_score`, selection Eq. (17) `eq:lcb_selection`; Greedy, UCB, TS.

Every rule maps predicted rewards ``mean (B, K)`` and widths ``std (B, K)`` (nats, higher reward is
better) to one score per expert and picks ``argmax_k`` (eq. (17)); ties go to the lowest k.

| rule     | score                    |
|----------|--------------------------|
| greedy   | mean                     |
| lcb      | mean - lam * std (eq. 16)|
| ucb      | mean + lam * std         |
| ts       | a draw N(mean, std^2)    |

``rule_changed`` says, per context, whether a rule picks another expert than Greedy (``argmax_k mean``):
the share of decisions where a selector's uncertainty matters at all (ours; issue 9).
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

Rule = Literal["greedy", "lcb", "ucb", "ts"]
RULES: tuple[str, ...] = get_args(Rule)


def lcb_score(mean: np.ndarray, std: np.ndarray, lam: float) -> np.ndarray:
    """Eq. (16) `eq:lcb_score`: LCB = mean - lam * std, ``(B, K)`` nats."""
    return mean - lam * std


def ucb_score(mean: np.ndarray, std: np.ndarray, lam: float) -> np.ndarray:
    """Optimistic counterpart of eq. (16): mean + lam * std, ``(B, K)`` nats."""
    return mean + lam * std


def thompson_draw(mean: np.ndarray, std: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw per expert from the predictive N(mean, std^2), ``(B, K)`` nats."""
    return mean + std * rng.standard_normal(mean.shape)


def lcb_selection(score: np.ndarray) -> np.ndarray:
    """Eq. (17) `eq:lcb_selection`: ``argmax_k score (B, K) -> k (B,) int64``."""
    return np.argmax(score, axis=1).astype(np.int64)


def rule_scores(
    rule: Rule, mean: np.ndarray, std: np.ndarray | None, lam: float, rng: np.random.Generator | None = None
) -> np.ndarray:
    """The score a rule maximizes.

    Args:
        rule: 'greedy', 'lcb', 'ucb' or 'ts'.
        mean: (B, K) predicted rewards, nats.
        std: (B, K) predictive stds, nats, >= 0; None is allowed only for 'greedy'.
        lam: pessimism / optimism coefficient lambda >= 0 ('lcb', 'ucb').
        rng: generator of the Thompson draw (required for 'ts').

    Returns:
        (B, K) scores.
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    mean = np.asarray(mean, dtype=np.float64)
    if mean.ndim != 2:
        raise ValueError(f"mean must be (B, K), got shape {mean.shape}")
    if rule == "greedy":
        return mean
    if std is None:
        raise ValueError(f"rule {rule!r} needs std (B, K); only 'greedy' works without it")
    std = np.asarray(std, dtype=np.float64)
    if std.shape != mean.shape or (std < 0).any():
        raise ValueError(f"std must be non-negative with the shape of mean {mean.shape}, got {std.shape}")
    if rule == "ts":
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rule 'ts' needs rng: np.random.Generator, got {type(rng).__name__}")
        return thompson_draw(mean, std, rng)
    if lam < 0:
        raise ValueError(f"lam must be >= 0, got {lam}")
    return lcb_score(mean, std, lam) if rule == "lcb" else ucb_score(mean, std, lam)


def select(
    rule: Rule, mean: np.ndarray, std: np.ndarray | None, lam: float, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Pick one expert per context: eq. (17) applied to the rule's score.

    Args:
        rule: 'greedy', 'lcb', 'ucb' or 'ts'.
        mean: (B, K) predicted rewards, nats (MoE: class probabilities with rule 'greedy').
        std: (B, K) predictive stds, nats, or None for 'greedy'.
        lam: lambda of 'lcb' / 'ucb' (ignored by 'greedy' and 'ts').
        rng: generator for 'ts'.

    Returns:
        k (B,) int64 in ``{0, ..., K-1}``.
    """
    return lcb_selection(rule_scores(rule, mean, std, lam, rng))


def greedy_changed(mean: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Whether the chosen experts ``k (B,)`` differ from Greedy's ``argmax_k mean (B, K)``: ``(B,)`` bool.

    Greedy breaks ties to the lowest k, as eq. (17) does, so a rule that leaves the scores' order alone
    never counts as a change.
    """
    mean = np.asarray(mean, dtype=np.float64)
    k = np.asarray(k)
    if mean.ndim != 2 or k.shape != (mean.shape[0],):
        raise ValueError(f"need mean (B, K) and k (B,), got {mean.shape} and {k.shape}")
    return lcb_selection(mean) != k


def rule_changed(
    rule: Rule, mean: np.ndarray, std: np.ndarray | None, lam: float, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Whether ``rule`` on scores ``(mean, std) (B, K)`` picks another expert than ``argmax_k mean``.

    Args: as ``select`` (a 'ts' call draws from ``rng``).

    Returns:
        (B,) bool.
    """
    return greedy_changed(mean, select(rule, mean, std, lam, rng))
