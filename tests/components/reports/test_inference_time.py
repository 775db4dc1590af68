"""Tests for components/reports/inference_time.py (Table IV `tab:inference_time`).

The per-step statistics pool every step with its replanning bursts; the table keeps the given order, joins
the paper's means, names the device in all three renderings, and refuses empty, negative, non-finite or
incomplete times and a blank device.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.reports import inference_time


def _stats(mean, median, p95):
    return {"mean": mean, "median": median, "p95": p95}


def test_inference_table(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("method,ms_per_step\nExplore-rule,184.12\nMATT-Diff,15.21\n")
    times = {"Explore-rule": _stats(150.0, 0.2, 310.0), "VBLL": _stats(12.5, 0.01, 50.0)}
    t = inference_time.inference_table(times, "NVIDIA H100, torch 2.4", path, note="batched")
    assert list(t.frame["method"]) == ["Explore-rule", "VBLL"]
    assert t.frame.loc[0, "paper_ms_per_step"] == pytest.approx(184.12)
    assert math.isnan(t.frame.loc[1, "paper_ms_per_step"])
    md = t.to_markdown()
    assert "NVIDIA H100" in md and "batched" in md and "| VBLL | 12.50 | 0.01 | 50.00 |" in md
    assert "Median (ms) (ours)" in md and "95th pct." in md
    tex = t.to_latex()
    assert "\\toprule" in tex and "VBLL & 12.50 & 0.01 & 50.00 \\\\" in tex and "NVIDIA H100" in tex
    assert t.to_csv().splitlines()[0].endswith("device,note")


@pytest.mark.parametrize(
    "times, device",
    [
        ({}, "cpu"),
        ({"A": _stats(-1.0, 0.0, 1.0)}, "cpu"),
        ({"A": _stats(float("nan"), 0.0, 1.0)}, "cpu"),
        ({"A": _stats(0.0, 0.0, 0.0)}, "cpu"),
        ({"A": {"mean": 1.0}}, "cpu"),
        ({"A": _stats(1.0, 0.5, 2.0)}, "  "),
    ],
)
def test_inference_table_bad_input_raises(times, device):
    with pytest.raises(ValueError):
        inference_time.inference_table(times, device)


def test_step_time_stats_pool_every_step_with_its_bursts():
    """A learned method's steps: a 40 ms decision every 4th step, 0.01 ms otherwise. The mean is the
    paper's per-step figure (a quarter of the burst), the median a typical step, the 95th pct. the burst."""
    step_ms = np.tile([40.0, 0.01, 0.01, 0.01], 250)
    got = inference_time.step_time_stats(step_ms)
    assert got["mean"] == pytest.approx((40.0 + 0.03) / 4)
    assert got["median"] == pytest.approx(0.01)
    assert got["p95"] == pytest.approx(40.0)
    assert got == inference_time.step_time_stats(np.random.default_rng(0).permutation(step_ms))
    with pytest.raises(ValueError, match="finite"):
        inference_time.step_time_stats(np.array([1.0, -2.0]))
    with pytest.raises(ValueError, match="non-empty"):
        inference_time.step_time_stats(np.array([]))


def test_a_median_that_prints_zero_is_explained_under_the_markdown_only():
    """MATT-Diff and VBLL decide every T_act-th step and replay their action chunk in between: their median
    step is ~0 ms. The legend names them and their decision share; CSV and LaTeX stay the numbers."""
    medians = {"Explore-rule": 0.69, "MATT-Diff": 0.001787, "VBLL": 0.004}
    legend = inference_time.decision_legend(medians, {"Explore-rule": 0.25, "MATT-Diff": 0.25, "VBLL": 0.125})
    assert legend.startswith("Median 0.00 ms (MATT-Diff and VBLL): a decision comes on only part of the")
    assert "(MATT-Diff 25.0 %, VBLL 12.5 %: one per T_act steps)" in legend
    assert "Explore-rule" not in legend
    assert inference_time.decision_legend({"Explore-rule": 0.69}, {"Explore-rule": 0.25}) == ""
    times = {m: _stats(10.0, v, 40.0) for m, v in medians.items()}
    t = inference_time.inference_table(times, "test CPU", legend=legend)
    assert t.to_markdown().rstrip().endswith(legend)
    assert legend not in t.to_csv() and "Median 0.00" not in t.to_latex()
    assert t.to_csv() == inference_time.inference_table(times, "test CPU").to_csv()
