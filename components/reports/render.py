"""Rendering helpers shared by the report tables: metric headings, LaTeX escaping, best/second marks on the
values as shown."""

from __future__ import annotations

import numpy as np

__all__ = ["METRIC_HEADS", "escape_latex", "marks", "shown", "source_name"]

METRIC_HEADS = {"rmse": "RMSE", "nll": "NLL", "entropy": "Entropy"}
"""Column heading of each per-episode metric (components/reports/stats.py `METRICS`)."""


SOURCE_NAMES = {
    "heldout_demonstrations": "held-out demonstration states",
    "evaluation": "Random-rule evaluation states",
}
"""How the selector diagnostics name each set of states (components/evaluation/diagnostics.py `source`)."""


def source_name(source: str) -> str:
    """A set of states of the selector diagnostics in words (an unknown one with spaces for underscores)."""
    return SOURCE_NAMES.get(source, source.replace("_", " "))


def escape_latex(text: str) -> str:
    """`text` with LaTeX's special characters \\ & % _ # escaped (the backslash first)."""
    for a, b in (("\\", "\\textbackslash{}"), ("&", "\\&"), ("%", "\\%"), ("_", "\\_"), ("#", "\\#")):
        text = text.replace(a, b)
    return text


def shown(values: np.ndarray, digits: int = 2) -> np.ndarray:
    """(R,) `values` as a reader sees them: each rounded as f"{v:.{digits}f}" prints it.

    The marks rank these, so two means that print the same share a mark (287.6783 and 287.6780 both print
    287.68: ranking the full values would make one bold and the other italic).
    """
    return np.array([float(f"{v:.{digits}f}") for v in np.asarray(values, dtype=np.float64)])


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
