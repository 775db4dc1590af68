"""Exporting a materialized profile's tables into one Markdown file."""

import pandas as pd
import pytest

from components.artifacts import ArtifactError, save_artifact
from components.evaluation.diagnostics import SelectorDiagnostics
from components.reports.artifact import Figure, RenderedTable
from pipeline.export_results import TABLES, export


def test_export_holds_every_table_its_extras_and_the_notes(tmp_path):
    for key, _ in TABLES:
        save_artifact(
            RenderedTable(key, f"| {key} |", "a,b\n", "\\toprule", {"ours vs paper": f"cmp {key}"}),
            tmp_path / key,
            {"code_version": f"v-{key}"},
        )
    save_artifact(Figure(b"\x89PNG\r\n\x1a\n", "three trajectories"), tmp_path / "figure_1")
    cols = ["method", "rule", "source", "window", "states", "distinct", "regret", "accuracy", "rank_corr"]
    cols += ["rank_corr_pooled", "coverage_50", "coverage_90"]
    diag = pd.DataFrame(
        [["VBLL", "lcb", "evaluation", 4, 10, 0.5, 0.25, 0.75, 0.5, 0.9, 0.4, 0.8]], columns=cols
    )
    cal = pd.DataFrame(columns=["method", "level", "coverage"])
    png = b"\x89PNG\r\n\x1a\n"
    save_artifact(SelectorDiagnostics(diag, cal, png), tmp_path / "selector_diagnostics")
    text = export(tmp_path, "paper", notes="## What holds\n\nVBLL beats MATT-Diff.")
    for key, title in TABLES:
        assert f"## {title}" in text and f"| {key} |" in text and f"cmp {key}" in text and f"v-{key}" in text
    assert "## Selector diagnostics (ours)" in text and "| VBLL " in text and "0.250" in text
    assert "three trajectories" in text and text.rstrip().endswith("VBLL beats MATT-Diff.")


def test_export_names_a_missing_table(tmp_path):
    with pytest.raises(ArtifactError, match="table_i"):
        export(tmp_path, "paper")
