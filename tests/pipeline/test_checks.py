"""The smoke graph's asset checks, each invoked directly on a good and on a broken value (no materialization).

Every check must pass the good value, fail the broken one, and report observed and expected values as
metadata; only the identical-rows check is a warning, and every other check is blocking.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import dagster as dg
import numpy as np
import pandas as pd
import pytest
from PIL import Image

from components.artifacts import save_artifact
from components.evaluation.registry import (
    TableLayout,
    all_methods,
    episode_counts,
    selector_methods,
    table_iv,
    table_layouts,
)
from components.evaluation.rollout import MethodEvaluation
from components.experts.experts import EXPERT_NAMES
from components.models.checkpoint import PolicyCheckpoint
from components.reports import tables
from components.reports.artifact import Figure, RenderedTable, SelectorDiagnostics
from components.reports.inference_time import inference_table
from params import load_profile, profile_path
from pipeline.checks import evaluation_complete, table_complete
from pipeline.definitions import STAGES, build_definitions
from pipeline.io_manager import ArtifactIOManager

SMOKE = load_profile(profile_path("smoke"))
TABLE_I = table_layouts(SMOKE.evaluation)["table_i"]
"""The profile's Table I: the paper's rows and ours."""
DEFS = build_definitions(SMOKE, Path("/nonexistent-store"))
BY_NAME = {key.name: c for c in DEFS.asset_checks for key in c.check_keys}
"""Every check of the smoke graph, as the asset factories declare them beside their assets."""


def _meta(result: dg.AssetCheckResult) -> dict:
    return {k: getattr(v, "value", v) for k, v in result.metadata.items()}


def _assert_reports(result: dg.AssetCheckResult) -> None:
    keys = set(result.metadata)
    assert any(k.startswith("observed_") for k in keys) and any(k.startswith("expected_") for k in keys)
    assert "problems" in keys


@pytest.mark.parametrize("stage", STAGES, ids=lambda m: m.__name__.rsplit(".", 1)[-1])
def test_every_check_is_declared_by_the_factory_of_its_asset(stage):
    """A stage's build returns each check beside the asset it checks (STYLE 18), never another stage's."""
    built = stage.build(SMOKE)
    assets = {key for d in built if not isinstance(d, dg.AssetChecksDefinition) for key in d.keys}
    checked = {c.asset_key for d in built if isinstance(d, dg.AssetChecksDefinition) for c in d.check_keys}
    assert checked <= assets


def test_one_check_per_checkpoint_and_evaluation_and_only_the_rows_warning_is_not_blocking():
    evals = {f"{s.asset_name}_complete" for s in all_methods(SMOKE.evaluation)}
    # with ours: Oracle-rule, VBLL-CF-rule, Online-VBLL-rule, VBLL-CF
    assert len(evals) == 26 and evals <= set(BY_NAME)
    assert {"diffusion_checkpoint_loss_fell", "mattdiff_checkpoint_loss_fell"} <= set(BY_NAME)
    assert {"table_iv_complete", "figure_1_png", "table_i_distinct_rows"} <= set(BY_NAME)
    assert "selector_diagnostics_complete" in BY_NAME
    blocking = {name for name, c in BY_NAME.items() if all(s.blocking for s in c.check_specs)}
    assert set(BY_NAME) - blocking == {"table_i_distinct_rows"}


def _table_iv(times: dict[str, float]) -> RenderedTable:
    stats = {m: {"mean": v, "median": v, "p95": v} for m, v in times.items()}
    t = inference_table(stats, "Test CPU, 1 torch threads")
    return RenderedTable("IV", t.to_markdown(), t.to_csv(), t.to_latex(), {})


def test_table_iv_check():
    check = BY_NAME["table_iv_complete"]
    good = check(_table_iv({"Explore-rule": 3.0, "MATT-Diff": 11.0, "VBLL": 12.0}))
    assert good.passed and _meta(good)["observed_device"] == "Test CPU, 1 torch threads"
    bad = check(_table_iv({"Explore-rule": 3.0, "VBLL": 12.0}))
    assert not bad.passed and "expected" in _meta(bad)["problems"]
    assert _meta(bad)["expected_rows"] == [r.label for r in table_iv().rows]
    _assert_reports(bad)


def _png() -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (30, 20), "white").save(buf, format="PNG")
    return buf.getvalue()


@pytest.mark.parametrize(("png", "passed"), [(_png(), True), (b"", False), (None, False)])
def test_figure_check_reads_the_stored_file(tmp_path, png, passed):
    if png is not None:
        save_artifact(Figure(png, "three trajectories"), tmp_path / "figure_1")
    context = dg.build_asset_check_context(
        resources={"io_manager": ArtifactIOManager(base_dir=str(tmp_path))}
    )
    result = BY_NAME["figure_1_png"](context)
    assert result.passed is passed
    meta = _meta(result)
    assert meta["observed_bytes"] == (0 if png is None else len(png))
    assert meta["observed_path"] == str(tmp_path / "figure_1" / "current" / "figure.png")
    _assert_reports(result)


@pytest.mark.parametrize(
    ("losses", "passed"),
    [
        (tuple(np.linspace(1.0, 0.2, 200)), True),
        (tuple(np.linspace(0.2, 1.0, 200)), False),
        ((1.0, math.nan, 0.5, 0.1), False),
    ],
)
def test_checkpoint_check(losses, passed):
    # The check reads only the training curve; no network is needed for it.
    result = BY_NAME["diffusion_checkpoint_loss_fell"](PolicyCheckpoint(None, losses))
    assert result.passed is passed
    assert _meta(result)["observed_steps"] == len(losses)
    _assert_reports(result)


def _evaluation(n: int, nll_nan: bool = False) -> MethodEvaluation:
    p = SMOKE.evaluation
    episodes = pd.DataFrame(
        {
            "episode": range(n),
            "steps": p.steps,
            "rmse": 400.0,
            "nll": [math.nan if nll_nan and e == 0 else 14.0 for e in range(n)],
            "entropy": 13.0,
        }
    )
    return MethodEvaluation("VBLL", episodes, pd.DataFrame())


def test_evaluation_check():
    check = BY_NAME["eval_vbll_complete"]
    p = SMOKE.evaluation
    good = check(_evaluation(p.episodes))
    assert good.passed and _meta(good)["expected_episodes"] == p.episodes == _meta(good)["observed_episodes"]
    short = check(_evaluation(p.episodes - 1))
    assert not short.passed and _meta(short)["observed_episodes"] == p.episodes - 1
    nan = check(_evaluation(p.episodes, nll_nan=True))
    assert not nan.passed and "['nll']" in _meta(nan)["problems"]
    _assert_reports(nan)


def _rendered(layout: TableLayout, duplicate: bool = False) -> RenderedTable:
    """One of Tables I-III over each row's episode count, rendered as the pipeline renders it."""
    rng = np.random.default_rng(0)
    results = {}
    counts = episode_counts(layout, SMOKE.evaluation)  # rule rows run more episodes than learned ones
    for spec in layout:
        n = counts[spec.name]
        results[spec.name] = pd.DataFrame(
            {
                "seed": range(n),
                "rmse": rng.uniform(400, 500, n),
                "nll": rng.uniform(14, 15, n),
                "entropy": 13.0,
                **{f"selected_{name}": 1 / len(EXPERT_NAMES) for name in EXPERT_NAMES},
            }
        )
    if duplicate:
        results["VBLL-rule"] = results["Explore-rule"]
    t = tables.render_table(layout, results)
    return RenderedTable(layout.name, t.to_markdown(), t.to_csv(), t.to_latex(), {})


def _with_csv(table: RenderedTable, frame: pd.DataFrame) -> RenderedTable:
    return RenderedTable(table.name, table.markdown, frame.to_csv(index=False), table.latex, table.extras)


def test_table_i_completeness_check():
    """Blank selection shares on the rows that do not select are by design; a missing row, a share on a
    fixed expert or a wrong episode count are not."""
    check = BY_NAME["table_i_complete"]
    good = _rendered(TABLE_I)
    frame = pd.read_csv(io.StringIO(good.csv))
    assert frame["explore_pct"].isna().any() and check(good).passed
    meta = _meta(check(good))
    assert meta["expected_rows"] == meta["observed_rows"] == [r.label for r in TABLE_I.rows]
    assert meta["observed_episodes"] == meta["expected_episodes"]
    assert meta["observed_nan_columns"] == [] and "VBLL" in meta["observed_rows_with_shares"]
    _assert_reports(check(good))
    missing = check(_with_csv(good, frame.drop(index=3)))
    assert not missing.passed and "expected" in _meta(missing)["problems"]
    assert "Random-rule" not in _meta(missing)["observed_rows"]
    fixed = frame.assign(explore_pct=frame["explore_pct"].fillna(50.0))
    wrong = check(_with_csv(good, fixed))
    assert not wrong.passed and "Track-rule" in _meta(wrong)["problems"]
    short = check(_with_csv(good, frame.assign(n_episodes=1)))
    problems = _meta(short)["problems"]
    assert not short.passed and set(_meta(short)["observed_episodes"].values()) == {1}
    assert "VBLL (1, expected 2)" in problems and "Track-rule (1, expected 3)" in problems
    # A rule-based row over the learned rows' count is as incomplete as one over too few.
    track = frame["method"] == "Track-rule"
    swapped = check(_with_csv(good, frame.assign(n_episodes=frame["n_episodes"].where(~track, 2))))
    assert not swapped.passed and "Track-rule (2, expected 3)" in _meta(swapped)["problems"]
    nan = check(_with_csv(good, frame.assign(nll_mean=math.nan)))
    assert not nan.passed and "NaN in columns ['nll_mean']" in _meta(nan)["problems"]


def test_identical_rows_check_warns():
    check = BY_NAME["table_i_distinct_rows"]
    good = check(_rendered(TABLE_I))
    assert good.passed and _meta(good)["observed_identical_rows"] == []
    bad = check(_rendered(TABLE_I, duplicate=True))
    assert not bad.passed and bad.severity == dg.AssetCheckSeverity.WARN
    assert _meta(bad)["observed_identical_rows"] == [["Explore-rule", "VBLL-rule"]]
    assert _meta(bad)["problems"] == "Explore-rule = VBLL-rule: identical rows"


def test_figure_check_gets_the_store_from_the_io_manager_in_a_run(tmp_path):
    @dg.asset(name="figure_1")
    def figure_1() -> Figure:
        return Figure(_png(), "three trajectories")

    result = dg.materialize(
        [figure_1, BY_NAME["figure_1_png"]],
        resources={"io_manager": ArtifactIOManager(base_dir=str(tmp_path))},
    )
    (evaluation,) = result.get_asset_check_evaluations()
    assert evaluation.passed and evaluation.metadata["observed_width"].value == 30


def test_a_rule_evaluation_is_checked_against_rule_episodes():
    """Each evaluation's check expects its own kind's count: the smoke profile runs more rule-based
    episodes than learned ones, so a rule row with the learned count fails and one with its own passes."""
    p = SMOKE.evaluation
    assert p.rule_episodes != p.episodes
    check = BY_NAME["eval_track_rule_complete"]
    assert check(_evaluation(p.rule_episodes)).passed
    wrong = check(_evaluation(p.episodes))
    assert not wrong.passed and _meta(wrong)["expected_episodes"] == p.rule_episodes
    assert BY_NAME["eval_oracle_rule_complete"](_evaluation(p.oracle_episodes)).passed


def _diagnostics(methods: list[str]) -> SelectorDiagnostics:
    rows = [
        {"method": m, "rule": "lcb", "source": src, "window": w, "states": 12, "regret": 0.5, "distinct": 0.5}
        | {"accuracy": 0.5, "rank_corr": 0.1, "rank_corr_pooled": 0.2, "coverage_50": 0.5, "coverage_90": 0.9}
        for m in methods
        for src in ("heldout_demonstrations", "evaluation")
        for w in (SMOKE.horizons.T_act, 20)
    ]
    cal = pd.DataFrame(columns=["method", "source", "window", "level", "coverage"])
    return SelectorDiagnostics(pd.DataFrame(rows), cal, _png())


def test_diagnostics_check_expects_every_selector_method_and_a_calibration_png():
    """The selector diagnostics had no check: now every selector method must be scored, and the picture
    must decode."""
    check = BY_NAME["selector_diagnostics_complete"]
    methods = [s.name for s in selector_methods()]
    good = check(_diagnostics(methods))
    assert good.passed and _meta(good)["observed_methods"] == methods == _meta(good)["expected_methods"]
    assert _meta(good)["observed_calibration_width"] == 30
    _assert_reports(good)
    short = check(_diagnostics(methods[:-1]))
    assert not short.passed and "expected" in _meta(short)["problems"]
    broken = _diagnostics(methods)
    bad_png = check(SelectorDiagnostics(broken.table, broken.calibration, b"not a png"))
    assert not bad_png.passed and "the calibration PNG is not a PNG" in _meta(bad_png)["problems"]


def test_every_check_runs_at_the_priority_of_its_asset():
    """A blocking check takes its asset's `dagster/priority` tag, so it runs before the asset's dependents
    (Oracle-rule's at 30, a checkpoint's at 20); an asset without a declared priority and its checks run
    at 0. The definitions are built here, inside the test, so that the tags come from the code under test."""
    built = [d for stage in STAGES for d in stage.build(SMOKE)]
    asset_tags = {
        key: d.node_def.tags["dagster/priority"]
        for d in built
        if not isinstance(d, dg.AssetChecksDefinition)
        for key in d.keys
    }
    check_tags = {
        key.name: (d.node_def.tags["dagster/priority"], asset_tags[key.asset_key])
        for d in built
        if isinstance(d, dg.AssetChecksDefinition)
        for key in d.check_keys
    }
    assert {name: check for name, (check, _) in check_tags.items()} == {
        name: asset for name, (_, asset) in check_tags.items()
    }
    assert check_tags["eval_oracle_rule_complete"][0] == "30"
    assert check_tags["diffusion_checkpoint_loss_fell"][0] == "20"
    assert check_tags["table_i_complete"][0] == check_tags["eval_track_rule_complete"][0] == "0"


@pytest.mark.parametrize("asset", ["table_i", "table_ii", "table_iii"])
def test_a_table_check_expects_the_layouts_rows_and_counts(asset):
    """The expected values a Table I-III check reports are its layout's rows, each row's episode count and
    no NaN column; a passing check says 'none' under problems."""
    layout = table_layouts(SMOKE.evaluation)[asset]
    counts = episode_counts(layout, SMOKE.evaluation)
    result = table_complete(layout, counts)(_rendered(layout))
    meta = _meta(result)
    assert result.passed and result.severity == dg.AssetCheckSeverity.ERROR
    assert meta["expected_rows"] == [r.label for r in layout.rows] == meta["observed_rows"]
    assert meta["expected_episodes"] == {r.label: counts[r.spec.name] for r in layout.rows}
    assert meta["expected_nan_columns"] == [] and meta["problems"] == "none"


def test_a_failed_check_lists_every_problem_separated_by_semicolons():
    p = SMOKE.evaluation
    ev = _evaluation(p.episodes - 1, nll_nan=True)
    result = evaluation_complete("eval_vbll", p.episodes, p.steps)(ev)
    assert not result.passed and result.severity == dg.AssetCheckSeverity.ERROR
    assert _meta(result)["problems"] == (
        f"episodes {list(range(p.episodes - 1))}, expected 0..{p.episodes - 1}; NaN or infinite ['nll']"
    )
