"""Rendering helpers shared by the report tables: metric headings, LaTeX escaping, best/second marks."""

from __future__ import annotations

import numpy as np

__all__ = ["METRIC_HEADS", "escape_latex", "marks"]

METRIC_HEADS = {"rmse": "RMSE", "nll": "NLL", "entropy": "Entropy"}
"""Column heading of each per-episode metric (components/reports/stats.py `METRICS`)."""


def escape_latex(text: str) -> str:
    """`text` with LaTeX's special characters \\ & % _ # escaped (the backslash first)."""
    for a, b in (("\\", "\\textbackslash{}"), ("&", "\\&"), ("%", "\\%"), ("_", "\\_"), ("#", "\\#")):
        text = text.replace(a, b)
    return text


def marks(values: np.ndarray, ranked: np.ndarray | None = None) -> list[str]:
    """'best' / 'second' / '' per value of one block column (lowest is best) among the `ranked` rows.

    Args:
        values: (R,) the column's values, one per row of the block.
        ranked: (R,) bool, the rows that compete for the marks (all when None); the others get ''.

    Returns:
        One mark per row. Equal values share a mark; 'second' goes to the next distinct value.
    """
    ranked = np.ones(len(values), dtype=bool) if ranked is None else np.asarray(ranked, dtype=bool)
    distinct = np.unique(values[ranked])
    out = []
    for v, r in zip(values, ranked, strict=True):
        if not r:
            out.append("")
        elif v == distinct[0]:
            out.append("best")
        elif len(distinct) > 1 and v == distinct[1]:
            out.append("second")
        else:
            out.append("")
    return out
