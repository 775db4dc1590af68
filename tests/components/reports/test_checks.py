"""The asset checks' pure tests, each on a good value and on deliberately broken ones.

Why each case exists: a check that cannot fail is worthless, so every problem the pipeline's checks name
(a missing row, a missing device, an empty or fake PNG, a NaN or rising loss, a wrong episode or step
count, a NaN metric, two identical rows) is produced here once and must be reported.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from components.evaluation.registry import episode_counts, table_ii, table_iv
from components.reports.checks import (
    diagnostics_findings,
    evaluation_findings,
    identical_rows,
    inference_table_findings,
    loss_findings,
    png_bytes_findings,
    png_findings,
    table_findings,
)
from components.reports.inference_time import inference_table
from components.reports.tables import render_table
from params.evaluation import EvaluationParams

DEVICE = "AMD EPYC 7B13, 1 torch threads, torch 2.13.0"
TABLE_IV_METHODS = tuple(r.label for r in table_iv().rows)
"""Table IV's rows, from its layout."""


def _table_iv_csv(times: dict[str, float], device: str = DEVICE) -> str:
    stats = {m: {"mean": v, "median": v, "p95": v} for m, v in times.items()}
    return inference_table(stats, device).to_csv()


def test_table_iv_complete_passes():
    problems, observed = inference_table_findings(
        _table_iv_csv({"Explore-rule": 3.4, "MATT-Diff": 11.7, "VBLL": 12.1}), TABLE_IV_METHODS
    )
    assert problems == []
    assert observed == {"rows": list(TABLE_IV_METHODS), "device": DEVICE}


def test_table_iv_missing_row_fails():
    problems, observed = inference_table_findings(
        _table_iv_csv({"Explore-rule": 3.4, "VBLL": 12.1}), TABLE_IV_METHODS
    )
    assert problems == [f"rows ['Explore-rule', 'VBLL'], expected {list(TABLE_IV_METHODS)}"]
    assert observed["rows"] == ["Explore-rule", "VBLL"]


@pytest.mark.parametrize("device", ["", "   "])
def test_table_iv_without_device_fails(device):
    csv = pd.DataFrame(
        {"method": list(TABLE_IV_METHODS), "ms_per_step": [1.0, 2.0, 3.0], "device": device}
    ).to_csv(index=False)
    problems, _ = inference_table_findings(csv, TABLE_IV_METHODS)
    assert problems == ["expected one named device for every row, got none"]


def test_table_iv_bad_time_and_missing_column_fail():
    csv = pd.DataFrame(
        {"method": list(TABLE_IV_METHODS), "ms_per_step": [1.0, math.nan, -2.0], "device": DEVICE}
    ).to_csv(index=False)
    assert inference_table_findings(csv, TABLE_IV_METHODS)[0] == [
        "no finite positive time for ['MATT-Diff', 'VBLL']"
    ]
    no_device = "method,ms_per_step\nVBLL,1.0\n"
    assert inference_table_findings(no_device, TABLE_IV_METHODS)[0] == ["CSV lacks columns ['device']"]


def _png(tmp_path, size=(12, 7)):
    buf = io.BytesIO()
    Image.new("RGB", size, "white").save(buf, format="PNG")
    path = tmp_path / "figure.png"
    path.write_bytes(buf.getvalue())
    return path


def test_real_png_passes(tmp_path):
    path = _png(tmp_path)
    problems, observed = png_findings(path)
    assert problems == []
    assert observed["width"] == 12 and observed["height"] == 7 and observed["bytes"] == path.stat().st_size


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (None, "does not exist"),
        (b"", "is empty"),
        (b"GIF89a not a png", "is not a PNG"),
        (b"\x89PNG\r\n\x1a\n truncated", "does not decode"),
    ],
)
def test_bad_png_fails_naming_the_file(tmp_path, content, problem):
    path = tmp_path / "figure.png"
    if content is not None:
        path.write_bytes(content)
    problems, observed = png_findings(path)
    assert len(problems) == 1 and str(path) in problems[0] and problem in problems[0]
    assert observed["bytes"] == (0 if content is None else len(content))


def test_falling_loss_passes():
    losses = list(np.linspace(1.0, 0.1, 400))
    problems, observed = loss_findings(losses)
    assert problems == []
    assert observed["steps"] == 400
    assert observed["loss_first_5pct"] == pytest.approx(np.mean(losses[:20]))
    assert observed["loss_last_5pct"] == pytest.approx(np.mean(losses[-20:]))


def test_flat_or_rising_loss_fails():
    assert "did not fall" in loss_findings([0.5] * 100)[0][0]
    assert "did not fall" in loss_findings(list(np.linspace(0.1, 1.0, 100)))[0][0]


def test_nan_loss_fails_naming_the_step():
    losses = list(np.linspace(1.0, 0.1, 100))
    losses[57] = math.nan
    problems, _ = loss_findings(losses)
    assert problems == ["1 non-finite losses, the first at step 57"]  # in the middle: both ends finite
    assert loss_findings([])[0] == ["no training loss recorded"]


def _episodes(n: int = 3, steps: int = 120) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "episode": range(n),
            "steps": steps,
            "rmse": np.linspace(400, 500, n),
            "nll": np.linspace(14, 15, n),
            "entropy": np.linspace(13, 14, n),
            "selected_explore": math.nan,  # learned methods without k: NaN is legitimate here
        }
    )


def test_complete_evaluation_passes():
    problems, observed = evaluation_findings(_episodes(), n_episodes=3, steps=120)
    assert problems == []
    assert observed["episodes"] == 3 and observed["steps"] == [120]
    assert observed["nll_mean"] == pytest.approx(14.5)


def test_wrong_episode_count_fails():
    problems, observed = evaluation_findings(_episodes(n=2), n_episodes=3, steps=120)
    assert problems == ["episodes [0, 1], expected 0..2"]
    assert observed["episodes"] == 2


def test_short_episode_and_nan_metric_fail():
    ep = _episodes()
    ep.loc[1, "steps"] = 80
    ep.loc[2, "nll"] = math.nan
    problems, _ = evaluation_findings(ep, n_episodes=3, steps=120)
    assert problems == ["episodes [1] do not have 120 steps", "NaN or infinite ['nll']"]
    assert evaluation_findings(ep.drop(columns="entropy"), 3, 120)[0] == ["episodes lack columns ['entropy']"]


def test_identical_rows_are_grouped_in_table_order():
    frame = pd.DataFrame(
        {
            "method": ["A", "B", "C", "D", "E", "F"],
            "rmse_mean": [1.0, 2.0, 1.0, 1.0, 2.0, 5.0],
            "nll_mean": [3.0, 4.0, 3.0, 3.0 + 1e-12, 4.0, math.nan],
        }
    )
    assert identical_rows(frame, ["rmse_mean", "nll_mean"]) == [["A", "C"], ["B", "E"]]
    assert identical_rows(frame, ["rmse_mean"]) == [["A", "C", "D"], ["B", "E"]]
    assert identical_rows(frame.iloc[[0, 1, 5]], ["rmse_mean", "nll_mean"]) == []


def test_png_bytes_name_their_subject():
    problems, observed = png_bytes_findings(b"GIF89a", "the calibration PNG")
    assert problems == ["the calibration PNG is not a PNG (no PNG signature)"] and observed == {"bytes": 6}


def _table_ii_csv(n: int = 3) -> str:
    results = {
        s.name: pd.DataFrame({"seed": range(n), "rmse": 400.0 + i, "nll": 14.0, "entropy": 13.0})
        for i, s in enumerate(table_ii())
    }
    return render_table(table_ii(), results).to_csv()


def test_a_complete_table_reports_what_it_observed():
    counts = episode_counts(table_ii(), EvaluationParams(episodes=3))
    problems, observed = table_findings(_table_ii_csv(), table_ii(), counts)
    assert problems == []
    assert observed["rows"] == [r.label for r in table_ii().rows]
    assert observed["episodes"] == dict.fromkeys(observed["rows"], 3)
    assert observed["nan_columns"] == [] and observed["rows_with_shares"] == []


def test_an_incomplete_table_reports_the_rows_and_counts_it_has():
    counts = episode_counts(table_ii(), EvaluationParams(episodes=3))
    frame = pd.read_csv(io.StringIO(_table_ii_csv(2)))
    problems, observed = table_findings(frame.drop(index=1).to_csv(index=False), table_ii(), counts)
    assert "rows ['VBLL-Greedy', 'VBLL-TS', 'VBLL-LCB']" in problems[0]
    assert "VBLL-Greedy (2, expected 3)" in problems[1]
    assert observed["episodes"] == {"VBLL-Greedy": 2, "VBLL-TS": 2, "VBLL-LCB": 2}


def _diagnostics(methods=("VBLL", "DDPM-MoE Selection")) -> pd.DataFrame:
    rows = [
        {
            "method": m,
            "source": src,
            "window": w,
            "states": states,
            "regret": 0.25,
            "distinct": 0.5,
            "accuracy": 0.75,
            "coverage_50": math.nan if m.endswith("MoE Selection") else 0.5,
            "coverage_90": math.nan if m.endswith("MoE Selection") else 0.9,
        }
        for m in methods
        for src, states in (("heldout_demonstrations", 48), ("evaluation", 12))
        for w in (4, 20)
    ]
    return pd.DataFrame(rows)


def test_complete_diagnostics_pass_and_report_methods_pairs_and_states():
    problems, observed = diagnostics_findings(_diagnostics(), ["DDPM-MoE Selection", "VBLL"])
    assert problems == []
    assert observed["methods"] == ["VBLL", "DDPM-MoE Selection"]
    assert observed["states"] == {"evaluation": 12, "heldout_demonstrations": 48}
    assert len(observed["pairs"]) == 4


@pytest.mark.parametrize(
    ("broken", "problem"),
    [
        (lambda t: t[t["method"] != "VBLL"], "methods ['DDPM-MoE Selection'], expected"),
        (lambda t: pd.concat([t, t.iloc[:1]]), "scored more than once"),
        (lambda t: t.drop(index=0), "not scored on the same (source, window) pairs"),
        (lambda t: t.assign(states=t["states"].where(t["source"] != "evaluation", 0)), "no states from"),
        (lambda t: t.assign(regret=-0.1), "regret is NaN, infinite or negative"),
        (lambda t: t.assign(accuracy=1.5), "accuracy outside [0, 1]"),
        (lambda t: t.assign(distinct=math.nan), "distinct outside [0, 1]"),  # only coverage may be NaN
        (lambda t: t.drop(columns="regret"), "lack columns ['regret']"),
    ],
)
def test_broken_diagnostics_fail_naming_what_is_wrong(broken, problem):
    problems, _ = diagnostics_findings(broken(_diagnostics()), ["VBLL", "DDPM-MoE Selection"])
    assert any(problem in p for p in problems), problems
