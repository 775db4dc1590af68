"""The blocking table checks of pipeline/checks.py on real rendered Tables I-III, complete and broken.

Each table is rendered from hand-made per-episode results by components/reports/tables.py (the code the
table assets run); a complete table passes, and a missing row, a NaN cell or a method with the wrong number
of episodes is reported by name. `build` expects the row counts of the registry for the profile.
"""

from __future__ import annotations

import dagster as dg
import numpy as np
import pandas as pd
import pytest

from components.evaluation.registry import table_i as registry_table_i
from components.evaluation.registry import table_iii as registry_table_iii
from components.reports import tables
from components.reports.artifact import RenderedTable
from params.profile import load_profile, profile_path
from pipeline import checks

EPISODES = 3
LAMBDAS = (0.0, 0.1, 1.0, 3.0)


def _episodes(n: int, offset: float) -> pd.DataFrame:
    i = np.arange(n, dtype=float)
    return pd.DataFrame(
        {"seed": np.arange(n), "rmse": 10 + offset + i, "nll": 5 + offset + i, "entropy": 4 + i}
    )


def _results(episodes: dict[str, int] | None = None) -> dict[str, pd.DataFrame]:
    names = [s.name for s in registry_table_i(1.0)] + [s.name for s in registry_table_iii(LAMBDAS)]
    names += ["VBLL-UCB", "VBLL-TS"]
    episodes = episodes or {}
    return {n: _episodes(episodes.get(n, EPISODES), 0.5 * k) for k, n in enumerate(dict.fromkeys(names))}


def _render(table: tables.Table) -> RenderedTable:
    return RenderedTable(table.name, table.to_markdown(), table.to_csv(), table.to_latex())


def _all_tables(results: dict[str, pd.DataFrame]) -> dict[str, tables.Table]:
    return {
        "I": tables.table_i(results),
        "II": tables.table_ii(results),
        "III": tables.table_iii(results, LAMBDAS),
    }


ROWS = {"I": len(registry_table_i(1.0)), "II": 4, "III": len(LAMBDAS)}


@pytest.mark.parametrize("name", ["I", "II", "III"])
def test_complete_tables_pass(name: str) -> None:
    table = _all_tables(_results())[name]
    assert len(table.frame) == ROWS[name]
    assert checks.table_problems(_render(table), ROWS[name], EPISODES) == []


@pytest.mark.parametrize("name", ["I", "II", "III"])
def test_a_missing_row_is_reported(name: str) -> None:
    table = _all_tables(_results())[name]
    short = tables.Table(
        table.name, table.frame.iloc[1:].reset_index(drop=True), table.row_header, table.show_blocks
    )
    assert checks.table_problems(_render(short), ROWS[name], EPISODES) == [
        f"{ROWS[name] - 1} rows, expected {ROWS[name]}"
    ]


@pytest.mark.parametrize("column", ["rmse_std", "nll_mean", "entropy_mean"])
def test_a_nan_cell_is_reported_with_its_column(column: str) -> None:
    table = _all_tables(_results())["I"]
    frame = table.frame.copy()
    frame.loc[2, column] = float("nan")
    problems = checks.table_problems(_render(tables.Table("I", frame)), ROWS["I"], EPISODES)
    assert problems == [f"NaN in columns {[column]}"]


def test_a_method_with_the_wrong_episode_count_is_named() -> None:
    results = _results({"VBLL-rule": EPISODES - 1, "VBLL lambda=0.1": EPISODES + 2})
    got = {
        name: checks.table_problems(_render(t), ROWS[name], EPISODES)
        for name, t in _all_tables(results).items()
    }
    assert got["I"] == [f"methods without {EPISODES} episodes: ['VBLL-rule']"]
    assert got["II"] == []
    assert got["III"] == [f"methods without {EPISODES} episodes: ['0.1']"]


def test_several_problems_are_all_reported() -> None:
    table = _all_tables(_results({"Track-rule": 1}))["I"]
    frame = table.frame.iloc[:-1].copy()
    frame.loc[1, "nll_std"] = float("nan")
    problems = checks.table_problems(_render(tables.Table("I", frame)), ROWS["I"], EPISODES)
    assert len(problems) == 3
    assert problems[0].startswith(f"{ROWS['I'] - 1} rows") and "nll_std" in problems[1]
    assert "Track-rule" in problems[2]


def test_build_expects_the_registry_rows_and_profile_episodes() -> None:
    profile = load_profile(profile_path("smoke"))
    defs = checks.build(profile)
    assert sorted(key.name for d in defs for key in d.check_keys) == [
        "table_i_complete",
        "table_ii_complete",
        "table_iii_complete",
    ]
    p = profile.evaluation
    for d in defs:
        (spec,) = d.check_specs
        assert spec.blocking
        rows = {"table_i": len(registry_table_i(p.lam)), "table_ii": 4, "table_iii": len(p.lambdas)}
        assert spec.description == (
            f"{spec.asset_key.path[-1]} has all {rows[spec.asset_key.path[-1]]} rows, {p.episodes} episodes "
            "each, and no NaN"
        )


def test_the_check_fails_a_broken_table_and_passes_a_complete_one() -> None:
    check = checks._completeness_check("table_ii", 4, EPISODES)
    good = _render(_all_tables(_results())["II"])
    bad = _render(_all_tables(_results({"VBLL-TS": 1}))["II"])
    ok, broken = check(good), check(bad)
    assert isinstance(ok, dg.AssetCheckResult) and ok.passed and ok.metadata["problems"].value == "none"
    assert not broken.passed
    assert broken.metadata["problems"].value == f"methods without {EPISODES} episodes: ['VBLL-TS']"
