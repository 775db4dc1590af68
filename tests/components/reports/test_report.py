"""Tests for components/reports/report.py (evaluations -> rendered tables and Fig. 1) and machine.py.

Hand-made evaluations with known numbers check that each table shows the layout's rows in order, that the
side tables come in the documented order, that Table IV takes the median of the episode medians, and that
Fig. 1 draws the requested episode; missing inputs fail naming what is missing.
"""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest
import torch

from components.evaluation import registry
from components.evaluation.diagnostics import SelectorScores
from components.evaluation.rollout import MethodEvaluation
from components.experts.experts import EXPERT_NAMES
from components.models.train import cpu_has_bf16
from components.reports import machine, report
from components.reports.artifact import SelectorDiagnostics
from components.reports.figures import calibration_figure
from components.world.grid import FloorPlan
from components.world.plan_set import FloorPlanSet

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _evaluation(
    name: str, nll: float, step_ms: tuple[float, ...] = (2.0, 4.0, 9.0), T: int = 5
) -> MethodEvaluation:
    E = len(step_ms)
    episodes = pd.DataFrame(
        {
            "episode": range(E),
            "seed": [f"s{i}" for i in range(E)],
            "plan": "room",
            "rmse": [10.0 + i for i in range(E)],
            "nll": [nll + 0.1 * i for i in range(E)],
            "entropy": [3.0] * E,
            "step_ms_median": list(step_ms),
            "lockstep_batch": 1,
            "decisions": [T // 2] * E,
            **{f"selected_{n}": [v] * E for n, v in zip(EXPERT_NAMES, (0.5, 0.25, 0.25), strict=True)},
        }
    )
    rows = []
    for e in range(E):
        for t in range(T):
            rows.append(
                {
                    "episode": e,
                    "t": t + 1,
                    "x": 5.0 + t + nll,
                    "y": 5.0 + e,
                    "theta": 0.0,
                    "infer_ms": step_ms[e],
                    "target0_x": 12.0,
                    "target0_y": 3.0 + t,
                    "target0_exists": True,
                    "target1_x": np.nan,
                    "target1_y": np.nan,
                    "target1_exists": False,
                }
            )
    return MethodEvaluation(name, episodes, pd.DataFrame(rows))


def test_settings_line_prints_lambda_only_when_given():
    assert report.settings_line(2, 120) == "2 paired episodes of 120 steps per method."
    assert report.settings_line(5, 1000, 1.0) == (
        "5 paired episodes of 1000 steps per method; lambda = 1 for every LCB/UCB method of Tables I-II."
    )


def test_settings_line_names_each_kind_of_method_when_their_counts_differ():
    same = {"per learned method": 20, "per rule-based method": 20}
    assert report.settings_line(same, 1000) == "20 paired episodes of 1000 steps per method."
    mixed = {"per learned method": 20, "per rule-based method": 50, "for Oracle-rule (ours)": 20}
    assert report.settings_line(mixed, 1000, 1.0) == (
        "Paired episodes of 1000 steps: 20 per learned method, 50 per rule-based method, 20 for "
        "Oracle-rule (ours) (comparisons pair the episodes two methods share); lambda = 1 for every "
        "LCB/UCB method of Tables I-II."
    )


def test_paper_csv_resolves_or_names_the_field(tmp_path):
    assert report.paper_csv(None, "evaluation.paper_tables_csv") is None
    path = tmp_path / "paper.csv"
    path.write_text("x\n")
    assert report.paper_csv(path, "evaluation.paper_tables_csv") == path
    with pytest.raises(FileNotFoundError, match="evaluation.paper_times_csv = .*missing.csv"):
        report.paper_csv(tmp_path / "missing.csv", "evaluation.paper_times_csv")


def test_paper_table_rows_follow_the_layout_and_side_tables_keep_their_order(tmp_path):
    layout = registry.table_ii()
    evals = [_evaluation(s.name, 14.0 + i) for i, s in enumerate(layout)]
    results = report.episodes_by_method(evals)
    paper = tmp_path / "paper.csv"
    paper.write_text(
        "table,block,method,rmse_mean,rmse_std,nll_mean,nll_std,entropy\nII,s,VBLL-TS,1,1,2,1,3\n"
    )
    rendered = report.render_paper_table(layout, results, paper, "SETTINGS", {"extra": "EXTRA"})
    frame = pd.read_csv(io.StringIO(rendered.csv))
    assert list(frame["method"]) == ["VBLL-Greedy", "VBLL-UCB", "VBLL-TS", "VBLL-LCB"]
    assert frame["nll_mean"].tolist() == pytest.approx([14.1, 15.1, 16.1, 17.1])
    assert list(rendered.extras) == ["ours vs paper", "settings", "extra"]
    assert rendered.extras["settings"] == "SETTINGS"
    sections = report.ui_sections(rendered, "Table II: selection strategy", "Table II")
    assert list(sections) == [
        "Table II: selection strategy",
        "Table II: ours vs paper",
        "Table II: settings",
        "Table II: extra",
    ]
    assert sections["Table II: selection strategy"] == rendered.markdown
    assert sections["Table II: settings"] == "SETTINGS"
    without = report.render_paper_table(layout, results, None, "SETTINGS")
    assert list(without.extras) == ["settings"]


def test_inference_table_pools_every_control_step_in_layout_order():
    layout = registry.table_iv()
    evals = [
        _evaluation("VBLL", 1.0, (3.0, 5.0, 100.0)),
        _evaluation("Explore-rule", 1.0, (20.0, 10.0, 30.0)),
        _evaluation("MATT-Diff", 1.0, (1.0, 2.0, 3.0)),
    ]
    rendered = report.render_inference_table(layout, evals, "test CPU", None)
    frame = pd.read_csv(io.StringIO(rendered.csv))
    assert list(frame["method"]) == ["Explore-rule", "MATT-Diff", "VBLL"]
    # Every step of every episode pooled: the mean (the paper's figure), the median and the 95th pct.
    assert frame["ms_per_step"].tolist() == pytest.approx([20.0, 2.0, 36.0])
    assert frame["ms_per_step_median"].tolist() == pytest.approx([20.0, 2.0, 5.0])
    assert frame["ms_per_step_p95"].tolist() == pytest.approx([30.0, 3.0, 100.0])
    assert (frame["device"] == "test CPU").all()
    assert "Median 0.00" not in rendered.markdown  # no median prints 0.00 here
    with pytest.raises(ValueError, match="MATT-Diff"):
        report.render_inference_table(layout, evals[:2], "test CPU", None)


def test_inference_table_explains_a_zero_median_with_the_decision_share():
    """Each episode decides on 2 of its 5 steps (`decisions`): the legend says 40.0 % for the row whose
    median step prints 0.00 ms, and nothing of that reaches the CSV."""
    layout = registry.table_iv()
    evals = [
        _evaluation("Explore-rule", 1.0, (20.0, 10.0, 30.0)),
        _evaluation("MATT-Diff", 1.0, (0.001, 0.002, 0.003)),
        _evaluation("VBLL", 1.0, (3.0, 5.0, 100.0)),
    ]
    rendered = report.render_inference_table(layout, evals, "test CPU", None)
    assert (
        "Median 0.00 ms (MATT-Diff): a decision comes on only part of the control steps (MATT-Diff 40.0 %"
        in (rendered.markdown)
    )
    assert "Median" not in rendered.csv.split("\n", 1)[1]
    evals[1] = MethodEvaluation("MATT-Diff", evals[1].episodes.drop(columns="decisions"), evals[1].steps)
    with pytest.raises(ValueError, match="'MATT-Diff' lacks the episodes column 'decisions'"):
        report.render_inference_table(layout, evals, "test CPU", None)


def test_selection_markdown_gives_each_experts_share_in_percent():
    md = report.selection_markdown(_evaluation("VBLL", 1.0).episodes)
    assert md.splitlines()[2:] == ["| explore | 50.0 |", "| reacquire | 25.0 |", "| track | 25.0 |"]
    never = _evaluation("MATT-Diff", 1.0).episodes.assign(
        **{f"selected_{name}": float("nan") for name in EXPERT_NAMES}
    )
    assert report.selection_markdown(never).splitlines()[2] == "| explore | - |"
    with pytest.raises(ValueError, match="selection columns"):
        report.selection_markdown(never.drop(columns="selected_track"))


def test_figure_1_draws_the_requested_episode():
    free = np.ones((20, 30), bool)
    plans = FloorPlanSet((FloorPlan("room", free, 100.0, "procedural"),))
    evals = [_evaluation(name, i) for i, name in enumerate(("MATT-Diff", "VBLL-rule", "VBLL"))]
    fig = report.figure_1(plans, evals, 1)
    assert fig.png[:8] == PNG_MAGIC
    assert fig.caption.startswith("Trajectories of MATT-Diff, VBLL-rule, VBLL on paired episode 1 (room)")
    with pytest.raises(ValueError, match="episode 7"):
        report.figure_1(plans, evals, 7)
    with pytest.raises(ValueError, match="at least one"):
        report.figure_1(plans, [], 0)


def test_machine_name_names_the_cpu_and_torch():
    cpu = machine.cpu_model()
    assert isinstance(cpu, str) and cpu.strip()
    name = machine.machine_name()
    assert f"torch {torch.__version__}" in name
    if not torch.cuda.is_available():
        assert name.startswith(cpu) and f"{torch.get_num_threads()} torch threads" in name


def test_cpu_features_name_each_flag_present_or_absent():
    """Two machines with one model name differ in their flags; the line names what each has."""
    avx2_only = "model name\t: AMD EPYC\nflags\t\t: fpu fma avx f16c avx2\n"
    avx512 = "flags\t\t: avx2 avx512f avx512bw avx512_bf16\n"
    amx = "flags\t\t: avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n"
    assert machine.cpu_features(avx2_only) == "AVX2, no AVX-512, no AVX512-BF16, no AMX-BF16"
    assert machine.cpu_features(avx512) == "AVX2, AVX-512, AVX512-BF16, no AMX-BF16"
    assert machine.cpu_features(amx) == "AVX2, AVX-512, AVX512-BF16, AMX-BF16"
    assert machine.cpu_features("") == "no AVX2, no AVX-512, no AVX512-BF16, no AMX-BF16"
    here = machine.cpu_features()
    assert ("no AVX512-BF16" in here and "no AMX-BF16" in here) is not cpu_has_bf16()


def test_selector_report_stores_the_scores_with_their_calibration_figure(tmp_path):
    table = pd.DataFrame(
        {
            "method": ["VBLL"],
            "rule": ["lcb"],
            "source": ["evaluation"],
            "window": [4],
            "states": [12],
            "distinct": [0.75],
            "regret": [0.125],
            "accuracy": [0.5],
            "rank_corr": [0.25],
            "rank_corr_pooled": [0.3],
            "coverage_50": [0.5],
            "coverage_90": [float("nan")],
        }
    )
    cal = pd.DataFrame(
        {"method": "VBLL", "source": "evaluation", "window": 4, "level": [0.5, 0.9], "coverage": [0.4, 0.8]}
    )
    art = report.selector_report(SelectorScores(table, cal))
    assert art.table is table and art.calibration is cal and art.png == calibration_figure(cal)
    md = art.to_markdown()
    assert md.splitlines()[0].startswith("| Method | Rule | Window (steps) | Unique best | Regret (nats) ↓ |")
    assert "| *Random-rule evaluation states (12)* |" in md
    assert "| VBLL | lcb | 4 | 0.750 | 0.125 | 0.500 | 0.250 | 0.300 | 0.500 | - |" in md  # NaN: '-'
    assert "nan" not in md and "_" not in md.split("\n\n")[0]  # no raw pandas dump, no snake_case
    assert md.rstrip().endswith(SelectorDiagnostics.LEGEND)
    art.save(tmp_path)
    back = SelectorDiagnostics.load(tmp_path)
    pd.testing.assert_frame_equal(back.table, table)
    pd.testing.assert_frame_equal(back.calibration, cal)
    assert back.png == art.png
