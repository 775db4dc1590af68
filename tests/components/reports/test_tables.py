"""Tests for components/reports/tables.py.

Hand-made results with a known ordering check where bold and underline go; the std convention (ddof = 1,
0.0 for one episode); the LaTeX skeleton; loud failures on missing methods and NaN; the join with the
paper's numbers; and the selection shares (mean over episodes of the selected_* fractions, in %, blank /
'-' for methods that do not select).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from components.evaluation import registry
from components.experts.experts import EXPERT_NAMES
from components.reports import records, tables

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


def test_our_rows_are_shown_but_not_ranked(results):
    """An oracle row better than every paper row must not take the paper rows' marks."""
    blocks = (("First", ("A", "B", ("Oracle", "D"))),)
    res = dict(results, D=_episodes([0.5, 0.5], [1.0, 1.0], [0.1, 0.1]))
    md = tables.build_table(res, blocks, "I", unranked={"Oracle"}).to_markdown()
    lines = {line.split(" | ")[0].strip("| "): line for line in md.splitlines()}
    assert "**2.00 ± 1.41**" in lines["A"] and "*3.00 ± 1.41*" in lines["B"]
    assert "*" not in lines["Oracle"]
    assert "0.50 ± 0.00" in lines["Oracle"]
    assert md.rstrip().endswith(f"{tables.MARKDOWN_LEGEND} {tables.UNRANKED_LEGEND}")  # the legend says so
    ranked = tables.build_table(res, blocks, "I").to_markdown()
    assert tables.UNRANKED_LEGEND not in ranked
    assert "**0.50 ± 0.00**" in ranked  # ranked, the same row takes the best mark
    with pytest.raises(ValueError, match=r"unranked rows \['Z'\]"):
        tables.build_table(res, blocks, "I", unranked={"Z"})


def test_render_table_leaves_the_specs_of_ours_unranked_and_takes_its_record(results):
    """Table I with our rows: Oracle-rule, VBLL-CF-rule, Online-VBLL-rule and VBLL-CF (`MethodSpec.ours`) are
    never marked, and the caption, label and first heading are Table I's record's."""
    layout = registry.table_i_ours()
    shares = {f"selected_{name}": 1 / 3 for name in EXPERT_NAMES}
    res = {s.name: results["A"].assign(**shares) for s in layout}
    res["Oracle-rule (ours)"] = results["D"].assign(rmse=[0.1, 0.1], **shares)  # far the best
    t = tables.render_table(layout, res)
    assert t.unranked == {
        "Oracle-rule (ours)",
        "VBLL-CF-rule (ours)",
        "Online-VBLL-rule (ours)",
        "Online-VBLL-CF-rule (ours)",
        "VBLL-CF (ours)",
    }
    rec = records.record("table_i")
    assert t.label == rec.label == "tab:main_results" and t.caption == rec.caption.format(E=2)
    assert t.row_header == rec.row_header and t.show_blocks and t.show_shares
    lines = {line.split(" | ")[0].strip("| "): line for line in t.to_markdown().splitlines()}
    assert "**2.00 ± 1.41**" in lines["Track-rule"] and "*" not in lines["Oracle-rule (ours)"]


def test_means_that_print_the_same_share_the_mark_in_markdown_and_latex():
    """Table III of the smoke run: lambda = 0.1 and 1 gave RMSE means 287.6783 and 287.6780, both printed
    287.68; ranked raw, one was italic and the other bold. As printed, both are best."""
    res = {
        "a": _episodes([287.67830391215796] * 2, [1.0, 1.0], [1.0, 1.0]),
        "b": _episodes([287.67797612302263] * 2, [2.0, 2.0], [1.0, 1.0]),
        "c": _episodes([298.8, 298.8], [3.0, 3.0], [1.0, 1.0]),
    }
    t = tables.build_table(res, ((None, ("a", "b", "c")),), "III", show_blocks=False)
    rows = {line.split(" | ")[0].strip("| "): line for line in t.to_markdown().splitlines()}
    assert "**287.68 ± 0.00**" in rows["a"] and "**287.68 ± 0.00**" in rows["b"]
    assert "*298.80 ± 0.00*" in rows["c"] and "**" not in rows["c"].split(" | ")[1]
    tex = t.to_latex()
    assert tex.count("\\mathbf{287.68 \\pm 0.00}") == 2 and "\\underline{298.80 \\pm 0.00}" in tex


def test_single_episode_std_is_zero():
    t = tables.build_table({"A": _episodes([3.0], [2.0], [1.0])}, ((None, ("A",)),), "II")
    assert t.frame.loc[0, "rmse_std"] == 0.0 and t.frame.loc[0, "nll_std"] == 0.0


def test_markdown_marks_best_and_second(results):
    md = tables.build_table(results, BLOCKS, "I").to_markdown()
    cells = {
        row[0]: row[1:]
        for row in (line.strip("|").split(" | ") for line in md.splitlines() if line.startswith("| "))
    }
    cells = {k.strip(): [c.strip() for c in v] for k, v in cells.items()}
    assert cells["A"][0] == "**2.00 ± 1.41**"  # best RMSE
    assert cells["B"][0] == "*3.00 ± 1.41*"  # second RMSE, italic (Dagster's Markdown strips <u>)
    assert cells["C"][0] == "4.00 ± 1.41"  # third: no mark
    assert cells["C"][1] == "**4.00 ± 0.00**"  # best NLL
    assert cells["A"][1] == "*5.00 ± 0.00*"  # second NLL
    # entropy tie: A and B both bold, C (next distinct value) italic
    assert cells["A"][2] == cells["B"][2] == "**1.00**"
    assert cells["C"][2] == "*2.00*"
    # single-row block: bold, never second
    assert cells["Dee"] == ["**9.00 ± 0.00**", "**9.00 ± 0.00**", "**9.00**"]
    assert "<u>" not in md and md.rstrip().endswith(tables.MARKDOWN_LEGEND)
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
    table_lines = [line for line in t.to_markdown().splitlines() if line.startswith("|")]
    assert len(table_lines) == 4  # header, rule, A, B: no block row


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


def test_layouts_render_in_the_papers_blocks_and_labels():
    """The renderer draws the registry's layouts: labels, blocks and the results key of every row."""
    names = [[label for label, _ in rows] for _, rows in tables.layout_blocks(registry.table_i())]
    assert [len(n) for n in names] == [5, 7, 3]
    assert names[0][-1] == "VBLL-rule" and names[1][0] == "MATT-Diff" and names[2][-1] == "VBLL"
    [(_, rows_ii)] = tables.layout_blocks(registry.table_ii())
    assert rows_ii == (
        ("VBLL-Greedy", "VBLL lambda=0"),
        ("VBLL-UCB", "VBLL-UCB"),
        ("VBLL-TS", "VBLL-TS"),
        ("VBLL-LCB", "VBLL"),
    )
    [(_, rows_iii)] = tables.layout_blocks(registry.table_iii((0.0, 0.1, 1.0, 3.0)))
    ours = [[label for label, _ in rows] for _, rows in tables.layout_blocks(registry.table_i_ours())]
    assert [n[: len(p)] for n, p in zip(ours, names, strict=True)] == names
    assert ours[0][-4:] == [
        "Oracle-rule (ours)",
        "VBLL-CF-rule (ours)",
        "Online-VBLL-rule (ours)",
        "Online-VBLL-CF-rule (ours)",
    ]
    assert ours[2][-1] == "VBLL-CF (ours)"
    assert len(ours[1]) == 7
    assert [r[0] for r in rows_iii] == ["0 (Greedy)", "0.1", "1", "3"]
    assert rows_iii[1][1] == "VBLL lambda=0.1"


def test_render_table_refuses_table_iv():
    with pytest.raises(ValueError, match="Tables"):
        tables.render_table(registry.table_iv(), {})


def test_table_iii_and_paper_comparison(tmp_path):
    path = tmp_path / "paper.csv"
    path.write_text(PAPER_CSV)
    res = {
        "VBLL lambda=0": _episodes([500.0, 501.0], [15.0, 15.0], [13.0, 13.0]),
        "VBLL lambda=0.1": _episodes([490.0, 491.0], [14.0, 14.0], [13.0, 13.0]),
        "VBLL lambda=0.5": _episodes([480.0, 481.0], [14.0, 14.0], [13.0, 13.0]),
    }
    t = tables.render_table(registry.table_iii((0.0, 0.1, 0.5)), res)
    assert "$\\lambda$ & RMSE" in t.to_latex()
    assert t.to_markdown().startswith("| λ | RMSE ↓ |")  # no raw LaTeX in the UI
    cmp = tables.paper_comparison(t, path)
    assert list(cmp["method"]) == ["0 (Greedy)", "0.1", "0.5"]
    assert cmp.loc[0, "paper_nll_mean"] == pytest.approx(14.98)
    assert cmp.loc[1, "d_rmse"] == pytest.approx(490.5 - 490.55)
    assert math.isnan(cmp.loc[2, "paper_rmse_mean"])
    assert (cmp["table"] == "III").all()


def test_paper_comparison_on_real_csv(results, shared_data):
    path = shared_data / "paper_tables.csv"
    layout = registry.table_i()
    shares = {f"selected_{name}": 1 / 3 for name in EXPERT_NAMES}
    res = {spec.name: results["A"].assign(**shares) for spec in layout}
    cmp = tables.paper_comparison(tables.render_table(layout, res), path)
    assert len(cmp) == 15 and cmp["paper_rmse_mean"].notna().all()
    ours = registry.table_i_ours()
    res = {spec.name: results["A"].assign(**shares) for spec in ours}
    cmp = tables.paper_comparison(tables.render_table(ours, res), path)
    paper_rows = ~cmp["method"].str.endswith(" (ours)")
    assert len(cmp) == 20 and paper_rows.sum() == 15
    assert cmp.loc[~paper_rows, "paper_rmse_mean"].isna().all()
    assert cmp.set_index("method").loc["VBLL", "paper_nll_mean"] == pytest.approx(14.06)


def _with_shares(df: pd.DataFrame, shares: list[tuple[float, float, float]]) -> pd.DataFrame:
    explore, reacquire, track = zip(*shares, strict=True)
    return df.assign(selected_explore=explore, selected_reacquire=reacquire, selected_track=track)


def test_selection_shares_in_frame_csv_and_markdown(results):
    results["A"] = _with_shares(results["A"], [(0.5, 0.25, 0.25), (0.0, 0.5, 0.5)])
    results["C"] = _with_shares(results["C"], [(0.1, 0.2, 0.7), (0.3, 0.2, 0.5)])
    results["B"] = _with_shares(results["B"], [(1.0, 0.0, 0.0), (1.0, 0.0, 0.0)])  # a fixed expert
    t = tables.build_table(results, BLOCKS, "I", selecting={"A", "C"})
    f = t.frame.set_index("method")
    assert list(t.frame.columns) == list(tables.COLUMNS) + list(tables.SHARE_COLUMNS)
    assert list(tables.SHARE_COLUMNS) == ["explore_pct", "reacquire_pct", "track_pct"]
    np.testing.assert_allclose(f.loc["A", list(tables.SHARE_COLUMNS)], [25.0, 37.5, 37.5])
    np.testing.assert_allclose(f.loc["C", list(tables.SHARE_COLUMNS)], [20.0, 20.0, 60.0])
    assert f.loc[["B", "Dee"], list(tables.SHARE_COLUMNS)].isna().all().all()
    csv = t.to_csv().splitlines()
    assert csv[0].endswith(",explore_pct,reacquire_pct,track_pct")
    assert csv[2].startswith("B,") and csv[2].endswith(
        ",2,,,"
    )  # blank shares for a method that does not select
    assert csv[1].endswith(",2,25.0,37.5,37.5")
    back = pd.read_csv(pd.io.common.StringIO(t.to_csv()))
    pd.testing.assert_frame_equal(back, t.frame, check_dtype=False)
    md = t.to_markdown()
    lines = {line.split(" | ")[0].strip("| "): line for line in md.splitlines()}
    assert md.splitlines()[0].endswith("| Explore % | Reacquire % | Track % |")
    assert lines["A"].endswith("| 25.0 | 37.5 | 37.5 |")
    assert lines["B"].endswith("| - | - | - |") and lines["Dee"].endswith("| - | - | - |")
    assert "| *First & one* |" + " |" * 6 in md
    assert "%" not in t.to_latex() and "\\begin{tabular}{lccc}" in t.to_latex()


def test_without_selecting_there_are_no_share_columns(results):
    t = tables.build_table(results, BLOCKS, "I")
    assert "explore_pct" not in t.to_csv() and "Explore %" not in t.to_markdown()


def test_selecting_method_without_shares_raises(results):
    with pytest.raises(ValueError, match=r"\['A'\] selects experts but lacks columns"):
        tables.build_table(results, BLOCKS, "I", selecting={"A"})
    results["A"] = _with_shares(results["A"], [(0.5, 0.25, 0.25), (np.nan, np.nan, np.nan)])
    with pytest.raises(ValueError, match=r"\['A'\] selects experts but has a NaN"):
        tables.build_table(results, BLOCKS, "I", selecting={"A"})


def test_rule_changed_markdown_is_the_mean_share_in_percent(results):
    results = dict(results)
    results["A"] = results["A"].assign(rule_changed_share=[0.25, 0.5])
    results["D"] = results["D"].assign(rule_changed_share=[0.0, 0.0])
    md = tables.rule_changed_markdown(results, ["A", ("Dee", "D")])
    assert md.splitlines()[2:] == ["| A | 37.5 |", "| Dee | 0.0 |"]
    with pytest.raises(ValueError, match="lacks column 'rule_changed_share'"):
        tables.rule_changed_markdown(results, ["B"])
    results["C"] = results["C"].assign(rule_changed_share=[math.nan, math.nan])
    with pytest.raises(ValueError, match="scores no experts"):
        tables.rule_changed_markdown(results, ["C"])
