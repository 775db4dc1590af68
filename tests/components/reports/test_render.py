"""Tests for components/reports/render.py: LaTeX escaping and the best/second marks of a block column.

Escaping handles the backslash first (so the escapes it inserts are not escaped again); marks go to the
lowest and the next distinct value among the ranked rows only, ties share a mark, and a column with one
distinct value has no second; the tables rank values as they print (`shown`), so means that print the
same share a mark.
"""

from __future__ import annotations

import numpy as np
import pytest

from components.reports.render import METRIC_HEADS, escape_latex, marks, shown, source_name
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


@pytest.mark.parametrize(
    ("values", "digits", "expected"),
    [
        ([287.67830391215796, 287.67797612302263], 2, [287.68, 287.68]),  # Table III's smoke tie
        ([0.125, 0.135, -0.004], 2, [0.12, 0.14, -0.0]),  # as f"{v:.2f}" prints them
        ([1.23456], 3, [1.235]),
    ],
)
def test_shown_is_what_the_table_prints(values, digits, expected):
    got = shown(np.array(values), digits)
    assert got.tolist() == expected
    assert [f"{v:.{digits}f}" for v in got] == [f"{v:.{digits}f}" for v in values]


def test_means_that_print_the_same_share_a_mark():
    """Ranked raw, 287.6783 would be second (italic) under 287.6780 (bold); as printed they tie."""
    values = np.array([298.798, 287.67830391215796, 287.67797612302263, 320.158])
    assert marks(values) == ["", "second", "best", ""]
    assert marks(shown(values)) == ["second", "best", "best", ""]


@pytest.mark.parametrize(
    ("source", "name"),
    [
        ("heldout_demonstrations", "held-out demonstration states"),
        ("evaluation", "Random-rule evaluation states"),
        ("some_new_set", "some new set"),  # no snake_case reaches a reader
    ],
)
def test_source_name(source, name):
    assert source_name(source) == name
