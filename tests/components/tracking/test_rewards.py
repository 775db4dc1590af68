"""Tests for components/tracking/rewards.py: eq. (8) against a plain loop, the window edges and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from components.tracking.rewards import reward_labels


def _loop_reference(nll_t: np.ndarray, T_act: int) -> np.ndarray:
    T = len(nll_t)
    out = np.full(T, np.nan)
    for t in range(T):
        if t + T_act <= T - 1:
            total = 0.0
            for s in range(t + 1, t + T_act + 1):
                total += nll_t[s]
            out[t] = -total / T_act
    return out


@pytest.mark.parametrize("T, T_act", [(1, 1), (5, 1), (10, 4), (10, 9), (10, 10), (3, 8), (200, 8)])
def test_matches_loop(T, T_act):
    rng = np.random.default_rng(T * 100 + T_act)
    nll = rng.normal(14.0, 2.0, size=T)
    np.testing.assert_allclose(
        reward_labels(nll, T_act), _loop_reference(nll, T_act), rtol=1e-13, equal_nan=True
    )


def test_window_is_the_next_T_act_steps():
    """r_0 uses steps 1..T_act only: the current step and later steps do not enter."""
    nll = np.array([100.0, 1.0, 2.0, 3.0, 100.0])
    r = reward_labels(nll, 3)
    assert r[0] == pytest.approx(-(1.0 + 2.0 + 3.0) / 3)
    assert r[1] == pytest.approx(-(2.0 + 3.0 + 100.0) / 3)
    assert np.isnan(r[2:]).all()
    assert r.shape == (5,)


def test_nan_step_only_affects_windows_containing_it():
    nll = np.arange(10.0)
    nll[5] = np.nan
    r = reward_labels(nll, 2)
    assert np.isnan(r[[3, 4]]).all()
    assert np.isfinite(r[[0, 1, 2, 5, 6, 7]]).all()


def test_input_not_mutated():
    nll = np.linspace(0.0, 1.0, 12)
    before = nll.copy()
    reward_labels(nll, 3)
    np.testing.assert_array_equal(nll, before)


@pytest.mark.parametrize(
    "nll, T_act, message",
    [
        (np.zeros((3, 2)), 2, r"nll_t must have shape \(T,\), got \(3, 2\)"),
        (np.zeros(5), 0, "T_act must be a positive int, got 0"),
        (np.zeros(5), 2.0, "T_act must be a positive int, got 2.0"),
        (np.zeros(5), True, "T_act must be a positive int, got True"),
    ],
)
def test_bad_input_raises(nll, T_act, message):
    with pytest.raises(ValueError, match=message):
        reward_labels(nll, T_act)


def test_low_precision_input_is_summed_in_float64():
    """float32 NLLs (as the dataset could store them) are widened before the window sums."""
    nll32 = (np.arange(40, dtype=np.float32) * np.float32(0.1) + np.float32(1e4)).astype(np.float32)
    got = reward_labels(nll32, 7)
    want = reward_labels(nll32.astype(np.float64), 7)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, want)
    summed32 = -np.lib.stride_tricks.sliding_window_view(nll32[1:], 7).sum(axis=-1) / 7
    assert not np.array_equal(summed32, want[:-7])  # a float32 sum would differ
