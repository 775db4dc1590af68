"""Tests for components/reports/stats.py: the one pairing rule, the paired bootstrap, the oracle gap.

The pairing rule on seed sets that nest (the profiles' counts), only overlap, or are disjoint; Table I's
bootstrap intervals, the claims and the oracle gap give the same pairs and the same interval on the same
inputs; the bootstrap's degenerate case, its coverage of a known shift and its seeding.

The intervals are also checked against the statistic written out as a plain loop over the same resampled
indices (the documented draw) with numpy's linear percentile computed by hand, for the difference and the
ratio of means, at 1, 2, 7 and 500 resamples; `excludes_zero` at constant differences and at an interval
with one end exactly at 0; the bootstrap table's defaults, its columns with no other method, its Markdown
and the oracle gap's paragraph as whole strings; every refusal by its whole message.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest

from components.reports import stats
from components.reports.claims import Claim, Comparison, decide_claims


def _episodes(rmse, nll, entropy, seeds=None) -> pd.DataFrame:
    n = len(rmse)
    return pd.DataFrame(
        {"seed": list(range(n)) if seeds is None else seeds, "rmse": rmse, "nll": nll, "entropy": entropy}
    )


def _nll(seeds, nll) -> pd.DataFrame:
    n = len(seeds)
    return _episodes([1.0] * n, nll, [1.0] * n, seeds=seeds)


def test_pairing_keeps_the_shared_seeds_sorted_with_each_methods_values():
    a = _nll(["s:3", "s:1", "s:0", "s:2"], [13.0, 11.0, 10.0, 12.0])
    b = _nll(["s:1", "s:2", "s:4"], [21.0, 22.0, 24.0])
    c = _nll(["s:2", "s:1", "s:0"], [32.0, 31.0, 30.0])
    paired = stats.pair_episodes({"B": b, "A": a}, "nll")
    assert list(paired.index) == ["s:1", "s:2"] and list(paired.columns) == ["B", "A"]
    np.testing.assert_array_equal(paired.to_numpy(), [[21.0, 11.0], [22.0, 12.0]])
    three = stats.pair_episodes({"A": a, "B": b, "C": c}, "nll")
    assert list(three.index) == ["s:1", "s:2"] and list(three["C"]) == [31.0, 32.0]


def test_pairing_of_nested_seed_sets_is_the_first_episodes_of_the_shorter_run():
    """The profiles' counts: every method runs episodes 0..n-1 of the same paired seeds."""
    rule = _nll([f"1000:{i}" for i in range(5)], [10.0, 11.0, 12.0, 13.0, 14.0])
    learned = _nll([f"1000:{i}" for i in range(3)], [20.0, 21.0, 22.0])
    paired = stats.pair_episodes({"rule": rule, "learned": learned}, "nll")
    assert list(paired.index) == ["1000:0", "1000:1", "1000:2"]
    assert list(paired["rule"]) == [10.0, 11.0, 12.0]


@pytest.mark.parametrize(
    ("episodes", "message"),
    [
        ({"A": _nll([0, 1], [1.0, 2.0])}, "two or more methods"),
        ({"A": _nll([0, 1], [1.0, 2.0]), "B": _nll([2, 3], [1.0, 2.0])}, "'A' and 'B' share no episode seed"),
        (
            {"A": _nll([0, 1], [1.0, 2.0]), "B": _nll([1, 2], [1.0, 2.0]), "C": _nll([0, 2], [1.0, 2.0])},
            "'A', 'B' and 'C' share no episode seed",
        ),
        ({"A": _nll([0, 0], [1.0, 2.0]), "B": _nll([0, 1], [1.0, 2.0])}, r"results\['A'\] repeats"),
        ({"A": _nll([0, 1], [1.0, 2.0]), "B": _nll([0, 1], [1.0, 2.0]).drop(columns="nll")}, "lacks"),
    ],
)
def test_pairing_fails_naming_the_methods(episodes, message):
    with pytest.raises(ValueError, match=message):
        stats.pair_episodes(episodes, "nll")


def _three_ways(results: dict[str, pd.DataFrame], n_boot: int = 400, seed: int = 3) -> list[tuple]:
    """(n, diff, lo, hi) of A against B from Table I's bootstrap, the claims and the oracle gap, rounded as
    the oracle gap prints them."""
    row = stats.bootstrap_table(results, "B", "nll", n_boot, seed).set_index("method").loc["A"]
    _, details = decide_claims([Claim("X", "A beats B", (Comparison("A", "B"),))], results, n_boot, seed)
    d = details.iloc[0]
    text = stats.oracle_gap(results, "B", 20, n_boot, seed, fixed=("A",))
    found = re.search(r"= ([-+][\d.]+) nats.*\[([-+][\d.]+), ([-+][\d.]+)\] over (\d+) episodes", text)
    assert found is not None, text
    gap = (int(found[4]), *(float(found[i]) for i in (1, 2, 3)))
    return [
        (int(row["n_episodes"]), *(round(row[c], 3) for c in ("mean_diff", "ci_lo", "ci_hi"))),
        (int(d["n_paired"]), *(round(d[c], 3) for c in ("diff", "ci_lo", "ci_hi"))),
        gap,
    ]


# The episodes outside the shared seeds carry values far from the shared ones: any other pairing (all of
# one method's episodes, a union, a positional match) would move the difference by whole nats.
SHARED_A = [14.1, 13.2, 15.3, 12.9, 14.4, 13.8, 15.0, 14.6, 13.1, 14.9, 12.7, 13.6]
SHARED_B = [14.5, 13.0, 15.9, 13.4, 14.7, 14.5, 15.2, 15.3, 13.2, 15.6, 13.1, 14.0]
CASES = {
    # Nested, as with the profiles' counts: B (learned) runs the first 12 of A's (rule-based) 15.
    "nested": (list(range(15)), list(range(12)), SHARED_A + [40.0, 41.0, 42.0], SHARED_B),
    # Overlapping only: A runs 0..13, B runs 2..15 (e.g. a re-run that dropped episodes).
    "overlap": (list(range(14)), list(range(2, 16)), [40.0, 41.0] + SHARED_A, SHARED_B + [-9.0, -8.0]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bootstrap_claims_and_oracle_gap_pair_the_same_episodes(case):
    seeds_a, seeds_b, nll_a, nll_b = CASES[case]
    # Rows in different orders: pairing goes by seed, not by row.
    results = {"A": _nll(seeds_a, nll_a).iloc[::-1], "B": _nll(seeds_b, nll_b)}
    boot, claim, gap = _three_ways(results)
    assert boot == claim == gap
    n, diff, _, _ = boot
    assert n == 12 and diff == round(float(np.mean(np.subtract(SHARED_A, SHARED_B))), 3)
    paired = stats.pair_episodes(results, "nll")
    assert len(paired) == 12 and list(paired["A"]) == SHARED_A and list(paired["B"]) == SHARED_B


def test_bootstrap_claims_and_oracle_gap_all_refuse_disjoint_seeds():
    results = {"A": _nll(list(range(12)), SHARED_A), "B": _nll(list(range(100, 112)), SHARED_B)}
    message = "'A' and 'B' share no episode seed"
    with pytest.raises(ValueError, match=message):
        stats.bootstrap_table(results, "B", "nll", 100, 0)
    with pytest.raises(ValueError, match=message):
        decide_claims([Claim("X", "A beats B", (Comparison("A", "B"),))], results, 100, 0)
    with pytest.raises(ValueError, match=message):
        stats.oracle_gap(results, "B", 20, 100, 0, fixed=("A",))


def test_bootstrap_identical_arrays_is_zero():
    a = np.array([1.0, 2.0, 5.0, 7.0])
    assert stats.paired_bootstrap_ci(a, a.copy(), 500, np.random.default_rng(0)) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("shift", [-3.0, 0.5, 10.0])
def test_bootstrap_covers_known_shift(shift):
    rng = np.random.default_rng(1)
    b = rng.normal(14.0, 1.0, size=40)
    a = b + shift + rng.normal(0.0, 0.1, size=40)
    mean, lo, hi = stats.paired_bootstrap_ci(a, b, 2000, np.random.default_rng(2))
    assert lo <= shift <= hi
    assert lo < mean < hi
    assert hi - lo < 0.2  # paired: the large shared episode variance cancels


def test_bootstrap_is_seeded_and_inputs_unmodified():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=7), rng.normal(size=7)
    a0, b0 = a.copy(), b.copy()
    r1 = stats.paired_bootstrap_ci(a, b, 300, np.random.default_rng(42))
    r2 = stats.paired_bootstrap_ci(a, b, 300, np.random.default_rng(42))
    r3 = stats.paired_bootstrap_ci(a, b, 300, np.random.default_rng(43))
    assert r1 == r2 and r1 != r3
    np.testing.assert_array_equal(a, a0)
    np.testing.assert_array_equal(b, b0)


@pytest.mark.parametrize(
    "a, b, n_boot",
    [(np.zeros(3), np.zeros(4), 10), (np.zeros((2, 2)), np.zeros((2, 2)), 10), (np.zeros(3), np.zeros(3), 0)],
)
def test_bootstrap_bad_input_raises(a, b, n_boot):
    with pytest.raises(ValueError):
        stats.paired_bootstrap_ci(a, b, n_boot, np.random.default_rng(0))


def test_bootstrap_table_pairs_by_seed():
    ref = _episodes([1.0] * 6, [10.0, 11.0, 12.0, 13.0, 14.0, 15.0], [1.0] * 6, seeds=[5, 6, 7, 8, 9, 10])
    worse = ref.assign(nll=ref["nll"] + 2.0).iloc[::-1].reset_index(drop=True)  # shuffled rows, same seeds
    same = ref.copy()
    res = {"VBLL": ref, "Worse": worse, "Same": same}
    bt = stats.bootstrap_table(res, reference="VBLL", metric="nll", n_boot=500, seed=0)
    f = bt.set_index("method")
    assert list(bt["method"]) == ["Same", "Worse"]
    assert f.loc["Worse", "mean_diff"] == pytest.approx(2.0)
    assert f.loc["Worse", "ci_lo"] == pytest.approx(2.0) and bool(f.loc["Worse", "excludes_zero"])
    assert not bool(f.loc["Same", "excludes_zero"])
    again = stats.bootstrap_table(dict(reversed(list(res.items()))), "VBLL", "nll", 500, 0)
    pd.testing.assert_frame_equal(bt, again)
    md = stats.bootstrap_markdown(bt)
    # Six episodes exclude 0 numerically, but no verdict is drawn from fewer than 10.
    assert "| Worse | +2.000 | [+2.000, +2.000] | n < 10: no verdict | 6 |" in md
    assert "yes" not in md


def test_bootstrap_markdown_says_yes_or_no_from_ten_paired_episodes():
    ref = _episodes([1.0] * 10, list(np.linspace(10.0, 15.0, 10)), [1.0] * 10, seeds=list(range(10)))
    res = {"VBLL": ref, "Worse": ref.assign(nll=ref["nll"] + 2.0), "Same": ref.copy()}
    md = stats.bootstrap_markdown(stats.bootstrap_table(res, "VBLL", "nll", 500, 0))
    assert "| Worse | +2.000 | [+2.000, +2.000] | yes | 10 |" in md
    assert "| Same | +0.000 | [+0.000, +0.000] | no | 10 |" in md


def test_bootstrap_table_pairs_the_episodes_two_methods_share():
    """A rule-based row may run more paired episodes than the reference: only the shared ones count, and
    the extra episodes change nothing."""
    ref = _episodes([1.0] * 3, [10.0, 11.0, 12.0], [1.0] * 3, seeds=[0, 1, 2])
    longer = _episodes([1.0] * 5, [11.0, 12.0, 13.0, 0.0, 0.0], [1.0] * 5, seeds=[0, 1, 2, 3, 4])
    row = stats.bootstrap_table({"VBLL": ref, "Longer": longer}, n_boot=200).iloc[0]
    assert row["n_episodes"] == 3 and row["mean_diff"] == pytest.approx(1.0)
    assert (row["ci_lo"], row["ci_hi"]) == pytest.approx((1.0, 1.0))


def test_bootstrap_table_rejects_disjoint_seeds_and_bad_inputs():
    ref = _episodes([1.0, 2.0], [1.0, 2.0], [1.0, 2.0])
    other = _episodes([1.0, 2.0], [1.0, 2.0], [1.0, 2.0], seeds=[5, 7])
    with pytest.raises(ValueError, match="'Other' and 'VBLL' share no episode seed"):
        stats.bootstrap_table({"VBLL": ref, "Other": other}, n_boot=100)
    with pytest.raises(ValueError, match="'Other'.* repeats an episode seed"):
        stats.bootstrap_table({"VBLL": ref, "Other": other.assign(seed=[0, 0])}, n_boot=100)
    with pytest.raises(ValueError, match="metric"):
        stats.bootstrap_table({"VBLL": ref}, metric="mse", n_boot=100)
    with pytest.raises(ValueError, match="'VBLL'"):
        stats.bootstrap_table({"Other": other}, n_boot=100)


def test_oracle_gap_names_the_best_fixed_row_and_the_paired_gap():
    res = {
        "Track-rule": _episodes([1.0, 1.0, 1.0], [12.0, 13.0, 14.0], [1.0] * 3),
        "Reacq-rule": _episodes([1.0, 1.0, 1.0], [13.0, 14.0, 15.0], [1.0] * 3),
        "Explore-rule": _episodes([1.0, 1.0, 1.0], [12.5, 13.5, 14.5], [1.0] * 3),
        "Oracle (ours)": _episodes([1.0, 1.0, 1.0], [11.5, 12.5, 13.5], [1.0] * 3),
    }
    text = stats.oracle_gap(res, "Oracle (ours)", 20, 200, 0)
    assert "Best fixed rule row: Track-rule, NLL 13.000" in text and "H = 20 steps" in text
    assert "= +0.500 nats" in text and "[+0.500, +0.500]" in text and "over 3 episodes" in text
    # Fixed rows with more episodes than the oracle: the best one is chosen, and compared, on the oracle's.
    longer = {
        m: pd.concat([df, _episodes([1.0], [0.0 if m == "Reacq-rule" else 20.0], [1.0], seeds=[3])])
        for m, df in res.items()
        if m != "Oracle (ours)"
    }
    text = stats.oracle_gap({**res, **longer}, "Oracle (ours)", 20, 200, 0)
    assert "Best fixed rule row: Track-rule, NLL 13.000" in text and "over 3 episodes" in text
    res["Oracle (ours)"] = res["Oracle (ours)"].assign(seed=[5, 6, 7])
    with pytest.raises(ValueError, match="'Explore-rule' and 'Oracle \\(ours\\)' share no episode seed"):
        stats.oracle_gap(res, "Oracle (ours)", 20, 200, 0)


# --- The statistics against independent computations, and every refusal's message (issue 20 item 9) ---


def _percentile_by_hand(values: list[float], q: float) -> float:
    """numpy's default ('linear') percentile written out: interpolate at position (n - 1) q / 100."""
    x = sorted(values)
    h = (len(x) - 1) * q / 100.0
    k = int(np.floor(h))
    return x[k] if k + 1 == len(x) else x[k] + (h - k) * (x[k + 1] - x[k])


def _bootstrap_by_hand(a, b, n_boot: int, seed: int, statistic) -> tuple[float, float]:
    """The 2.5 / 97.5 percentiles of `statistic` over resamples, one plain loop per resample; the indices are
    the documented draw (one `integers(0, E, size=(n_boot, E))` call of a fresh generator)."""
    E = len(a)
    idx = np.random.default_rng(seed).integers(0, E, size=(n_boot, E))
    values = [statistic([a[i] for i in row], [b[i] for i in row]) for row in idx]
    return _percentile_by_hand(values, 2.5), _percentile_by_hand(values, 97.5)


def _mean_difference(x: list[float], y: list[float]) -> float:
    return math.fsum(xi - yi for xi, yi in zip(x, y, strict=True)) / len(x)


def _ratio_of_means(x: list[float], y: list[float]) -> float:
    return math.fsum(x) / math.fsum(y) - 1.0


A13 = [14.2, 13.1, 15.7, 12.4, 14.9, 13.3, 16.0, 14.4, 12.8, 15.1, 13.9, 14.6, 13.0]
B13 = [13.9, 13.5, 15.0, 12.9, 14.1, 13.6, 15.2, 14.8, 12.2, 15.3, 13.1, 14.0, 13.4]


@pytest.mark.parametrize("n_boot", [1, 2, 7, 500])
@pytest.mark.parametrize("seed", [0, 11])
def test_bootstrap_interval_is_the_percentiles_of_the_resampled_mean_differences(n_boot, seed):
    diff, lo, hi = stats.paired_bootstrap_ci(
        np.array(A13), np.array(B13), n_boot, np.random.default_rng(seed)
    )
    lo_hand, hi_hand = _bootstrap_by_hand(A13, B13, n_boot, seed, _mean_difference)
    assert diff == pytest.approx(_mean_difference(A13, B13), abs=1e-12)
    assert (lo, hi) == pytest.approx((lo_hand, hi_hand), abs=1e-12)
    assert all(isinstance(v, float) for v in (diff, lo, hi))


@pytest.mark.parametrize("n_boot", [1, 7, 500])
def test_ratio_interval_is_the_percentiles_of_the_resampled_ratio_of_means(n_boot):
    """Step times under 1 ms (0.6-0.8 ms): any positive reference is a valid one."""
    a, b = [x / 18.0 for x in A13], [x / 20.0 for x in B13]
    overhead, lo, hi = stats.paired_ratio_ci(np.array(a), np.array(b), n_boot, np.random.default_rng(5))
    lo_hand, hi_hand = _bootstrap_by_hand(a, b, n_boot, 5, _ratio_of_means)
    assert overhead == pytest.approx(_ratio_of_means(a, b), abs=1e-12)
    assert (lo, hi) == pytest.approx((lo_hand, hi_hand), abs=1e-12)


def test_ratio_of_a_constant_factor_is_that_factor_on_every_resample():
    b = np.array(B13)
    overhead, lo, hi = stats.paired_ratio_ci(1.3 * b, b, 200, np.random.default_rng(0))
    assert (overhead, lo, hi) == pytest.approx((0.3, 0.3, 0.3), abs=1e-12)


@pytest.mark.parametrize("interval", [stats.paired_bootstrap_ci, stats.paired_ratio_ci])
def test_intervals_compute_in_float64_whatever_the_input_dtype(interval):
    """float32, int and list inputs give the interval of the same values as float64 arrays, bit for bit."""
    a32 = np.array(A13, dtype=np.float32)
    b32 = np.array(B13, dtype=np.float32)
    want = interval(a32.astype(np.float64), b32.astype(np.float64), 300, np.random.default_rng(4))
    for a, b in [(a32, b32), (a32, b32.astype(np.float64)), (a32.astype(np.float64), b32)]:
        assert interval(a, b, 300, np.random.default_rng(4)) == want
    ints = [3, 4, 6, 2, 5, 7, 4, 3, 6, 5]
    as_floats = interval(
        np.array(ints, dtype=np.float64), np.array(ints[::-1], float), 50, np.random.default_rng(1)
    )
    assert interval(ints, ints[::-1], 50, np.random.default_rng(1)) == as_floats


def test_one_episode_and_numpy_integer_resample_counts_are_accepted():
    assert stats.paired_bootstrap_ci(np.array([3.0]), np.array([1.0]), 4, np.random.default_rng(0)) == (
        2.0,
        2.0,
        2.0,
    )
    assert stats.paired_ratio_ci(np.array([3.0]), np.array([2.0]), np.int64(3), np.random.default_rng(0)) == (
        0.5,
        0.5,
        0.5,
    )


SHAPES = "a and b must have the same shape (E,) with E >= 1, got "


@pytest.mark.parametrize("interval", [stats.paired_bootstrap_ci, stats.paired_ratio_ci])
@pytest.mark.parametrize(
    ("a", "b", "n_boot", "message"),
    [
        (np.ones(3), np.ones(4), 10, SHAPES + "(3,) and (4,)"),
        (np.ones(3), np.ones(1), 10, SHAPES + "(3,) and (1,)"),  # would broadcast
        (np.ones(0), np.ones(0), 10, SHAPES + "(0,) and (0,)"),
        (np.ones((2, 2)), np.ones((2, 2)), 10, SHAPES + "(2, 2) and (2, 2)"),
        (np.array([1.0, np.nan]), np.ones(2), 10, "a and b must be finite"),
        (np.ones(2), np.array([np.inf, 1.0]), 10, "a and b must be finite"),
        (np.ones(2), np.ones(2), 0, "n_boot must be a positive int, got 0"),
        (np.ones(2), np.ones(2), 2.5, "n_boot must be a positive int, got 2.5"),
        (np.ones(2), np.ones(2), True, "n_boot must be a positive int, got True"),
    ],
)
def test_intervals_refuse_bad_input_naming_it(interval, a, b, n_boot, message):
    with pytest.raises(ValueError) as err:
        interval(a, b, n_boot, np.random.default_rng(0))
    assert str(err.value) == message


@pytest.mark.parametrize("b", [[1.0, 0.0, 2.0], [1.0, -1.0, 2.0]])
def test_ratio_refuses_a_reference_value_that_is_not_positive(b):
    with pytest.raises(ValueError) as err:
        stats.paired_ratio_ci(np.ones(3), np.array(b), 10, np.random.default_rng(0))
    assert str(err.value) == "b must be > 0 (the reference of a ratio)"


def test_one_episode_is_a_valid_result_and_is_returned_as_given():
    df = _nll([7], [12.0])
    assert stats.episode_values({"A": df}, "A", "A row") is df


@pytest.mark.parametrize(
    ("results", "message"),
    [
        ({"B": _nll([0], [1.0])}, "results lack method 'A' (row 'A row'); have ['B']"),
        ({"A": _nll([0], [1.0]).drop(columns="entropy")}, "results['A'] lacks columns ['entropy']"),
        (
            {"A": pd.DataFrame({"rmse": [1.0], "nll": [1.0]})},
            "results['A'] lacks columns ['seed', 'entropy']",
        ),
        ({"A": _nll([0], [1.0]).iloc[:0]}, "results['A'] has no episodes"),
        (
            {"A": _nll([4, 9], [1.0, np.nan])},
            "results['A'] has a NaN or infinite 'nll' (episode seeds [4, 9])",
        ),
        (
            {"A": _episodes([1.0, -np.inf], [1.0, 2.0], [1.0, 1.0], seeds=["s:1", "s:2"])},
            "results['A'] has a NaN or infinite 'rmse' (episode seeds ['s:1', 's:2'])",
        ),
        # A column of Python objects (None for a missing value) is checked as float64, not passed on.
        (
            {"A": _nll([0, 1], pd.Series([1.0, None], dtype=object))},
            "results['A'] has a NaN or infinite 'nll' (episode seeds [0, 1])",
        ),
    ],
)
def test_episode_values_refuses_naming_the_method(results, message):
    with pytest.raises(ValueError) as err:
        stats.episode_values(results, "A", "A row")
    assert str(err.value) == message


def test_pairs_are_indexed_by_seed():
    paired = stats.pair_episodes({"A": _nll([2, 1], [1.0, 2.0]), "B": _nll([1, 2], [3.0, 4.0])}, "nll")
    assert paired.index.name == "seed"
    pd.testing.assert_frame_equal(
        paired, pd.DataFrame({"A": [2.0, 1.0], "B": [3.0, 4.0]}, index=pd.Index([1, 2], name="seed"))
    )


def test_pairing_without_shared_seeds_says_how_many_each_ran_and_why():
    episodes = {"A": _nll([0, 1], [1.0, 2.0]), "B": _nll([5, 6, 7], [1.0, 2.0, 3.0])}
    with pytest.raises(ValueError) as err:
        stats.pair_episodes(episodes, "nll")
    assert str(err.value) == (
        "'A' and 'B' share no episode seed (episodes: 2 for 'A', 3 for 'B'): they were not run on the same "
        "paired seeds (rollout.paired_seeds of one evaluation.seed)"
    )


def _results13(**extra: list[float]) -> dict[str, pd.DataFrame]:
    out = {"VBLL": _nll(list(range(13)), B13)}
    out.update({name: _nll(list(range(13)), nll) for name, nll in extra.items()})
    return out


def test_bootstrap_table_rows_are_the_paired_intervals_and_the_defaults_are_2000_resamples_seed_0():
    """Continuous values: with A13's one-decimal values the resampled means tie, and 2001 resamples or a
    shifted percentile could land on the same value."""
    rng = np.random.default_rng(8)
    a = list(rng.normal(14.0, 1.0, 13))
    b = list(rng.normal(14.2, 1.0, 13))
    frame = stats.bootstrap_table({"VBLL": _nll(list(range(13)), b), "A": _nll(list(range(13)), a)})
    assert list(frame.columns) == [
        "method", "reference", "metric", "mean_diff", "ci_lo", "ci_hi", "excludes_zero", "n_episodes"
    ]  # fmt: skip
    row = frame.iloc[0]
    lo, hi = _bootstrap_by_hand(a, b, 2000, 0, _mean_difference)
    assert (row["method"], row["reference"], row["metric"], row["n_episodes"]) == ("A", "VBLL", "nll", 13)
    assert (row["mean_diff"], row["ci_lo"], row["ci_hi"]) == pytest.approx(
        (_mean_difference(a, b), lo, hi), abs=1e-12
    )
    for n_boot, seed in [(2001, 0), (2000, 1)]:
        assert (lo, hi) != pytest.approx(_bootstrap_by_hand(a, b, n_boot, seed, _mean_difference), abs=1e-12)
    assert row["excludes_zero"] == (lo > 0 or hi < 0)


@pytest.mark.parametrize(
    ("shift", "excludes"),
    [
        (0.5, True),  # constant difference 0.5: the interval is [0.5, 0.5], above 0 (but below 1)
        (-0.5, True),
        (0.0, False),  # [0, 0]: touches 0 at both ends
    ],
)
def test_excludes_zero_on_constant_differences(shift, excludes):
    frame = stats.bootstrap_table(_results13(A=[b + shift for b in B13]), n_boot=100)
    row = frame.iloc[0]
    assert (row["ci_lo"], row["ci_hi"]) == pytest.approx((shift, shift), abs=1e-12)
    assert bool(row["excludes_zero"]) is excludes


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_interval_with_one_end_exactly_at_zero_does_not_exclude_it(sign):
    """39 equal pairs and one that differs: over a third of the resamples miss it, so one end is exactly 0."""
    ref = [10.0 + i for i in range(40)]
    other = ref[:-1] + [ref[-1] + sign]
    frame = stats.bootstrap_table(
        {"VBLL": _nll(list(range(40)), ref), "A": _nll(list(range(40)), other)}, n_boot=400
    )
    row = frame.iloc[0]
    touching, far = (row["ci_lo"], row["ci_hi"]) if sign > 0 else (row["ci_hi"], row["ci_lo"])
    assert touching == 0.0 and sign * far > 0
    assert not bool(row["excludes_zero"])


def test_bootstrap_table_of_the_reference_alone_is_empty_with_its_columns():
    frame = stats.bootstrap_table({"VBLL": _nll([0, 1], [1.0, 2.0])}, n_boot=10)
    assert len(frame) == 0 and list(frame.columns) == [
        "method", "reference", "metric", "mean_diff", "ci_lo", "ci_hi", "excludes_zero", "n_episodes"
    ]  # fmt: skip


def test_bootstrap_table_names_a_missing_reference():
    with pytest.raises(ValueError) as err:
        stats.bootstrap_table({"Other": _nll([0], [1.0])}, n_boot=10)
    assert str(err.value) == "results lack method 'VBLL' (row 'VBLL'); have ['Other']"


def test_bootstrap_markdown_is_the_documented_table():
    frame = pd.DataFrame(
        [
            ["A", "Ref", "rmse", -1.23456, -2.0, -0.5, True, 12],
            ["B", "Ref", "rmse", 0.25, -0.125, 0.625, False, 10],
            ["C", "Ref", "rmse", 3.0, 2.0, 4.0, True, 9],
        ],
        columns=[
            "method",
            "reference",
            "metric",
            "mean_diff",
            "ci_lo",
            "ci_hi",
            "excludes_zero",
            "n_episodes",
        ],
    )
    assert stats.bootstrap_markdown(frame) == (
        "| Method | RMSE - Ref | 95 % CI | excludes 0 | episodes |\n"
        "|---|:---:|:---:|:---:|:---:|\n"
        "| A | -1.235 | [-2.000, -0.500] | yes | 12 |\n"
        "| B | +0.250 | [-0.125, +0.625] | no | 10 |\n"
        "| C | +3.000 | [+2.000, +4.000] | n < 10: no verdict | 9 |\n"
    )
    one = frame.iloc[[1]].assign(reference="VBLL", metric="entropy")
    assert stats.bootstrap_markdown(one) == (
        "| Method | Entropy - VBLL | 95 % CI | excludes 0 | episodes |\n"
        "|---|:---:|:---:|:---:|:---:|\n"
        "| B | +0.250 | [-0.125, +0.625] | no | 10 |\n"
    )
    with pytest.raises(ValueError) as err:
        stats.bootstrap_markdown(frame.iloc[:0])
    assert str(err.value) == "bootstrap table is empty"


def test_oracle_gap_is_the_paired_interval_of_the_best_fixed_row_minus_the_oracle():
    fixed = {"Track-rule": A13, "Reacq-rule": [x + 1.0 for x in A13], "Explore-rule": [x + 0.5 for x in B13]}
    oracle = [x - 0.4 for x in B13]
    results = {m: _nll(list(range(13)), v) for m, v in fixed.items()} | {
        "Oracle": _nll(list(range(13)), oracle)
    }
    best = min(fixed, key=lambda m: math.fsum(fixed[m]))
    gap = _mean_difference(fixed[best], oracle)
    lo, hi = _bootstrap_by_hand(fixed[best], oracle, 300, 7, _mean_difference)
    assert stats.oracle_gap(results, "Oracle", 5, 300, 7) == (
        f"Best fixed rule row: {best}, NLL {np.mean(fixed[best]):.3f}. Oracle (H = 5 steps): NLL "
        f"{np.mean(oracle):.3f}. Gap NLL({best}) - NLL(oracle) = {gap:+.3f} nats, paired bootstrap 95 % "
        f"interval [{lo:+.3f}, {hi:+.3f}] over 13 episodes: the most choosing among the experts gained at "
        "this look-ahead (positive: the oracle is better)."
    )
    with pytest.raises(ValueError) as err:
        stats.oracle_gap({m: df for m, df in results.items() if m != "Reacq-rule"}, "Oracle", 5, 300, 7)
    assert str(err.value) == (
        "results lack method 'Reacq-rule' (row 'Reacq-rule'); have ['Explore-rule', 'Oracle', 'Track-rule']"
    )


def test_one_sample_interval_is_the_paired_one_against_zeros():
    x = np.array([13.1, 14.2, 12.9, 15.0, 14.4])
    got = stats.bootstrap_mean_ci(x, 300, np.random.default_rng(5))
    assert got == stats.paired_bootstrap_ci(x, np.zeros(5), 300, np.random.default_rng(5))
    assert got[0] == pytest.approx(x.mean())


@pytest.mark.parametrize("n_boot", [1, 7, 500])
def test_ratio_of_sums_interval_matches_a_plain_loop(n_boot):
    num = np.array([0.0, 2.0, 1.0, 0.0, 3.0])
    den = np.array([0.0, 4.0, 1.0, 2.0, 3.0])
    ratio, lo, hi = stats.bootstrap_ratio_ci(num, den, n_boot, np.random.default_rng(11))
    idx = np.random.default_rng(11).integers(0, 5, size=(n_boot, 5))
    loop = [num[row].sum() / den[row].sum() for row in idx if den[row].sum() > 0]
    assert ratio == pytest.approx(6.0 / 10.0)
    assert (lo, hi) == pytest.approx(tuple(np.percentile(loop, [2.5, 97.5])))


def test_ratio_of_sums_without_events_is_nan_and_refuses_bad_counts():
    assert all(
        math.isnan(v) for v in stats.bootstrap_ratio_ci(np.zeros(3), np.zeros(3), 10, np.random.default_rng())
    )
    with pytest.raises(ValueError, match="0 <= num <= den"):
        stats.bootstrap_ratio_ci(np.array([2.0]), np.array([1.0]), 10, np.random.default_rng())
