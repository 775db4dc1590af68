"""Tests for components/reports/tables.py.

Hand-made results with a known ordering check where bold and underline go; the std convention (ddof = 1,
0.0 for one episode); the LaTeX skeleton; loud failures on missing methods and NaN; the bootstrap's
degenerate case, its coverage of a known shift and its seeding; and the join with the paper's numbers.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from components.reports import tables

PAPER_CSV = """table,block,method,rmse_mean,rmse_std,nll_mean,nll_std,entropy
I,rule,A,10.0,1.0,5.0,0.5,4.0
II,strategy,VBLL-Greedy,500.29,102.79,14.98,0.35,13.48
III,lambda,0,500.29,102.79,14.98,0.35,13.48
III,lambda,0.1,490.55,117.29,14.36,1.30,13.19
"""


def _episodes(rmse, nll, entropy, seeds=None) -> pd.DataFrame:
    n = len(rmse)
    return pd.DataFrame(
        {"seed": list(range(n)) if seeds is None else seeds, "rmse": rmse, "nll": nll, "entropy": entropy}
    )


@pytest.fixture()
def results() -> dict[str, pd.DataFrame]:
    # Block 1: RMSE order A < B < C; NLL order C < A < B; entropy A == B < C (tie).
    # Block 2: a single row D.
    return {
        "A": _episodes([1.0, 3.0], [5.0, 5.0], [1.0, 1.0]),
        "B": _episodes([2.0, 4.0], [6.0, 6.0], [1.0, 1.0]),
        "C": _episodes([3.0, 5.0], [4.0, 4.0], [2.0, 2.0]),
        "D": _episodes([9.0, 9.0], [9.0, 9.0], [9.0, 9.0]),
        "unused": _episodes([0.0], [0.0], [0.0]),
    }


BLOCKS = (("First & one", ("A", "B", "C")), ("Second", (("Dee", "D"),)))


def test_aggregates_and_sample_std(results):
    t = tables.build_table(results, BLOCKS, "I")
    f = t.frame.set_index("method")
    assert list(t.frame["method"]) == ["A", "B", "C", "Dee"]
    assert f.loc["A", "rmse_mean"] == pytest.approx(2.0)
    assert f.loc["A", "rmse_std"] == pytest.approx(math.sqrt(2.0))  # ddof = 1: ((1)^2 + (1)^2) / 1
    assert f.loc["Dee", "nll_std"] == 0.0
    assert f.loc["Dee", "block"] == "Second"
    assert (t.frame["n_episodes"] == 2).all()
    assert list(t.frame.columns) == list(tables.COLUMNS)


def test_single_episode_std_is_zero():
    t = tables.build_table({"A": _episodes([3.0], [2.0], [1.0])}, ((None, ("A",)),), "II")
    assert t.frame.loc[0, "rmse_std"] == 0.0 and t.frame.loc[0, "nll_std"] == 0.0


def test_markdown_marks_best_and_second(results):
    md = tables.build_table(results, BLOCKS, "I").to_markdown()
    lines = {line.split(" | ")[0].strip("| "): line for line in md.splitlines()}
    assert "**2.00 ± 1.41**" in lines["A"]  # best RMSE
    assert "<u>3.00 ± 1.41</u>" in lines["B"]  # second RMSE
    assert "**" not in lines["C"].split(" | ")[1] and "<u>" not in lines["C"].split(" | ")[1]
    assert "**4.00 ± 0.00**" in lines["C"]  # best NLL
    assert "<u>5.00 ± 0.00</u>" in lines["A"]  # second NLL
    # entropy tie: A and B both bold, C (next distinct value) underlined
    assert lines["A"].rstrip(" |").endswith("**1.00**")
    assert lines["B"].rstrip(" |").endswith("**1.00**")
    assert lines["C"].rstrip(" |").endswith("<u>2.00</u>")
    # single-row block: bold, never underlined
    assert "**9.00 ± 0.00**" in lines["Dee"] and "<u>" not in lines["Dee"]
    assert "| *First & one* |" in md


def test_latex_layout(results):
    tex = tables.build_table(results, BLOCKS, "I", caption="cap", label="tab:x").to_latex()
    for token in ("\\toprule", "\\midrule", "\\bottomrule", "\\begin{tabular}{lccc}", "\\label{tab:x}"):
        assert token in tex
    assert tex.index("\\toprule") < tex.index("\\midrule") < tex.index("\\bottomrule")
    assert "\\multicolumn{4}{l}{\\textit{First \\& one}} \\\\" in tex
    row_a = next(line for line in tex.splitlines() if line.startswith("A &"))
    assert "$\\mathbf{2.00 \\pm 1.41}$" in row_a
    assert "$\\underline{5.00 \\pm 0.00}$" in row_a
    assert row_a.endswith("$\\mathbf{1.00}$ \\\\")
    row_c = next(line for line in tex.splitlines() if line.startswith("C &"))
    assert "$4.00 \\pm 1.41$" in row_c  # unmarked cells are plain math
    assert tex.count("\\midrule") == 2


def test_blocks_hidden_for_tables_ii_and_iii(results):
    t = tables.build_table(
        results, ((None, ("A", "B")),), "II", row_header="Selection Strategy", show_blocks=False
    )
    assert "multicolumn" not in t.to_latex()
    assert t.to_markdown().splitlines()[0].startswith("| Selection Strategy |")
    assert len(t.to_markdown().strip().splitlines()) == 4


def test_csv_round_trips(results):
    t = tables.build_table(results, BLOCKS, "I")
    back = pd.read_csv(pd.io.common.StringIO(t.to_csv()))
    pd.testing.assert_frame_equal(back, t.frame, check_dtype=False)


def test_missing_method_raises(results):
    del results["B"]
    with pytest.raises(ValueError, match="'B'"):
        tables.build_table(results, BLOCKS, "I")


@pytest.mark.parametrize("column", ["rmse", "nll", "entropy"])
def test_nan_metric_raises(results, column):
    results["C"].loc[1, column] = np.nan
    with pytest.raises(ValueError, match=f"'C'.*'{column}'"):
        tables.build_table(results, BLOCKS, "I")


def test_missing_column_and_duplicate_label_raise(results):
    with pytest.raises(ValueError, match="lacks columns"):
        tables.build_table({"A": results["A"].drop(columns="nll")}, ((None, ("A",)),), "II")
    with pytest.raises(ValueError, match="more than once"):
        tables.build_table(results, ((None, ("A", ("A", "B"))),), "II")


def test_layouts_match_the_paper():
    names = [[r if isinstance(r, str) else r[0] for r in rows] for _, rows in tables.TABLE_I_BLOCKS]
    assert [len(n) for n in names] == [5, 7, 3]
    assert names[0][-1] == "VBLL-rule" and names[1][0] == "MATT-Diff" and names[2][-1] == "VBLL"
    [(_, rows_ii)] = tables.TABLE_II_BLOCKS
    assert [r[0] for r in rows_ii] == ["VBLL-Greedy", "VBLL-UCB", "VBLL-TS", "VBLL-LCB"]
    [(_, rows_iii)] = tables.table_iii_blocks((0.0, 0.1, 1.0, 3.0))
    assert [r[0] for r in rows_iii] == ["0 (Greedy)", "0.1", "1", "3"]
    assert rows_iii[1][1] == "VBLL lambda=0.1"


def test_table_iii_and_paper_comparison(tmp_path):
    path = tmp_path / "paper.csv"
    path.write_text(PAPER_CSV)
    res = {
        "VBLL lambda=0": _episodes([500.0, 501.0], [15.0, 15.0], [13.0, 13.0]),
        "VBLL lambda=0.1": _episodes([490.0, 491.0], [14.0, 14.0], [13.0, 13.0]),
        "VBLL lambda=0.5": _episodes([480.0, 481.0], [14.0, 14.0], [13.0, 13.0]),
    }
    t = tables.table_iii(res, (0.0, 0.1, 0.5))
    assert "$\\lambda$ & RMSE" in t.to_latex()
    cmp = tables.paper_comparison(t, path)
    assert list(cmp["method"]) == ["0 (Greedy)", "0.1", "0.5"]
    assert cmp.loc[0, "paper_nll_mean"] == pytest.approx(14.98)
    assert cmp.loc[1, "d_rmse"] == pytest.approx(490.5 - 490.55)
    assert math.isnan(cmp.loc[2, "paper_rmse_mean"])
    assert (cmp["table"] == "III").all()


def test_paper_comparison_on_real_csv(results, shared_data):
    path = shared_data / "paper_tables.csv"
    if not path.exists():
        pytest.skip("shared paper_tables.csv not present")
    res = {name: results["A"] for _, rows in tables.TABLE_I_BLOCKS for name in rows}
    cmp = tables.paper_comparison(tables.table_i(res), path)
    assert len(cmp) == 15 and cmp["paper_rmse_mean"].notna().all()
    assert cmp.set_index("method").loc["VBLL", "paper_nll_mean"] == pytest.approx(14.06)


def test_bootstrap_identical_arrays_is_zero():
    a = np.array([1.0, 2.0, 5.0, 7.0])
    assert tables.paired_bootstrap_ci(a, a.copy(), 500, np.random.default_rng(0)) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("shift", [-3.0, 0.5, 10.0])
def test_bootstrap_covers_known_shift(shift):
    rng = np.random.default_rng(1)
    b = rng.normal(14.0, 1.0, size=40)
    a = b + shift + rng.normal(0.0, 0.1, size=40)
    mean, lo, hi = tables.paired_bootstrap_ci(a, b, 2000, np.random.default_rng(2))
    assert lo <= shift <= hi
    assert lo < mean < hi
    assert hi - lo < 0.2  # paired: the large shared episode variance cancels


def test_bootstrap_is_seeded_and_inputs_unmodified():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=7), rng.normal(size=7)
    a0, b0 = a.copy(), b.copy()
    r1 = tables.paired_bootstrap_ci(a, b, 300, np.random.default_rng(42))
    r2 = tables.paired_bootstrap_ci(a, b, 300, np.random.default_rng(42))
    r3 = tables.paired_bootstrap_ci(a, b, 300, np.random.default_rng(43))
    assert r1 == r2 and r1 != r3
    np.testing.assert_array_equal(a, a0)
    np.testing.assert_array_equal(b, b0)


@pytest.mark.parametrize(
    "a, b, n_boot",
    [(np.zeros(3), np.zeros(4), 10), (np.zeros((2, 2)), np.zeros((2, 2)), 10), (np.zeros(3), np.zeros(3), 0)],
)
def test_bootstrap_bad_input_raises(a, b, n_boot):
    with pytest.raises(ValueError):
        tables.paired_bootstrap_ci(a, b, n_boot, np.random.default_rng(0))


def test_bootstrap_table_pairs_by_seed():
    ref = _episodes([1.0] * 6, [10.0, 11.0, 12.0, 13.0, 14.0, 15.0], [1.0] * 6, seeds=[5, 6, 7, 8, 9, 10])
    worse = ref.assign(nll=ref["nll"] + 2.0).iloc[::-1].reset_index(drop=True)  # shuffled rows, same seeds
    same = ref.copy()
    res = {"VBLL": ref, "Worse": worse, "Same": same}
    bt = tables.bootstrap_table(res, reference="VBLL", metric="nll", n_boot=500, seed=0)
    f = bt.set_index("method")
    assert list(bt["method"]) == ["Same", "Worse"]
    assert f.loc["Worse", "mean_diff"] == pytest.approx(2.0)
    assert f.loc["Worse", "ci_lo"] == pytest.approx(2.0) and bool(f.loc["Worse", "excludes_zero"])
    assert not bool(f.loc["Same", "excludes_zero"])
    again = tables.bootstrap_table(dict(reversed(list(res.items()))), "VBLL", "nll", 500, 0)
    pd.testing.assert_frame_equal(bt, again)
    md = tables.bootstrap_markdown(bt)
    assert "| Worse | +2.000 | [+2.000, +2.000] | yes | 6 |" in md


def test_bootstrap_table_rejects_unmatched_seeds():
    ref = _episodes([1.0, 2.0], [1.0, 2.0], [1.0, 2.0])
    other = _episodes([1.0, 2.0], [1.0, 2.0], [1.0, 2.0], seeds=[0, 7])
    with pytest.raises(ValueError, match="'Other'"):
        tables.bootstrap_table({"VBLL": ref, "Other": other}, n_boot=100)
    with pytest.raises(ValueError, match="metric"):
        tables.bootstrap_table({"VBLL": ref}, metric="mse", n_boot=100)
    with pytest.raises(ValueError, match="'VBLL'"):
        tables.bootstrap_table({"Other": other}, n_boot=100)


def _stats(mean, median, p95):
    return {"mean": mean, "median": median, "p95": p95}


def test_inference_table(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("method,ms_per_step\nExplore-rule,184.12\nMATT-Diff,15.21\n")
    times = {"Explore-rule": _stats(150.0, 0.2, 310.0), "VBLL": _stats(12.5, 0.01, 50.0)}
    t = tables.inference_table(times, "NVIDIA H100, torch 2.4", path, note="batched")
    assert list(t.frame["method"]) == ["Explore-rule", "VBLL"]
    assert t.frame.loc[0, "paper_ms_per_step"] == pytest.approx(184.12)
    assert math.isnan(t.frame.loc[1, "paper_ms_per_step"])
    md = t.to_markdown()
    assert "NVIDIA H100" in md and "batched" in md and "| VBLL | 12.50 | 0.01 | 50.00 |" in md
    assert "Median (ms) (ours)" in md and "95th pct." in md
    tex = t.to_latex()
    assert "\\toprule" in tex and "VBLL & 12.50 & 0.01 & 50.00 \\\\" in tex and "NVIDIA H100" in tex
    assert t.to_csv().splitlines()[0].endswith("device,note")


@pytest.mark.parametrize(
    "times, device",
    [
        ({}, "cpu"),
        ({"A": _stats(-1.0, 0.0, 1.0)}, "cpu"),
        ({"A": _stats(float("nan"), 0.0, 1.0)}, "cpu"),
        ({"A": _stats(0.0, 0.0, 0.0)}, "cpu"),
        ({"A": {"mean": 1.0}}, "cpu"),
        ({"A": _stats(1.0, 0.5, 2.0)}, "  "),
    ],
)
def test_inference_table_bad_input_raises(times, device):
    with pytest.raises(ValueError):
        tables.inference_table(times, device)


def test_step_time_stats_pool_every_step_with_its_bursts():
    """A learned method's steps: a 40 ms decision every 4th step, 0.01 ms otherwise. The mean is the
    paper's per-step figure (a quarter of the burst), the median a typical step, the 95th pct. the burst."""
    step_ms = np.tile([40.0, 0.01, 0.01, 0.01], 250)
    got = tables.step_time_stats(step_ms)
    assert got["mean"] == pytest.approx((40.0 + 0.03) / 4)
    assert got["median"] == pytest.approx(0.01)
    assert got["p95"] == pytest.approx(40.0)
    assert got == tables.step_time_stats(np.random.default_rng(0).permutation(step_ms))
    with pytest.raises(ValueError, match="finite"):
        tables.step_time_stats(np.array([1.0, -2.0]))
    with pytest.raises(ValueError, match="non-empty"):
        tables.step_time_stats(np.array([]))
