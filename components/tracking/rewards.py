"""Selector reward labels, eq. (8) `eq:reward_target`: r = -(1/T) sum of NLL_t over the next T = T_act steps.

Step convention (shared with components/data/dataset.py): ``nll_t[t]`` is eq. (2) `eq:nll_aggregate` for
the state of step t, *before* action a_t is taken. The expert chosen at planning step t acts for T_act steps,
so its consequences are the states t+1 .. t+T_act, and

    r_t = -(1/T_act) * sum_{s=t+1}^{t+T_act} NLL_s.

The last T_act steps of an episode have fewer than T_act future states; their label is NaN (the array keeps
the episode's length T so that it lines up with the step rows, and callers drop the NaN rows explicitly).
"""

from __future__ import annotations

import numpy as np

__all__ = ["reward_labels"]


def reward_labels(nll_t: np.ndarray, T_act: int) -> np.ndarray:
    """Eq. (8) `eq:reward_target`: r_t = -(1/T_act) sum_{s=t+1}^{t+T_act} NLL_s for every step t.

    Args:
        nll_t: (T,) per-step aggregate NLL of eq. (2), nats, indexed by state step.
        T_act: executed steps per plan (the T of eq. (8)), >= 1.

    Returns:
        (T,) reward labels, nats; NaN for the last ``T_act`` steps, whose window leaves the episode.

    Raises:
        ValueError: if ``nll_t`` is not 1-D or ``T_act`` is not a positive integer.
    """
    nll_t = np.asarray(nll_t, dtype=np.float64)
    if nll_t.ndim != 1:
        raise ValueError(f"nll_t must have shape (T,), got {nll_t.shape}")
    if isinstance(T_act, bool) or not isinstance(T_act, int | np.integer) or T_act < 1:
        raise ValueError(f"T_act must be a positive int, got {T_act!r}")
    T = nll_t.shape[0]
    out = np.full(T, np.nan)
    n_valid = T - T_act
    if n_valid <= 0:
        return out
    # DEVIATION [P] eq:reward_target: the paper sums t = nT .. (n+1)T inclusive (T + 1 terms) but divides by
    # T; we average exactly the T_act states reached while the chosen expert acts (t+1 .. t+T_act).
    # Row t of the view is nll_t[t+1 : t+1+T_act]; summing each window (not differencing a cumulative sum)
    # keeps a NaN step from spreading beyond the windows that contain it.
    windows = np.lib.stride_tricks.sliding_window_view(nll_t[1:], T_act)
    out[:n_valid] = -windows.sum(axis=-1) / T_act
    return out
