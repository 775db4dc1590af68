"""Which demonstration samples each selector is fitted on: the held-out split, and counterfactual sets.

The paper's selectors are fitted on ``(phi_n, r_n, k_n)``: the frozen features of a demonstration state, its
eq. (8) reward, and the expert that generated it. Episodes held out for `selector_diagnostics` (the last
`selectors.heldout_episodes` of every (plan, expert), `Demonstrations.heldout_episodes`) are removed first.

VBLL-CF (ours) is fitted on counterfactual labels instead (`components/data/collect.py`): at a labelled
state every expert's reward from that same state is known, so each labelled state gives K samples
``(phi_n, r_n^k, k)``, k = 0..K-1, and every head sees every labelled state. Expert effects are then not
confounded with which episodes each expert happened to run in.
"""

from __future__ import annotations

import numpy as np

from components.data.dataset import Demonstrations
from components.models.checkpoint import FrozenFeatures
from params.selectors import SelectorParams, StandardizationParams

__all__ = [
    "counterfactual_samples",
    "counterfactual_standardization",
    "counterfactual_training_rows",
    "counterfactual_training_set",
    "training_mask",
]


def training_mask(features: FrozenFeatures, demos: Demonstrations, heldout: int) -> np.ndarray:
    """(N,) bool, the feature rows a selector may be fitted on: not in a held-out episode.

    Args:
        features: frozen features of the demonstration samples.
        demos: the demonstrations they were extracted from.
        heldout: episodes per (plan, expert) kept out (`selectors.heldout_episodes`).
    """
    return ~np.isin(features.episode, demos.heldout_episodes(heldout))


def counterfactual_standardization(p: SelectorParams) -> StandardizationParams:
    """The standardization VBLL-CF is fitted in: `p.standardization` with `p.counterfactual_standardization`
    as its reward standardization (a per-head mean of counterfactual labels is an expert effect, measured
    on the same states for every head, unlike a per-head mean of the paper's labels)."""
    return p.standardization.model_copy(update={"rewards": p.counterfactual_standardization})


def counterfactual_training_rows(demos: Demonstrations, heldout: int) -> np.ndarray:
    """The labelled demonstration rows outside the `heldout` held-out episodes per (plan, expert), in row
    order.

    Raises:
        ValueError: if the demonstrations carry no counterfactual labels in the training episodes.
    """
    rows = demos.counterfactual_rows()
    rows = rows[~np.isin(demos.steps["episode"].to_numpy()[rows], demos.heldout_episodes(heldout))]
    if rows.size == 0:
        raise ValueError("no counterfactual labels in the training episodes (data.counterfactual_every)")
    return rows


def counterfactual_training_set(
    features: FrozenFeatures, demos: Demonstrations, heldout: int, long: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every expert's counterfactual sample at every labelled training state.

    Args:
        features: frozen features of the demonstration samples (labelled rows are among them).
        demos: demonstrations collected with counterfactual labels.
        heldout: episodes per (plan, expert) kept out of training.
        long: use the long window H instead of T_act.

    Returns:
        ``phi (M K, D)`` (each labelled state repeated K times), ``r (M K,)`` nats, ``k (M K,)`` int64,
        state-major: sample m K + k is expert k at state m.

    Raises:
        ValueError: if the demonstrations carry no counterfactual labels in the training episodes.
    """
    rows = counterfactual_training_rows(demos, heldout)
    return counterfactual_samples(
        features.phi[features.rows_at(rows)], demos.counterfactual_rewards(rows, long)
    )


def counterfactual_samples(x: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The K samples of each labelled state: ``x (M, D)`` features and ``r (M, K)`` labels (nats) to
    ``x (M K, D)``, ``r (M K,)``, ``k (M K,)`` int64, state-major (sample m K + k is expert k at state m)."""
    M, K = r.shape
    return np.repeat(x, K, axis=0), r.reshape(-1), np.tile(np.arange(K, dtype=np.int64), M)
