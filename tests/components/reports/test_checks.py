"""The asset checks' pure tests, each on a good value and on deliberately broken ones.

Why each case exists: a check that cannot fail is worthless, so every problem the pipeline's checks name
(a missing row, a missing device, an empty or fake PNG, a NaN or rising loss, a wrong episode or step
count, a NaN metric, two identical rows) is produced here once and must be reported. Each finding is
compared whole (the words a researcher reads in the UI, and the observed values beside them), and each
threshold is tried on both sides: exactly the expected episodes, one NaN, a share of exactly 0 or 1 and one
just outside, a regret of 0, one state, a loss whose last 5 % equals its first, a 1 x 1 PNG. A malformed value
(a PNG Pillow cannot decode, a blank count, a time that is no number) is reported, never raised.
"""

from __future__ import annotations

import io
import math
import struct
import zlib

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from components.evaluation.registry import episode_counts, table_ii, table_iv, table_layouts
from components.experts.experts import EXPERT_NAMES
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
from components.reports.markdown import PNG_SIGNATURE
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


# What each finding says, and the boundaries where a check turns from passing to failing.


def _table_ii_frame(n: int = 3) -> pd.DataFrame:
    return pd.read_csv(io.StringIO(_table_ii_csv(n)))


def _table_ii_findings(frame: pd.DataFrame):
    counts = episode_counts(table_ii(), EvaluationParams(episodes=3))
    return table_findings(frame.to_csv(index=False), table_ii(), counts)


def test_every_row_with_a_wrong_count_is_named_with_its_count_and_the_expected_one():
    """One more or one less than the expected episodes both fail; the rows with exactly the count pass."""
    problems, observed = _table_ii_findings(_table_ii_frame().assign(n_episodes=[3, 2, 4, 3]))
    assert problems == [
        "methods without their episode count: VBLL-UCB (2, expected 3), VBLL-TS (4, expected 3)"
    ]
    assert observed["episodes"] == {"VBLL-Greedy": 3, "VBLL-UCB": 2, "VBLL-TS": 4, "VBLL-LCB": 3}


def test_only_the_metric_columns_are_tested_for_nan():
    """A blank block title is a label, not a metric; a blank method label is a wrong row, not a NaN metric."""
    frame = _table_ii_frame()
    assert _table_ii_findings(frame.assign(block=math.nan)) == _table_ii_findings(frame)
    frame.loc[1, "method"] = math.nan
    problems, _ = _table_ii_findings(frame)
    assert problems == [
        "rows ['VBLL-Greedy', nan, 'VBLL-TS', 'VBLL-LCB'], "
        "expected ['VBLL-Greedy', 'VBLL-UCB', 'VBLL-TS', 'VBLL-LCB']",
        "methods without their episode count: nan (3, expected nan)",
    ]


def test_a_blank_episode_count_is_reported_not_raised():
    frame = _table_ii_frame()
    frame.loc[1, "n_episodes"] = math.nan
    problems, observed = _table_ii_findings(frame)
    assert problems == [
        "NaN in columns ['n_episodes']",
        "methods without their episode count: VBLL-UCB (nan, expected 3)",
    ]
    assert math.isnan(observed["episodes"]["VBLL-UCB"]) and observed["episodes"]["VBLL-LCB"] == 3


@pytest.mark.parametrize("column", ["method", "n_episodes", "rmse_std"])
def test_a_table_without_one_of_its_columns_says_which(column):
    frame = _table_ii_frame().drop(columns=column)
    problems, observed = _table_ii_findings(frame)
    assert problems == [f"CSV lacks columns ['{column}']"]
    assert observed == {"columns": list(frame.columns)}


TABLE_I = table_layouts(EvaluationParams(episodes=3))["table_i"]


def _table_i_frame() -> pd.DataFrame:
    """Table I with its shares as the pipeline renders them (blank on the rows that do not select)."""
    counts = episode_counts(TABLE_I, EvaluationParams(episodes=3))
    shares = {f"selected_{name}": 1 / len(EXPERT_NAMES) for name in EXPERT_NAMES}
    results = {
        s.name: pd.DataFrame(
            {"seed": range(counts[s.name]), "rmse": 400.0 + i, "nll": 14.0, "entropy": 13.0}
        ).assign(**(shares if s.selects else {}))
        for i, s in enumerate(TABLE_I)
    }
    return pd.read_csv(io.StringIO(render_table(TABLE_I, results).to_csv()))


def _table_i_findings(frame: pd.DataFrame):
    counts = episode_counts(TABLE_I, EvaluationParams(episodes=3))
    return table_findings(frame.to_csv(index=False), TABLE_I, counts)


def test_table_i_has_shares_on_exactly_the_rows_that_select():
    problems, observed = _table_i_findings(_table_i_frame())
    assert problems == []
    assert observed["rows_with_shares"] == [r.label for r in TABLE_I.rows if r.spec.selects]
    assert observed["nan_columns"] == []


@pytest.mark.parametrize(
    ("row", "value"),
    [("Track-rule", 40.0), ("VBLL", math.nan)],  # a share on a fixed expert; one share missing
)
def test_one_share_too_many_or_too_few_names_its_row(row, value):
    frame = _table_i_frame()
    frame.loc[frame["method"] == row, "explore_pct"] = value
    problems, observed = _table_i_findings(frame)
    assert problems == [f"selection shares missing or unexpected for ['{row}']"]
    assert row in observed["rows_with_shares"]  # a row with any share has shares


def test_table_iv_missing_column_reports_the_columns_it_has():
    problems, observed = inference_table_findings("method,ms_per_step\nVBLL,1.0\n", TABLE_IV_METHODS)
    assert problems == ["CSV lacks columns ['device']"]
    assert observed == {"columns": ["method", "ms_per_step"]}


@pytest.mark.parametrize(
    ("times", "bad"),
    [
        (["0.001", "0.5", "12"], []),  # any positive time passes, however small
        (["0", "0.5", "12"], ["Explore-rule"]),  # 0 ms is no measurement
        (["1.0", "fast", "inf"], ["MATT-Diff", "VBLL"]),  # no number, or not finite
    ],
)
def test_table_iv_times_must_be_finite_and_positive(times, bad):
    csv = pd.DataFrame({"method": list(TABLE_IV_METHODS), "ms_per_step": times, "device": DEVICE}).to_csv(
        index=False
    )
    problems, _ = inference_table_findings(csv, TABLE_IV_METHODS)
    assert problems == ([f"no finite positive time for {bad}"] if bad else [])


@pytest.mark.parametrize(
    ("devices", "problem", "device"),
    [
        (["CPU A", "CPU A", "CPU B"], "got ['CPU A', 'CPU B']", "['CPU A', 'CPU B']"),
        (["CPU A", "", "CPU A"], "got ['CPU A']", "CPU A"),  # one row without a device
    ],
)
def test_table_iv_needs_one_device_named_on_every_row(devices, problem, device):
    csv = pd.DataFrame({"method": list(TABLE_IV_METHODS), "ms_per_step": 1.0, "device": devices}).to_csv(
        index=False
    )
    problems, observed = inference_table_findings(csv, TABLE_IV_METHODS)
    assert problems == [f"expected one named device for every row, {problem}"]
    assert observed == {"rows": list(TABLE_IV_METHODS), "device": device}


def _chunk(kind: bytes, data: bytes) -> bytes:
    """One PNG chunk: length, type, data, CRC (https://www.w3.org/TR/png/#5Chunk-layout)."""
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _grey_png(width: int, height: int, idat: tuple[bytes, ...] = (b"IDAT",), ihdr_bytes: int = 13) -> bytes:
    """A hand-made 8-bit greyscale PNG; its image data is split over the chunk types in `idat`."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)[:ihdr_bytes]
    data = zlib.compress(b"".join(b"\x00" + bytes(width) for _ in range(min(height, 64))))
    cut = np.linspace(0, len(data), len(idat) + 1).astype(int)
    parts = [_chunk(k, data[a:b]) for k, a, b in zip(idat, cut[:-1], cut[1:], strict=True)]
    return PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + b"".join(parts) + _chunk(b"IEND", b"")


def test_the_hand_made_png_decodes():
    assert png_bytes_findings(_grey_png(3, 2)) == (
        [],
        {"bytes": len(_grey_png(3, 2)), "width": 3, "height": 2},
    )


def test_a_one_pixel_png_passes():
    problems, observed = png_bytes_findings(_png_bytes((1, 1)))
    assert problems == [] and (observed["width"], observed["height"]) == (1, 1)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (_grey_png(0, 3), "cannot identify image file"),  # Pillow refuses a side of 0 px
        (_grey_png(3, 0), "cannot identify image file"),
        (_grey_png(3, 2, ihdr_bytes=5), "Truncated IHDR chunk"),  # ValueError
        (_grey_png(16, 16, idat=(b"IDAT", b"\x16\x8b\xc5b")), "broken PNG file"),  # SyntaxError
        (_grey_png(200_000, 200_000), "could be decompression bomb DOS attack"),  # DecompressionBombError
    ],
)
def test_a_png_that_does_not_decode_is_reported_not_raised(data, reason):
    problems, observed = png_bytes_findings(data, "figure.png")
    assert len(problems) == 1 and problems[0].startswith("figure.png does not decode as a PNG: ")
    assert reason in problems[0]
    assert observed == {"bytes": len(data)}


def test_png_bytes_name_the_png_by_default():
    assert png_bytes_findings(b"") == (["the PNG is empty"], {"bytes": 0})
    assert png_bytes_findings(b"GIF89a") == (["the PNG is not a PNG (no PNG signature)"], {"bytes": 6})
    problems, _ = png_bytes_findings(PNG_SIGNATURE + b"truncated")
    assert problems[0].startswith("the PNG does not decode as a PNG: ")


def _png_bytes(size=(12, 7)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", size, "white").save(buf, format="PNG")
    return buf.getvalue()


def test_a_missing_png_file_reports_no_bytes(tmp_path):
    path = tmp_path / "figure.png"
    assert png_findings(path) == ([f"{path} does not exist"], {"path": str(path), "bytes": 0})
    path.write_bytes(_png_bytes())
    assert png_findings(path) == (
        [],
        {"path": str(path), "bytes": len(_png_bytes()), "width": 12, "height": 7},
    )


DIAG_METHODS = ["VBLL", "DDPM-MoE Selection"]


def test_diagnostics_without_a_column_report_the_columns_they_have():
    table = _diagnostics().drop(columns=["regret", "coverage_90"])
    assert diagnostics_findings(table, DIAG_METHODS) == (
        ["diagnostics lack columns ['regret', 'coverage_90']"],
        {"columns": list(table.columns)},
    )


def test_each_diagnostics_problem_is_said_in_full():
    t = _diagnostics()
    twice = pd.concat([t, t.iloc[[0, 5]]])
    assert diagnostics_findings(twice, DIAG_METHODS)[0] == [
        "scored more than once: [('DDPM-MoE Selection', 'heldout_demonstrations', '20'), "
        "('VBLL', 'heldout_demonstrations', '4')]"
    ]
    assert diagnostics_findings(t.drop(index=0), DIAG_METHODS)[0] == [
        "the methods are not scored on the same (source, window) pairs"
    ]
    assert diagnostics_findings(t.assign(regret=math.inf), DIAG_METHODS)[0] == [
        "a regret is NaN, infinite or negative"
    ]
    no_states = t.assign(states=t["states"].where(t["source"] != "evaluation", 0))
    assert diagnostics_findings(no_states, DIAG_METHODS)[0] == ["no states from ['evaluation']"]


def test_empty_diagnostics_name_the_missing_methods():
    assert diagnostics_findings(_diagnostics().iloc[:0], ["VBLL"]) == (
        ["methods [], expected ['VBLL']"],
        {"methods": [], "pairs": [], "states": {}},
    )


REGRET = "a regret is NaN, infinite or negative"


@pytest.mark.parametrize(
    ("column", "value", "problem"),
    [
        ("states", 1, None),  # one state is a state
        ("regret", 0.0, None),  # the selector chose the best expert every time
        ("regret", -1e-12, REGRET),
        ("distinct", 0.0, None),
        ("accuracy", 1.0, None),
        ("accuracy", -0.01, "accuracy outside [0, 1]"),
        ("distinct", 1.01, "distinct outside [0, 1]"),
        ("coverage_50", 0.0, None),
        ("coverage_90", 1.0, None),
        ("coverage_50", -0.5, "coverage_50 outside [0, 1]"),
        ("coverage_90", 1.5, "coverage_90 outside [0, 1]"),
        ("coverage_50", math.nan, None),  # a selector without std
    ],
)
def test_diagnostics_boundaries(column, value, problem):
    problems, _ = diagnostics_findings(_diagnostics().assign(**{column: value}), DIAG_METHODS)
    assert problems == ([] if problem is None else [problem])


@pytest.mark.parametrize("column", ["regret", "coverage_50", "accuracy"])
def test_diagnostics_read_a_column_of_python_objects_as_float64(column):
    """A column of Python floats and None (e.g. read back from Parquet as objects) is checked like float64:
    None is NaN, which only a coverage may be."""
    table = _diagnostics()
    table[column] = pd.Series([None, *table[column].iloc[1:]], dtype=object)
    problems, _ = diagnostics_findings(table, DIAG_METHODS)
    expected = {"regret": [REGRET], "coverage_50": [], "accuracy": ["accuracy outside [0, 1]"]}
    assert problems == expected[column]


def test_an_empty_loss_reports_no_steps():
    assert loss_findings([]) == (["no training loss recorded"], {"steps": 0})


def test_a_loss_whose_last_5_percent_equals_its_first_fails_and_one_just_below_passes():
    losses = [0.5] * 5 + [0.9] * 90 + [0.5] * 5  # 100 steps: the first and last 5 steps are each end
    assert loss_findings(losses) == (
        ["loss did not fall: last 5 % mean 0.5 >= first 5 % mean 0.5"],
        {"steps": 100, "loss_first_5pct": 0.5, "loss_last_5pct": 0.5},
    )
    losses[-1] = 0.5 - 1e-9
    problems, observed = loss_findings(losses)
    assert problems == [] and observed["loss_last_5pct"] == pytest.approx(0.5 - 2e-10)


def test_a_missing_loss_counts_as_non_finite():
    losses = [1.0, 0.9, None, math.inf, 0.1]
    problems, observed = loss_findings(losses)
    assert problems == ["2 non-finite losses, the first at step 2"]
    assert observed == {"steps": 5, "loss_first_5pct": 1.0, "loss_last_5pct": 0.1}


def test_episodes_without_a_column_report_the_columns_they_have():
    ep = _episodes().drop(columns=["steps", "rmse"])
    assert evaluation_findings(ep, 3, 120) == (
        ["episodes lack columns ['steps', 'rmse']"],
        {"columns": list(ep.columns)},
    )


def test_exactly_the_expected_episodes_pass_and_a_repeated_one_fails():
    assert evaluation_findings(_episodes(n=3), 3, 120)[0] == []
    ep = _episodes(n=3).assign(episode=[0, 1, 1])
    assert evaluation_findings(ep, 3, 120)[0] == ["episodes [0, 1, 1], expected 0..2"]
    assert evaluation_findings(_episodes(n=4), 3, 120)[0] == ["episodes [0, 1, 2, 3], expected 0..2"]


def test_one_nan_or_missing_metric_fails_and_is_averaged_as_nan():
    """One NaN (or None in a column of objects) in one episode is enough; its mean reads NaN."""
    ep = _episodes()
    ep["entropy"] = pd.Series([13.0, None, 13.5], dtype=object)
    ep.loc[0, "rmse"] = -math.inf
    problems, observed = evaluation_findings(ep, 3, 120)
    assert problems == ["NaN or infinite ['rmse', 'entropy']"]
    assert observed["rmse_mean"] == -math.inf and math.isnan(observed["entropy_mean"])
    assert observed == {**observed, "episodes": 3, "steps": [120], "nll_mean": pytest.approx(14.5)}


def test_rows_that_are_nan_in_the_same_places_are_identical():
    """Two methods of one episode each (std NaN) with the same means gave the same numbers."""
    frame = pd.DataFrame(
        {
            "method": ["A", "B", "C"],
            "rmse_mean": pd.Series([1.0, 1.0, 1.0], dtype=object),
            "rmse_std": [math.nan, math.nan, 0.0],
        }
    )
    assert identical_rows(frame, ["rmse_mean", "rmse_std"]) == [["A", "B"]]
