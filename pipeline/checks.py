"""Asset checks; each reports what it observed beside what it expected, as metadata.

Each check is declared by the factory of the asset it checks (pipeline/assets/*.py), from the builders here:

Blocking (a failure stops everything downstream in the run):
- Tables I-III: the layout's rows, each method's episode count, no NaN metric, selection shares exactly
  on the rows that select;
- Table IV: the three methods, a finite positive time each, the device named;
- Fig. 1: the PNG file exists, is non-empty and decodes;
- each checkpoint: every training loss finite, and the last 5 % mean below the first 5 % mean;
- each evaluation: its method's episode count (learned, rule-based or Oracle-rule), each of the params'
  step count, no NaN RMSE/NLL/entropy;
- the selector diagnostics: every selector method scored on the same states and windows, finite regret,
  shares in [0, 1], a calibration PNG that decodes.

Warning only: two methods of Table I with identical rows (the same numbers from different methods usually
means one silently ran the other).

The tests live in components/reports/checks.py; this module wraps them as Dagster checks.
"""

import io
from collections.abc import Mapping, Sequence
from typing import Any

import dagster as dg
import pandas as pd

from components.evaluation.registry import TableLayout
from components.evaluation.rollout import MethodEvaluation
from components.models.checkpoint import PolicyCheckpoint
from components.reports.artifact import Figure, RenderedTable, SelectorDiagnostics
from components.reports.checks import (
    Findings,
    diagnostics_findings,
    evaluation_findings,
    identical_rows,
    inference_table_findings,
    loss_findings,
    png_bytes_findings,
    png_findings,
    table_findings,
)
from components.reports.markdown import round_floats
from components.reports.tables import COLUMNS
from pipeline.assets.common import PRIORITY

COMPARED = tuple(c for c in COLUMNS if c.endswith(("_mean", "_std")))
"""Table I columns that make two rows identical."""


def priority(asset: str) -> dict[str, str]:
    """A blocking check runs before its asset's dependents, so it takes its asset's step priority (a
    checkpoint's loss check at priority 0 would let every ready rule-based evaluation go first)."""
    return {"dagster/priority": str(PRIORITY.get(asset, 0))}


def table_complete(layout: TableLayout, episodes: Mapping[str, int]) -> dg.AssetChecksDefinition:
    """Tables I-III: `table_findings` (episodes: method name -> count, `episode_counts`)."""
    asset = layout.asset
    counts = sorted({episodes[s.name] for s in layout})
    expected = {
        "rows": [r.label for r in layout.rows],
        "episodes": {r.label: episodes[r.spec.name] for r in layout.rows},
        "nan_columns": [],
    }

    @dg.asset_check(
        asset=asset,
        op_tags=priority(asset),
        name=f"{asset}_complete",
        blocking=True,
        description=f"{asset} has all {len(layout)} rows, each over its method's episode count "
        f"({' or '.join(map(str, counts))}), and no NaN metric",
    )
    def check(table: RenderedTable) -> dg.AssetCheckResult:
        return _result(table_findings(table.csv, layout, episodes), expected)

    return check


def _result(
    findings: Findings,
    expected: dict[str, Any],
    severity: dg.AssetCheckSeverity = dg.AssetCheckSeverity.ERROR,
) -> dg.AssetCheckResult:
    problems, observed = findings
    metadata = {
        **{f"observed_{k}": v for k, v in observed.items()},
        **{f"expected_{k}": v for k, v in expected.items()},
        "problems": "; ".join(problems) or "none",
    }
    return dg.AssetCheckResult(passed=not problems, severity=severity, metadata=round_floats(metadata))


def inference_table_complete(layout: TableLayout) -> dg.AssetChecksDefinition:
    """Table IV: the layout's rows, a positive time each, a named device."""
    rows = tuple(r.label for r in layout.rows)

    @dg.asset_check(
        asset=layout.asset,
        op_tags=priority(layout.asset),
        name=f"{layout.asset}_complete",
        blocking=True,
        description=f"Table IV has rows {', '.join(rows)}, a positive time each, a named device",
    )
    def check(table_iv: RenderedTable) -> dg.AssetCheckResult:
        findings = inference_table_findings(table_iv.csv, rows)
        return _result(findings, {"rows": list(rows), "device": "one named device"})

    return check


def figure_png() -> dg.AssetChecksDefinition:
    """Fig. 1: its PNG file in the store decodes."""

    @dg.asset_check(
        asset="figure_1",
        op_tags=priority("figure_1"),
        name="figure_1_png",
        blocking=True,
        description="Fig. 1's PNG file exists in the store, is non-empty and decodes",
        required_resource_keys={"io_manager"},
    )
    def check(context: dg.AssetCheckExecutionContext) -> dg.AssetCheckResult:
        path = context.resources.io_manager.current_path(dg.AssetKey("figure_1")) / Figure.PNG_FILE
        return _result(png_findings(path), {"file": "a non-empty PNG, width and height > 0"})

    return check


def loss_fell(asset: str) -> dg.AssetChecksDefinition:
    """A checkpoint: finite losses, the last 5 % mean below the first 5 % mean."""

    @dg.asset_check(
        asset=asset,
        op_tags=priority(asset),
        name=f"{asset}_loss_fell",
        blocking=True,
        description=f"{asset}: every training loss finite, last 5 % mean below the first 5 % mean",
    )
    def check(checkpoint: PolicyCheckpoint) -> dg.AssetCheckResult:
        return _result(loss_findings(checkpoint.losses), {"loss": "finite, last 5 % mean < first 5 % mean"})

    return check


def evaluation_complete(asset: str, episodes: int, steps: int) -> dg.AssetChecksDefinition:
    """An evaluation: `episodes` episodes of `steps` steps, no NaN metric."""

    @dg.asset_check(
        asset=asset,
        op_tags=priority(asset),
        name=f"{asset}_complete",
        blocking=True,
        description=f"{asset}: {episodes} episodes of {steps} steps, no NaN RMSE, NLL or entropy",
    )
    def check(evaluation: MethodEvaluation) -> dg.AssetCheckResult:
        findings = evaluation_findings(evaluation.episodes, episodes, steps)
        return _result(findings, {"episodes": episodes, "steps": [steps], "metrics": "finite"})

    return check


def diagnostics_complete(methods: Sequence[str]) -> dg.AssetChecksDefinition:
    """The selector diagnostics: `diagnostics_findings` over `methods`, and a calibration PNG that decodes."""

    @dg.asset_check(
        asset="selector_diagnostics",
        op_tags=priority("selector_diagnostics"),
        name="selector_diagnostics_complete",
        blocking=True,
        description=f"selector_diagnostics scores all {len(methods)} selector methods on the same states and "
        "windows (finite regret >= 0, shares in [0, 1]) and draws a calibration PNG that decodes",
    )
    def check(selector_diagnostics: SelectorDiagnostics) -> dg.AssetCheckResult:
        problems, observed = diagnostics_findings(selector_diagnostics.table, methods)
        png_problems, png = png_bytes_findings(selector_diagnostics.png, "the calibration PNG")
        findings = (
            problems + png_problems,
            {**observed, **{f"calibration_{k}": v for k, v in png.items()}},
        )
        expected = {"methods": list(methods), "calibration": "a PNG, width and height > 0"}
        return _result(findings, expected)

    return check


def distinct_rows() -> dg.AssetChecksDefinition:
    """Table I (a warning): no two methods with identical rows."""

    @dg.asset_check(
        asset="table_i",
        op_tags=priority("table_i"),
        name="table_i_distinct_rows",
        blocking=False,
        description="Warns when two methods of Table I give identical rows (every mean and std equal)",
    )
    def check(table_i: RenderedTable) -> dg.AssetCheckResult:
        groups = identical_rows(pd.read_csv(io.StringIO(table_i.csv)), COMPARED)
        problems = [f"{' = '.join(g)}: identical rows" for g in groups]
        return _result(
            (problems, {"identical_rows": groups}), {"identical_rows": []}, dg.AssetCheckSeverity.WARN
        )

    return check
