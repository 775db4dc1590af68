"""Exporting a materialized profile's tables into one Markdown file."""

import re

import numpy as np
import pandas as pd
import pytest

from components.artifacts import ArtifactError, save_artifact
from components.reports.artifact import Figure, RenderedTable, SelectorDiagnostics
from params import load_profile, profile_path
from pipeline.definitions import build_definitions
from pipeline.export_results import ABLATION, CLAIMS, HELDOUT, TABLES, export, stage_labels, stage_timings
from pipeline.resources import EpisodeEngine

EVERY_TABLE = (*TABLES, CLAIMS, *HELDOUT, ABLATION)


def _store(tmp_path, timing=None):
    """Every rendered table, the diagnostics and the figure, as the assets would write them."""
    for key, _ in EVERY_TABLE:
        csv = "method,device\nVBLL,Some CPU\n" if key == "table_iv" else "a,b\n"
        save_artifact(
            RenderedTable(key, f"| {key} |", csv, "\\toprule", {"ours vs paper": f"cmp {key}"}),
            tmp_path / key,
            {"code_version": f"v-{key}", **((timing or {}).get(key, {}))},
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


def test_export_holds_every_table_its_extras_and_the_notes(tmp_path):
    _store(tmp_path)
    text = export(tmp_path, "paper", notes="## What holds\n\nVBLL beats MATT-Diff.")
    assert "Machine: Some CPU" in text
    assert text.index("## Claims C1-C6") < text.index("## Table I:")
    assert not any(f"## {title}" in text for _, title in (*HELDOUT, ABLATION))
    for key, title in (*TABLES, CLAIMS):
        assert f"## {title}" in text and f"| {key} |" in text and f"cmp {key}" in text and f"v-{key}" in text
    assert "## Selector diagnostics (ours)" in text and "| VBLL " in text and "0.250" in text
    assert "three trajectories" in text and text.rstrip().endswith("VBLL beats MATT-Diff.")


def test_export_names_a_missing_table(tmp_path):
    with pytest.raises(ArtifactError, match="table_i"):
        export(tmp_path, "paper")


def test_export_adds_the_heldout_stage_and_the_stage_timings(tmp_path):
    timing = {
        "table_i": {"started_at": "2026-12-15T05:00:00+00:00", "wall_s": 120.0, "cpu_s": 100.0},
        "table_ii": {"started_at": "2026-12-15T05:01:00+00:00", "wall_s": 240.0, "cpu_s": 200.0},
        "claims": {"started_at": "2026-12-15T05:10:00+00:00", "wall_s": 60.0, "cpu_s": 30.0},
    }
    _store(tmp_path, timing)
    stages = {"table_i": "tables", "table_ii": "tables", "claims": "claims"}
    frame = stage_timings(tmp_path, stages)
    assert list(frame.index) == ["tables", "claims", "whole graph"]  # in the order they started
    # tables: 05:00:00 -> max(05:02:00, 05:05:00); the whole graph ends with claims at 05:11:00.
    assert frame.loc["tables", "span, min"] == 5.0 and frame.loc["tables", "body wall, min"] == 6.0
    assert frame.loc["tables", "body CPU, min"] == 5.0 and frame.loc["tables", "assets"] == 2
    assert frame.loc["whole graph", "span, min"] == 11.0
    assert frame.loc["whole graph", "last finish (UTC)"] == "05:11:00"
    text = export(tmp_path, "paper", heldout=True, stages=stages, ablation=True)
    for key, title in (*HELDOUT, ABLATION):
        assert f"## {title}" in text and f"| {key} |" in text
    assert "## Stage timings" in text and "| whole graph" in text
    with pytest.raises(ValueError, match="table_iii.*records no timing"):
        stage_timings(tmp_path, {"table_iii": "tables"})
    # a stage of another run gets its own table; the graph's whole span then ends with table_ii
    apart = export(tmp_path, "paper", stages=stages, apart=("claims",))
    graph, own = apart.split("## Stage timings: claims, materialized in a run of its own")
    assert "| whole graph" in graph and "05:05:00" in graph and "05:11:00" not in graph.split("## Stage")[-1]
    assert "| claims" in own and "05:11:00" in own
    with pytest.raises(ValueError, match="does not have.*'nope'"):
        export(tmp_path, "paper", stages=stages, apart=("nope",))


def test_by_run_times_each_dagster_run_apart_the_graphs_run_first(tmp_path):
    timing = {
        "table_i": {
            "started_at": "2026-12-15T05:00:00+00:00",
            "wall_s": 120.0,
            "cpu_s": 100.0,
            "run_id": "aaaa1111x",
        },
        "table_ii": {
            "started_at": "2026-12-15T05:01:00+00:00",
            "wall_s": 240.0,
            "cpu_s": 200.0,
            "run_id": "aaaa1111x",
        },
        "claims": {
            "started_at": "2026-12-15T04:10:00+00:00",
            "wall_s": 60.0,
            "cpu_s": 30.0,
            "run_id": "bbbb2222y",
        },
    }
    _store(tmp_path, timing)
    stages = {"table_i": "tables", "table_ii": "tables", "claims": "claims"}
    text = export(tmp_path, "paper", stages=stages, by_run=True)
    graph, later = text.split("## Stage timings: a later run (1 assets, Dagster run bbbb2222)")
    # the run with the most assets is the graph's, though the other started earlier
    assert (
        "| whole graph" in graph.split("## Stage timings")[-1]
        and "04:10:00" not in graph.split("## Stage")[-1]
    )
    assert "| claims" in later and "04:10:00" in later


def test_stage_labels_cover_the_graph_and_split_the_evaluations(tmp_path):
    smoke = load_profile(profile_path("smoke"))
    defs = build_definitions(smoke, tmp_path, EpisodeEngine())
    labels = stage_labels(defs, smoke)
    keys = {k.to_user_string() for k in defs.resolve_asset_graph().get_all_asset_keys()}
    assert set(labels) == keys
    assert labels["eval_track_rule"] == "training-map evaluation, rule-based"
    assert labels["eval_vbll"] == "training-map evaluation, learned"
    assert labels["eval_oracle_rule"] == "training-map evaluation, Oracle-rule"
    assert labels["floorplans"] == "floor plans" and labels["table_i"] == "tables"
    assert labels["diffusion_checkpoint"] == labels["mattdiff_checkpoint"] == "training"
    assert labels["demonstration_features"] == "encoder features"
    assert labels["selector_diagnostics"] == "selector diagnostics"
    assert labels["policy_diagnostics"] == "policy diagnostics"
    assert labels["rule_selector_diagnostics"] == "rule selector diagnostics"
    assert labels["online_vbll"] == labels["online_vbll_curve"] == "online VBLL"
    assert labels["eval_online_vbll_rule"] == "training-map evaluation, rule-based"


def test_pictures_are_read_from_the_store_and_linked_beside_the_document(tmp_path):
    from pipeline.export_results import PICTURES, pictures

    _store(tmp_path)
    data = pictures(tmp_path)
    assert set(data) == set(PICTURES) and all(png.startswith(b"\x89PNG") for png in data.values())
    files = {"fig1": "paper_profile_fig1.png", "calibration": "paper_profile_calibration.png"}
    text = export(tmp_path, "paper", picture_files=files)
    assert "](paper_profile_fig1.png)" in text and "](paper_profile_calibration.png)" in text
    assert str(tmp_path) not in text.split("## Selector diagnostics")[1]
    (tmp_path / "figure_1" / "current" / "figure.png").unlink()
    with pytest.raises(FileNotFoundError, match="figure.png.*materialize figure_1"):
        pictures(tmp_path)


def _rule_block(tmp_path, n=12):
    """The three fixed rule rows, VBLL-CF-rule 0.5 nats below Track-rule and the oracle 1 nat below, on `n`
    paired seeds (noise of 0.05 nats), as a partial run of the rule-execution block would leave them."""
    from components.evaluation.rollout import MethodEvaluation

    rng = np.random.default_rng(0)
    base = 12 + rng.normal(0, 1, n)
    rows = {
        "eval_track_rule": ("Track-rule", base),
        "eval_reacq_rule": ("Reacq-rule", base + 0.8),
        "eval_explore_rule": ("Explore-rule", base + 1.5),
        "eval_vbll_cf_rule": ("VBLL-CF-rule (ours)", base - 0.5),
        "eval_oracle_rule": ("Oracle-rule (ours)", base - 1.0),
    }
    for key, (name, nll) in rows.items():
        nll = nll + rng.normal(0, 0.05, n)
        episodes = pd.DataFrame(
            {"seed": [f"s{i}" for i in range(n)], "nll": nll, "rmse": 1.0, "entropy": nll}
        )
        save_artifact(MethodEvaluation(name, episodes, pd.DataFrame({"step": [0]})), tmp_path / key)


def test_partial_export_decides_the_claims_of_the_rows_it_has_and_names_what_is_missing(tmp_path):
    from params.evaluation import EvaluationParams
    from pipeline.export_results import PARTIAL_CLAIMS

    _rule_block(tmp_path)
    key, title = TABLES[-1]  # one rendered table of the run
    timing = {"started_at": "2026-12-25T04:00:00+00:00", "wall_s": 60.0, "cpu_s": 50.0}
    save_artifact(RenderedTable(key, f"| {key} |", "a\n1\n", "", {}), tmp_path / key, timing)
    # With stage timings (every real export has them), the missing sections must still be listed.
    text = export(
        tmp_path, "paper_fp32", partial=EvaluationParams(), stages={key: "tables", "table_i": "tables"}
    )
    assert "A partial run" in text and PARTIAL_CLAIMS in text and f"| {key} |" in text
    # Only C7 can be decided on the rule block (VBLL-CF-rule keeps its label C7b without VBLL-rule), and
    # VBLL-CF-rule's 0.5 nats over 12 episodes decide it.
    assert "C7b (ours)" in text and "VBLL-CF-rule (ours) beats the best fixed expert (Track-rule)" in text
    claim = next(line for line in text.splitlines() if line.startswith("| C7b (ours) | VBLL-CF"))
    assert "**holds** | 12 |" in claim and "| C1 |" not in text
    # The oracle-gap share: about 0.5 of the 1-nat gap.
    share = re.search(
        r"\| C7b \(ours\) \| VBLL-CF-rule \(ours\) \| Track-rule \| 12 \| ([+-][0-9.]+) \[", text
    )
    assert share and 0.4 < float(share.group(1)) < 0.6
    # The oracle gap, Table I's extra, from the rows themselves: Track-rule is best, the oracle 1 nat below.
    gap = re.search(r"Gap NLL\(Track-rule\) - NLL\(oracle\) = ([+-][0-9.]+) nats", text)
    assert gap and 0.9 < float(gap.group(1)) < 1.1 and "(H = 20 steps)" in text
    missing = text.split("## Not materialized in this partial run")[1]
    assert "`table_i`" in missing and "`figure_1`" in missing and "`selector_diagnostics`" in missing
    assert f"`{key}`" not in missing


def test_partial_export_of_a_store_without_the_stage_says_its_claims_are_not_decided(tmp_path):
    from params.evaluation import EvaluationParams

    _rule_block(tmp_path)
    text = export(tmp_path, "paper_fp32", heldout=True, partial=EvaluationParams())
    held = text.split(f"## {HELDOUT[0][1]}")[1].split("## ")[0]
    assert "no evaluation of this stage in the store" in held and "C7" not in held
