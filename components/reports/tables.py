"""The paper's Tables I-III (`tab:main_results`, `tab:ablation_strategy`, `tab:beta_sensitivity`) built
from per-episode results. Table IV is components/reports/inference_time.py, the paired-bootstrap
intervals beside Table I are components/reports/stats.py, the shared cell helpers
components/reports/render.py.

Each metric is the episode value of components/tracking/metrics.py (RMSE px, NLL of eq. (2)
`eq:nll_aggregate` in nats, entropy in nats). A table row reports, over the E evaluated episodes,

* ``*_mean``: the mean of the episode values;
* ``*_std``: the sample standard deviation (ddof = 1), as the paper's "mean +- std over 5 episodes"; with
  a single episode the std is reported as 0.0 (ddof = 0) rather than NaN, and ``n_episodes`` says so;
* entropy: the mean only, as in the paper.

Highlighting follows the paper: within each block and for each column separately, the lowest mean is bold
and the second lowest is underlined in LaTeX, italic in Markdown (lower is better). Means are ranked as they
are printed (two decimals, `render.shown`), so means that print the same share a mark; the second mark goes
to the next distinct value. A block of one row gets only the bold mark. Rows
that are ours, not the paper's (`MethodSpec.ours`: Oracle-rule, VBLL-CF), are shown but neither marked nor
counted for the marks, so the paper's methods are ranked among themselves.

Selection shares (ours, not in the paper's tables): with ``selecting`` given (Table I), the frame, the
CSV and the Markdown also carry, per row, the percentage of decisions that chose each expert
(``explore_pct``, ``reacquire_pct``, ``track_pct``: the mean over episodes of the evaluation's
``selected_<expert>`` fractions, times 100). Rows whose method does not select (fixed experts, MATT-Diff)
are blank in the CSV and '-' in the Markdown. The LaTeX keeps the paper's three metric columns.

Which rows a paper table has, under which labels and in which blocks is declared once, as a
`TableLayout` in components/evaluation/registry.py, and its caption, label and headings once, as a
`TableRecord` in components/reports/records.py; `render_table` draws one. Underneath, `build_table`
takes plain blocks ``(title, rows)``: a row is a results key (which is also its label) or a pair
``(label, results key)``, so that e.g. Table II's "VBLL-LCB" row can show the "VBLL" evaluation. A block
title of None draws no block header (Tables II and III).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from components.evaluation.registry import TableLayout
from components.experts.experts import EXPERT_NAMES
from components.reports.records import RECORDS
from components.reports.render import METRIC_HEADS, escape_latex, marks, shown
from components.reports.stats import METRICS, episode_values

__all__ = [
    "COLUMNS",
    "PAPER_TABLES",
    "SHARE_COLUMNS",
    "Table",
    "build_table",
    "layout_blocks",
    "paper_comparison",
    "render_table",
    "rule_changed_markdown",
]

Row = str | tuple[str, str]
Blocks = Sequence[tuple[str | None, Sequence[Row]]]

COLUMNS = ("method", "block", "rmse_mean", "rmse_std", "nll_mean", "nll_std", "entropy_mean", "n_episodes")
MARKDOWN_LEGEND = (
    "Best **bold**, second best *italic*, within each block and column; lower is better; means that print "
    "the same share a mark."
)
"""The line under every Markdown Table I-III (the paper's caption says bold and underlined)."""
UNRANKED_LEGEND = (
    "Rows marked (ours) are ours, not the paper's: shown, but neither marked nor counted for the marks."
)
"""Added to the legend of a table with unranked rows (Table I: Oracle-rule, VBLL-CF)."""
PAPER_TABLES = ("table_i", "table_ii", "table_iii")
"""The assets `render_table` draws: Tables I-III (Table IV is components/reports/inference_time.py)."""
SHARE_COLUMNS = tuple(f"{name}_pct" for name in EXPERT_NAMES)
"""Selection shares, % of decisions choosing each expert (ours), in expert order."""
_SHARE_HEAD = tuple(f"{name.capitalize()} %" for name in EXPERT_NAMES)


def layout_blocks(layout: TableLayout) -> Blocks:
    """A layout's blocks as ``build_table`` takes them: ``(title, ((label, results key), ...))``."""
    return tuple((title, tuple((r.label, r.spec.name) for r in rows)) for title, rows in layout.blocks)


@dataclass(frozen=True)
class Table:
    """One of the paper's Tables I-III with its renderers."""

    name: str
    """Paper table number: 'I', 'II' or 'III' (the key of data/paper_tables.csv's `table` column)."""
    frame: pd.DataFrame
    """One row per table row, columns COLUMNS (``method`` is the row label), in layout order."""
    row_header: str = "Method"
    """Heading of the first column in Markdown ('Method', 'Selection Strategy', 'λ')."""
    show_blocks: bool = True
    """Draw the block titles as header rows (Table I)."""
    caption: str = ""
    """LaTeX caption."""
    label: str = ""
    """LaTeX label, e.g. 'tab:main_results'."""
    show_shares: bool = False
    """The frame has SHARE_COLUMNS (NaN for rows that do not select); CSV and Markdown show them."""
    unranked: frozenset[str] = frozenset()
    """Labels of the rows that are shown but take no mark (ours, not the paper's)."""
    latex_row_header: str = ""
    """Heading of the first column in LaTeX ('$\\lambda$'); empty: `row_header`."""

    def __post_init__(self) -> None:
        need = COLUMNS + (SHARE_COLUMNS if self.show_shares else ())
        missing = [c for c in need if c not in self.frame.columns]
        if missing:
            raise ValueError(f"Table {self.name}: frame lacks columns {missing}")

    def _blocks(self) -> list[tuple[str, pd.DataFrame]]:
        order = list(dict.fromkeys(self.frame["block"]))
        return [(b, self.frame[self.frame["block"] == b]) for b in order]

    def _cells(self, block: pd.DataFrame, style: dict[str, tuple[str, str]]) -> list[list[str]]:
        """Formatted cells per row: label, 'mean +- std' RMSE, NLL, entropy mean, with marks applied."""
        ranked = ~block["method"].isin(self.unranked).to_numpy()
        marked = {m: marks(shown(block[f"{m}_mean"].to_numpy()), ranked) for m in METRICS}
        rows = []
        for i, (_, r) in enumerate(block.iterrows()):
            cells = [str(r["method"])]
            for m in METRICS:
                body = f"{r[f'{m}_mean']:.2f}"
                if m != "entropy":
                    body = f"{body}{style['pm'][0]}{r[f'{m}_std']:.2f}"
                open_, close = style.get(marked[m][i], style["plain"])
                cells.append(f"{open_}{body}{close}")
            rows.append(cells)
        return rows

    def _share_cells(self, block: pd.DataFrame) -> list[list[str]]:
        """Per row, the selection shares as '12.5' (one decimal, %), '-' for a method that does not select."""
        return [
            ["-" if math.isnan(r[c]) else f"{r[c]:.1f}" for c in SHARE_COLUMNS] for _, r in block.iterrows()
        ]

    def to_markdown(self) -> str:
        """Markdown table: '**best**', '*second*', block titles as italic rows, and a legend line.

        The paper underlines the second best (as `to_latex` does), but Dagster's Markdown renderer strips
        `<u>` tags, so the second best is italic here.
        """
        style = {"pm": (" ± ", ""), "plain": ("", ""), "best": ("**", "**"), "second": ("*", "*")}
        shares = _SHARE_HEAD if self.show_shares else ()
        head = [self.row_header] + [f"{METRIC_HEADS[m]} ↓" for m in METRICS] + list(shares)
        n = len(METRICS) + len(shares)
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" + ":---:|" * n]
        for title, block in self._blocks():
            if self.show_blocks:
                lines.append(f"| *{title}* |" + " |" * n)
            cells = self._cells(block, style)
            if self.show_shares:
                cells = [c + sh for c, sh in zip(cells, self._share_cells(block), strict=True)]
            lines += ["| " + " | ".join(c) + " |" for c in cells]
        lines += ["", MARKDOWN_LEGEND + (f" {UNRANKED_LEGEND}" if self.unranked else "")]
        return "\n".join(lines) + "\n"

    def to_csv(self) -> str:
        """The numbers of ``frame`` as CSV (no formatting, no marks), one line per row; empty = no share."""
        cols = list(COLUMNS) + (list(SHARE_COLUMNS) if self.show_shares else [])
        return self.frame.loc[:, cols].to_csv(index=False)

    def to_latex(self) -> str:
        """A booktabs LaTeX table in the paper's layout (\\multicolumn block headers as in Table I)."""
        style = {
            "pm": (" \\pm ", ""),
            "plain": ("$", "$"),
            "best": ("$\\mathbf{", "}$"),
            "second": ("$\\underline{", "}$"),
        }
        n_col = 1 + len(METRICS)
        first = self.latex_row_header or self.row_header
        head = " & ".join([first] + [f"{METRIC_HEADS[m]} $\\downarrow$" for m in METRICS])
        lines = [
            "\\begin{table}[t]",
            "\\centering",
            f"\\caption{{{self.caption}}}",
            f"\\label{{{self.label}}}",
            "\\scriptsize",
            "\\setlength{\\tabcolsep}{3pt}",
            "\\begin{tabular}{l" + "c" * len(METRICS) + "}",
            "\\toprule",
            f"{head} \\\\",
        ]
        for title, block in self._blocks():
            lines.append("\\midrule")
            if self.show_blocks:
                lines.append(f"\\multicolumn{{{n_col}}}{{l}}{{\\textit{{{escape_latex(title)}}}}} \\\\")
            for cells in self._cells(block, style):
                lines.append(" & ".join([escape_latex(cells[0])] + cells[1:]) + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
        return "\n".join(lines) + "\n"


def _shares(df: pd.DataFrame, key: str) -> dict[str, float]:
    """Mean selection share per expert, % of decisions, over the episodes of one selecting method."""
    cols = [f"selected_{name}" for name in EXPERT_NAMES]
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"results[{key!r}] selects experts but lacks columns {missing}")
    values = df[cols].to_numpy(dtype=np.float64)
    if not np.isfinite(values).all():
        raise ValueError(f"results[{key!r}] selects experts but has a NaN selection share")
    return {c: float(100.0 * v) for c, v in zip(SHARE_COLUMNS, values.mean(axis=0), strict=True)}


def _std(values: np.ndarray) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def build_table(
    results: Mapping[str, pd.DataFrame],
    blocks: Blocks,
    name: str,
    row_header: str = "Method",
    show_blocks: bool = True,
    caption: str = "",
    label: str = "",
    selecting: Collection[str] | None = None,
    unranked: Collection[str] = (),
    latex_row_header: str = "",
) -> Table:
    """Aggregate per-episode results into a table (module docstring: mean, sample std, highlighting).

    Args:
        results: method name -> DataFrame with one row per episode and at least the columns ``seed``,
            ``rmse`` (px), ``nll`` (nats), ``entropy`` (nats).
        blocks: layout, ``[(block title or None, [results key or (label, results key), ...]), ...]``.
        name: paper table number ('I', 'II', 'III').
        row_header, show_blocks, caption, label: rendering options, see ``Table``.
        selecting: when given, add the selection shares (SHARE_COLUMNS): the results keys listed here are
            methods that select an expert (their results need the ``selected_<expert>`` columns); every
            other row gets NaN shares.
        unranked: row labels that are shown but take no mark (our rows, not the paper's).
        latex_row_header: the first heading in LaTeX when it differs from `row_header`.

    Returns:
        The Table, rows in layout order.

    Raises:
        ValueError: if a method of the layout is missing, lacks a column, has no episode or a non-finite
            metric or selection share, or if a row label repeats.
    """
    rows = []
    for b_index, (title, members) in enumerate(blocks):
        if not members:
            raise ValueError(f"table {name}: block {title!r} has no rows")
        for member in members:
            row_label, key = (member, member) if isinstance(member, str) else member
            df = episode_values(results, key, row_label)
            row = {"method": row_label, "block": title if title is not None else f"block {b_index}"}
            for m in METRICS:
                v = df[m].to_numpy(dtype=np.float64)
                row[f"{m}_mean"] = float(v.mean())
                row[f"{m}_std"] = _std(v)
            row["n_episodes"] = len(df)
            if selecting is not None:
                row.update(_shares(df, key) if key in selecting else dict.fromkeys(SHARE_COLUMNS, math.nan))
            rows.append(row)
    frame = pd.DataFrame(rows)
    dupes = sorted(set(frame["method"][frame["method"].duplicated()]))
    if dupes:
        raise ValueError(f"table {name}: row labels {dupes} appear more than once")
    cols = list(COLUMNS) + (list(SHARE_COLUMNS) if selecting is not None else [])
    frame = frame.loc[:, cols].reset_index(drop=True)
    unknown = sorted(set(unranked) - set(frame["method"]))
    if unknown:
        raise ValueError(f"table {name}: unranked rows {unknown} are not rows of the table")
    return Table(
        name,
        frame,
        row_header,
        show_blocks,
        caption,
        label,
        show_shares=selecting is not None,
        unranked=frozenset(unranked),
        latex_row_header=latex_row_header,
    )


def render_table(layout: TableLayout, results: Mapping[str, pd.DataFrame]) -> Table:
    """One of Tables I-III from per-episode results keyed by method name, in the layout's rows and blocks,
    captioned and labelled as its record says (components/reports/records.py); Table I also shows the
    selection shares of the rows whose method selects (``MethodSpec.selects``). Rows whose method is ours
    (``MethodSpec.ours``) take no mark.

    Raises:
        ValueError: for a layout other than Tables I-III, or as ``build_table``.
    """
    if layout.asset not in PAPER_TABLES:
        raise ValueError(f"render_table draws Tables {PAPER_TABLES}, got table {layout.name!r}")
    rec = RECORDS[layout.asset]
    counts = sorted({len(results[s.name]) for s in layout if s.name in results})
    E = counts[0] if len(counts) == 1 else "/".join(map(str, counts))
    selecting = frozenset(s.name for s in layout if s.selects) if rec.show_shares else None
    return build_table(
        results,
        layout_blocks(layout),
        layout.name,
        rec.row_header,
        rec.show_blocks,
        rec.caption.format(E=E),
        rec.label,
        selecting=selecting,
        unranked=[r.label for r in layout.rows if r.spec.ours],
        latex_row_header=rec.latex_row_header,
    )


def rule_changed_markdown(results: Mapping[str, pd.DataFrame], rows: Sequence[Row]) -> str:
    """Ours (not in the paper): per row, the % of decisions where its rule chose another expert than Greedy.

    The value is the mean over episodes of the evaluation's ``rule_changed_share`` (components/selectors/
    rules.py ``greedy_changed``), times 100; 0 means the rule's uncertainty never changed a choice.

    Args:
        results: method name -> per-episode results with a ``rule_changed_share`` column.
        rows: results keys or ``(label, results key)`` pairs, in display order.

    Raises:
        ValueError: on a missing method or column, or a NaN share (the method scores no experts).
    """
    if not rows:
        raise ValueError("rule_changed_markdown needs at least one row")
    lines = ["| Method | rule changed the greedy choice (% of decisions) |", "|---|:---:|"]
    for member in rows:
        label, key = (member, member) if isinstance(member, str) else member
        df = episode_values(results, key, label)
        if "rule_changed_share" not in df.columns:
            raise ValueError(f"results[{key!r}] lacks column 'rule_changed_share'")
        values = df["rule_changed_share"].to_numpy(dtype=np.float64)
        if not np.isfinite(values).all():
            raise ValueError(f"results[{key!r}] has a NaN rule_changed_share: it scores no experts")
        lines.append(f"| {label} | {100.0 * values.mean():.1f} |")
    return "\n".join(lines) + "\n"


def _paper_label(label: str) -> str:
    """Our row label -> the paper CSV's method name ('0 (Greedy)' -> '0')."""
    return label.split(" (", 1)[0]


def paper_comparison(table: Table, paper_csv_path: Path | str) -> pd.DataFrame:
    """Our means and stds next to the paper's numbers (data/paper_tables.csv) for one table.

    Args:
        table: one of Tables I-III.
        paper_csv_path: path of paper_tables.csv (columns table, block, method, rmse_mean, rmse_std, nll_mean,
            nll_std, entropy).

    Returns:
        DataFrame in table order with columns table, block, method, rmse_mean, rmse_std, nll_mean, nll_std,
        entropy_mean, n_episodes, paper_rmse_mean, paper_rmse_std, paper_nll_mean, paper_nll_std,
        paper_entropy_mean, and the differences d_rmse, d_nll, d_entropy (ours - paper). Rows the paper does
        not have get NaN paper columns.

    Raises:
        ValueError: if the CSV lacks a column or holds no row for this table.
    """
    paper = pd.read_csv(paper_csv_path, dtype={"table": str, "method": str})
    need = ["table", "method", "rmse_mean", "rmse_std", "nll_mean", "nll_std", "entropy"]
    missing = [c for c in need if c not in paper.columns]
    if missing:
        raise ValueError(f"{paper_csv_path} lacks columns {missing}")
    paper = paper[paper["table"] == table.name]
    if len(paper) == 0:
        raise ValueError(f"{paper_csv_path} has no rows for table {table.name!r}")
    paper = paper.rename(
        columns={
            "rmse_mean": "paper_rmse_mean",
            "rmse_std": "paper_rmse_std",
            "nll_mean": "paper_nll_mean",
            "nll_std": "paper_nll_std",
            "entropy": "paper_entropy_mean",
            "method": "paper_method",
        }
    ).drop(columns=["table"] + (["block"] if "block" in paper.columns else []))
    ours = table.frame.copy()
    ours.insert(0, "table", table.name)
    ours["paper_method"] = ours["method"].map(_paper_label)
    out = ours.merge(paper, on="paper_method", how="left", validate="many_to_one").drop(
        columns="paper_method"
    )
    for m in METRICS:
        out[f"d_{m}"] = out[f"{m}_mean"] - out[f"paper_{m}_mean"]
    return out
