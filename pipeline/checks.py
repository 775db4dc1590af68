"""Blocking asset checks on the tables: every method present, episode counts as in params, no NaN."""

import io

import dagster as dg
import pandas as pd

from components.evaluation.registry import table_layouts
from components.reports.artifact import RenderedTable
from params import Profile


def table_problems(table: RenderedTable, expected_rows: int, episodes: int) -> list[str]:
    """What is wrong with a rendered Tables I-III value; empty when it is complete."""
    frame = pd.read_csv(io.StringIO(table.csv))
    problems = []
    if len(frame) != expected_rows:
        problems.append(f"{len(frame)} rows, expected {expected_rows}")
    numeric = frame.select_dtypes("number")
    if numeric.isna().any().any():
        problems.append(f"NaN in columns {list(numeric.columns[numeric.isna().any()])}")
    bad = frame.loc[frame["n_episodes"] != episodes, "method"].tolist()
    if bad:
        problems.append(f"methods without {episodes} episodes: {bad}")
    return problems


def _completeness_check(asset: str, rows: int, episodes: int) -> dg.AssetChecksDefinition:
    @dg.asset_check(
        asset=asset,
        name=f"{asset}_complete",
        blocking=True,
        description=f"{asset} has all {rows} rows, {episodes} episodes each, and no NaN",
    )
    def check(table: RenderedTable) -> dg.AssetCheckResult:
        problems = table_problems(table, rows, episodes)
        return dg.AssetCheckResult(
            passed=not problems,
            metadata={
                "expected_rows": rows,
                "expected_episodes": episodes,
                "problems": "; ".join(problems) or "none",
            },
        )

    return check


def build(profile: Profile) -> list[dg.AssetChecksDefinition]:
    """One blocking completeness check per table of Tables I-III (its rows from the table's layout)."""
    p = profile.evaluation
    layouts = table_layouts(p)
    return [
        _completeness_check(asset, len(layouts[asset]), p.episodes)
        for asset in ("table_i", "table_ii", "table_iii")
    ]
