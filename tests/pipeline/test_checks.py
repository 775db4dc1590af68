"""The smoke graph's asset checks, each invoked directly on a good and on a broken value (no materialization).

Every check must pass the good value, fail the broken one, and report observed and expected values as
metadata; only the identical-rows check is a warning, and every other check is blocking.
"""

from __future__ import annotations

import io
import math

import dagster as dg
import numpy as np
import pandas as pd
import pytest
from PIL import Image

from components.artifacts import save_artifact
from components.evaluation.registry import all_methods
from components.evaluation.registry import table_i as registry_table_i
from components.evaluation.registry import table_iii as registry_table_iii
from components.evaluation.rollout import MethodEvaluation
from components.models.checkpoint import PolicyCheckpoint
from components.reports import tables
from components.reports.artifact import Figure, RenderedTable
from params import load_profile, profile_path
from pipeline import checks
from pipeline.io_manager import ArtifactIOManager

SMOKE = load_profile(profile_path("smoke"))
BY_NAME = {key.name: c for c in checks.build(SMOKE) for key in c.check_keys}


def _meta(result: dg.AssetCheckResult) -> dict:
    return {k: getattr(v, "value", v) for k, v in result.metadata.items()}


def _assert_reports(result: dg.AssetCheckResult) -> None:
    keys = set(result.metadata)
    assert any(k.startswith("observed_") for k in keys) and any(k.startswith("expected_") for k in keys)
    assert "problems" in keys


def test_one_check_per_checkpoint_and_evaluation_and_only_the_rows_warning_is_not_blocking():
    evals = {f"{s.asset_name}_complete" for s in all_methods(SMOKE.evaluation)}
    assert len(evals) == 21 and evals <= set(BY_NAME)
    assert {"diffusion_checkpoint_loss_fell", "mattdiff_checkpoint_loss_fell"} <= set(BY_NAME)
    assert {"table_iv_complete", "figure_1_png", "table_i_distinct_rows"} <= set(BY_NAME)
    blocking = {name for name, c in BY_NAME.items() if all(s.blocking for s in c.check_specs)}
    assert set(BY_NAME) - blocking == {"table_i_distinct_rows"}


def _table_iv(times: dict[str, float]) -> RenderedTable:
    t = tables.inference_table(times, "Test CPU, 1 torch threads")
    return RenderedTable("IV", t.to_markdown(), t.to_csv(), t.to_latex(), {})


def test_table_iv_check():
    check = BY_NAME["table_iv_complete"]
    good = check(_table_iv({"Explore-rule": 3.0, "MATT-Diff": 11.0, "VBLL": 12.0}))
    assert good.passed and _meta(good)["observed_device"] == "Test CPU, 1 torch threads"
    bad = check(_table_iv({"Explore-rule": 3.0, "VBLL": 12.0}))
    assert not bad.passed and "expected" in _meta(bad)["problems"]
    assert _meta(bad)["expected_rows"] == list(tables.TABLE_IV_METHODS)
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


def _table_i(duplicate: bool) -> RenderedTable:
    rng = np.random.default_rng(0)
    results = {}
    for _, rows in tables.TABLE_I_BLOCKS:
        for name in rows:
            results[name] = pd.DataFrame(
                {
                    "seed": [0, 1],
                    "rmse": rng.uniform(400, 500, 2),
                    "nll": rng.uniform(14, 15, 2),
                    "entropy": 13.0,
                }
            )
    if duplicate:
        results["VBLL-rule"] = results["Explore-rule"]
    t = tables.table_i(results)
    return RenderedTable("I", t.to_markdown(), t.to_csv(), t.to_latex(), {})


def test_identical_rows_check_warns():
    check = BY_NAME["table_i_distinct_rows"]
    good = check(_table_i(duplicate=False))
    assert good.passed and _meta(good)["observed_identical_rows"] == []
    bad = check(_table_i(duplicate=True))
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


# Tables I-III completeness (`table_problems`) on tables rendered by components/reports/tables.py from
# hand-made per-episode results: a complete table passes; a missing row, a NaN cell or a method with the
# wrong number of episodes is reported by name.

EPISODES = 3
LAMBDAS = (0.0, 0.1, 1.0, 3.0)


def _episode_frame(n: int, offset: float) -> pd.DataFrame:
    i = np.arange(n, dtype=float)
    return pd.DataFrame(
        {
            "seed": np.arange(n),
            "rmse": 10 + offset + i,
            "nll": 5 + offset + i,
            "entropy": 4 + i,
            "selected_explore": 0.5,
            "selected_reacquire": 0.3,
            "selected_track": 0.2,
        }
    )


def _method_results(episodes: dict[str, int] | None = None) -> dict[str, pd.DataFrame]:
    names = [s.name for s in registry_table_i(1.0)] + [s.name for s in registry_table_iii(LAMBDAS)]
    names += ["VBLL-UCB", "VBLL-TS"]
    episodes = episodes or {}
    return {n: _episode_frame(episodes.get(n, EPISODES), 0.5 * k) for k, n in enumerate(dict.fromkeys(names))}


def _rendered(table: tables.Table) -> RenderedTable:
    return RenderedTable(table.name, table.to_markdown(), table.to_csv(), table.to_latex())


def _tables_i_to_iii(results: dict[str, pd.DataFrame]) -> dict[str, tables.Table]:
    return {
        "I": tables.table_i(results, selecting=[s.name for s in registry_table_i(1.0) if s.selects]),
        "II": tables.table_ii(results),
        "III": tables.table_iii(results, LAMBDAS),
    }


ROWS = {"I": len(registry_table_i(1.0)), "II": 4, "III": len(LAMBDAS)}


@pytest.mark.parametrize("name", ["I", "II", "III"])
def test_complete_tables_pass(name: str) -> None:
    table = _tables_i_to_iii(_method_results())[name]
    assert len(table.frame) == ROWS[name]
    assert checks.table_problems(_rendered(table), ROWS[name], EPISODES) == []


@pytest.mark.parametrize("name", ["I", "II", "III"])
def test_a_missing_row_is_reported(name: str) -> None:
    table = _tables_i_to_iii(_method_results())[name]
    short = tables.Table(
        table.name, table.frame.iloc[1:].reset_index(drop=True), table.row_header, table.show_blocks
    )
    assert checks.table_problems(_rendered(short), ROWS[name], EPISODES) == [
        f"{ROWS[name] - 1} rows, expected {ROWS[name]}"
    ]


@pytest.mark.parametrize("column", ["rmse_std", "nll_mean", "entropy_mean"])
def test_a_nan_cell_is_reported_with_its_column(column: str) -> None:
    table = _tables_i_to_iii(_method_results())["I"]
    frame = table.frame.copy()
    frame.loc[2, column] = float("nan")
    problems = checks.table_problems(_rendered(tables.Table("I", frame)), ROWS["I"], EPISODES)
    assert problems == [f"NaN in columns {[column]}"]


def test_a_method_with_the_wrong_episode_count_is_named() -> None:
    results = _method_results({"VBLL-rule": EPISODES - 1, "VBLL lambda=0.1": EPISODES + 2})
    got = {
        name: checks.table_problems(_rendered(t), ROWS[name], EPISODES)
        for name, t in _tables_i_to_iii(results).items()
    }
    assert got["I"] == [f"methods without {EPISODES} episodes: ['VBLL-rule']"]
    assert got["II"] == []
    assert got["III"] == [f"methods without {EPISODES} episodes: ['0.1']"]


def test_several_problems_are_all_reported() -> None:
    table = _tables_i_to_iii(_method_results({"Track-rule": 1}))["I"]
    frame = table.frame.iloc[:-1].copy()
    frame.loc[1, "nll_std"] = float("nan")
    problems = checks.table_problems(_rendered(tables.Table("I", frame)), ROWS["I"], EPISODES)
    assert len(problems) == 3
    assert problems[0].startswith(f"{ROWS['I'] - 1} rows") and "nll_std" in problems[1]
    assert "Track-rule" in problems[2]


def test_tables_i_to_iii_checks_are_blocking_with_the_registry_rows_and_profile_episode_frame() -> None:
    p = SMOKE.evaluation
    rows = {"table_i": len(registry_table_i(p.lam)), "table_ii": 4, "table_iii": len(p.lambdas)}
    for asset, n in rows.items():
        (spec,) = BY_NAME[f"{asset}_complete"].check_specs
        assert spec.blocking
        assert spec.description == f"{asset} has all {n} rows, {p.episodes} episodes each, and no NaN"


def test_the_check_fails_a_broken_table_and_passes_a_complete_one() -> None:
    check = checks._completeness_check("table_ii", 4, EPISODES)
    good = _rendered(_tables_i_to_iii(_method_results())["II"])
    bad = _rendered(_tables_i_to_iii(_method_results({"VBLL-TS": 1}))["II"])
    ok, broken = check(good), check(bad)
    assert isinstance(ok, dg.AssetCheckResult) and ok.passed and ok.metadata["problems"].value == "none"
    assert not broken.passed
    assert broken.metadata["problems"].value == f"methods without {EPISODES} episodes: ['VBLL-TS']"


def test_build_makes_every_check_of_the_graph() -> None:
    """`build` called here (not at import), so mutation testing attributes it to a test."""
    built = {key.name: c for c in checks.build(SMOKE) for key in c.check_keys}
    evals = {f"{s.asset_name}_complete" for s in all_methods(SMOKE.evaluation)}
    fixed = {
        "table_i_complete",
        "table_ii_complete",
        "table_iii_complete",
        "table_iv_complete",
        "figure_1_png",
        "diffusion_checkpoint_loss_fell",
        "mattdiff_checkpoint_loss_fell",
        "table_i_distinct_rows",
    }
    assert set(built) == fixed | evals and len(built) == len(fixed) + len(evals)
    p = SMOKE.evaluation
    rows = {"table_i": len(registry_table_i(p.lam)), "table_ii": 4, "table_iii": len(p.lambdas)}
    for asset, n in rows.items():
        (spec,) = built[f"{asset}_complete"].check_specs
        assert spec.description == f"{asset} has all {n} rows, {p.episodes} episodes each, and no NaN"
    evaluation = built["eval_vbll_complete"]
    assert evaluation(_evaluation(p.episodes)).passed
    assert not evaluation(_evaluation(p.episodes - 1)).passed
    meta = _meta(evaluation(_evaluation(p.episodes)))
    assert meta["expected_episodes"] == p.episodes and meta["expected_steps"] == [p.steps]


def test_problems_are_joined_and_none_is_said() -> None:
    check = BY_NAME["eval_vbll_complete"]
    p = SMOKE.evaluation
    assert _meta(check(_evaluation(p.episodes)))["problems"] == "none"
    short = _meta(check(_evaluation(p.episodes - 1)))["problems"]
    nan = _meta(check(_evaluation(p.episodes, nll_nan=True)))["problems"]
    both = _meta(check(_evaluation(p.episodes - 1, nll_nan=True)))["problems"]
    assert both == f"{short}; {nan}", (short, nan, both)
