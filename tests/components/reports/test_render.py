"""Tests for components/reports/render.py: LaTeX escaping and the best/second marks of a block column.

Escaping handles the backslash first (so the escapes it inserts are not escaped again); marks go to the
lowest and the next distinct value among the ranked rows only, ties share a mark, and a column with one
distinct value has no second.
"""

from __future__ import annotations

import numpy as np
import pytest

from components.reports.render import METRIC_HEADS, escape_latex, marks
from components.reports.stats import METRICS


@pytest.mark.parametrize(
    ("text", "tex"),
    [
        ("VBLL (ours)", "VBLL (ours)"),
        ("a & b", "a \\& b"),
        ("+6.8 %", "+6.8 \\%"),
        ("rule_changed #1", "rule\\_changed \\#1"),
        ("C:\\x_1 & 5%", "C:\\textbackslash{}x\\_1 \\& 5\\%"),
    ],
)
def test_escape_latex(text, tex):
    assert escape_latex(text) == tex


@pytest.mark.parametrize(
    ("values", "ranked", "expected"),
    [
        ([3.0, 1.0, 2.0], None, ["", "best", "second"]),
        ([1.0, 1.0, 2.0, 3.0], None, ["best", "best", "second", ""]),  # a tie shares; next distinct is 2nd
        ([2.0, 2.0], None, ["best", "best"]),  # one distinct value: no second
        ([5.0], None, ["best"]),
        ([0.5, 1.0, 2.0], [False, True, True], ["", "best", "second"]),  # an unranked row takes no mark
    ],
)
def test_marks(values, ranked, expected):
    assert marks(np.array(values), None if ranked is None else np.array(ranked)) == expected


def test_every_metric_has_a_heading():
    assert [METRIC_HEADS[m] for m in METRICS] == ["RMSE", "NLL", "Entropy"]
