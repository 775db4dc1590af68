"""Tests for components/reports/stats.py: the one pairing rule, the paired bootstrap, the oracle gap.

The pairing rule on seed sets that nest (the profiles' counts), only overlap, or are disjoint; Table I's
bootstrap intervals, the claims and the oracle gap give the same pairs and the same interval on the same
inputs; the bootstrap's degenerate case, its coverage of a known shift and its seeding.
"""

from __future__ import annotations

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
