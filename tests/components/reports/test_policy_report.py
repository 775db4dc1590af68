"""The policy diagnostics table (components/reports/policy_report.py).

Cases: the imitation gap is the paired NLL difference on the seeds both rows ran (extra rule episodes are
left out), with the paired bootstrap interval; the behaviour columns are the paired episodes' means; the
rendered table bolds the diagonal, names the separation and its interval, says whether the learned rows
keep the rule rows' order, and its CSV holds the matrix.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from components.evaluation.policy_fidelity import ActionErrors, separation
from components.evaluation.rollout import MethodEvaluation
from components.reports.policy_report import imitation_gaps, render_policy_diagnostics
from components.reports.stats import paired_bootstrap_ci


def _evaluation(name: str, nll: list[float], speed: float) -> MethodEvaluation:
    T, steps, rows = 20, [], []
    for e, value in enumerate(nll):
        x = speed * np.arange(1, T + 1)
        frame = pd.DataFrame({"episode": e, "t": np.arange(1, T + 1), "x": x, "y": 0.0, "theta": 0.0, "k": 0})
        frame["target0_x"], frame["target0_y"], frame["target0_exists"] = 0.0, 0.0, True
        frame["target0_detected"] = np.arange(T) == 3
        steps.append(frame)
        rows.append({"episode": e, "seed": f"1000:{e}", "nll": value})
    return MethodEvaluation(name, pd.DataFrame(rows), pd.concat(steps, ignore_index=True))


def _pairs():
    return {
        "explore": (
            _evaluation("DDPM-Explore", [14.0, 14.4, 14.2], 1.0),
            _evaluation("Explore-rule", [13.0, 13.1, 13.5, 20.0], 2.0),
        ),
        "track": (
            _evaluation("DDPM-Track", [14.5, 14.1, 14.3], 1.0),
            _evaluation("Track-rule", [12.0, 12.2, 12.4], 3.0),
        ),
    }


def test_the_gap_is_the_paired_difference_on_shared_seeds():
    gaps = imitation_gaps(_pairs(), 4, 400, 0).set_index("expert")
    g, lo, hi = paired_bootstrap_ci(
        np.array([14.0, 14.4, 14.2]), np.array([13.0, 13.1, 13.5]), 400, np.random.default_rng(0)
    )
    assert gaps.loc["explore", "n_paired"] == 3  # the rule row's fourth episode has no learned twin
    assert gaps.loc["explore", "gap"] == pytest.approx(g) and gaps.loc["explore", "gap_lo"] == pytest.approx(
        lo
    )
    assert gaps.loc["explore", "gap_hi"] == pytest.approx(hi)
    assert gaps.loc["explore", "nll_rule"] == pytest.approx(13.2)
    # paths: 19 steps of 1 px (the first step has no predecessor) against 19 of 2 px
    assert gaps.loc["explore", "path_px_learned"] == pytest.approx(19.0)
    assert gaps.loc["explore", "path_px_rule"] == pytest.approx(38.0)
    assert gaps.loc["track", "gap"] == pytest.approx(np.mean([2.5, 1.9, 1.9]))


def test_the_rendered_table_names_its_parts():
    rng = np.random.default_rng(0)
    expert = np.repeat(np.arange(3), 8)
    errors = rng.uniform(0.5, 0.6, size=(24, 3))
    errors[np.arange(24), expert] = 0.1
    conditioned = ActionErrors(errors, expert, np.repeat(np.arange(6), 4), True)
    plain = ActionErrors(errors[:, :1], expert, conditioned.episode, False)
    scores = separation(conditioned, 3, 200, 0)
    gaps = {"training map": imitation_gaps(_pairs(), 4, 200, 0)}
    table = render_policy_diagnostics(
        conditioned, plain, scores, gaps, ("explore", "reacquire", "track"), "Settings: test."
    )
    assert "**0.1000**" in table.markdown and "Separation" in table.markdown
    assert f"{scores['separation']:+.4f}" in table.markdown and "Settings: test." in table.markdown
    (gap_section,) = table.extras.values()
    assert "DDPM-Explore vs Explore-rule" in gap_section and "(not the same)" in gap_section
    csv = pd.read_csv(__import__("io").StringIO(table.csv))
    assert list(csv["states of"]) == ["explore", "reacquire", "track"]
    assert csv["row separation"].gt(0.3).all() and "MATT-Diff (no condition)" in csv.columns


def test_the_learning_curve_is_drawn_from_two_or_more_checkpoints():
    from components.reports.figures import learning_curve_figure
    from components.reports.policy_report import curve_row

    rng = np.random.default_rng(1)
    expert = np.repeat(np.arange(3), 8)
    episode = np.repeat(np.arange(6), 4)
    rows = []
    for step, gap in ((100, 0.0), (200, 0.2), (300, 0.4)):
        errors = rng.uniform(0.5, 0.6, size=(24, 3))
        errors[np.arange(24), expert] -= gap
        e = ActionErrors(errors, expert, episode, True)
        rows.append(curve_row(step, e, separation(e, 3, 100, 0), 3))
    curve = pd.DataFrame(rows)
    assert curve["separation"].is_monotonic_increasing and curve["diag_error"].is_monotonic_decreasing
    assert learning_curve_figure(curve).startswith(b"\x89PNG")
    conditioned = ActionErrors(errors, expert, episode, True)
    args = (conditioned, None, separation(conditioned, 3, 100, 0), {}, ("a", "b", "c"), "Settings.")
    table = render_policy_diagnostics(*args, curve)
    assert "data:image/png;base64," in table.extras["learning curve"]
    assert "| 200 |" in table.extras["learning curve"]
    assert "learning curve" not in render_policy_diagnostics(*args, curve.head(1)).extras
    with pytest.raises(ValueError, match="lacks"):
        learning_curve_figure(curve.drop(columns="hit_share"))


def test_the_counterfactual_section_shows_the_matrix_and_its_scores():
    from components.evaluation.policy_fidelity import counterfactual_matrix, counterfactual_separation

    rng = np.random.default_rng(2)
    errors = rng.uniform(0.5, 0.6, size=(12, 3, 3))  # (state, condition j, reference i)
    errors[:, [0, 1, 2], [0, 1, 2]] = 0.05  # told i comes closest to i's own actions
    episode = np.repeat(np.arange(4), 3)
    M, c = counterfactual_matrix(errors), counterfactual_separation(errors, episode, 100, 0)
    assert np.allclose(np.diag(M), 0.05) and M[0, 1] == pytest.approx(errors[:, 1, 0].mean())
    conditioned = ActionErrors(
        rng.uniform(size=(24, 3)), np.repeat(np.arange(3), 8), np.repeat(np.arange(6), 4), True
    )
    args = (conditioned, None, separation(conditioned, 3, 100, 0), {}, ("a", "b", "c"), "Settings.")
    assert "counterfactual fidelity" not in render_policy_diagnostics(*args).extras
    exact = dict(c, separation=0.5, separation_lo=0.4, separation_hi=0.6)
    section = render_policy_diagnostics(*args, counterfactual=(M, c, exact)).extras["counterfactual fidelity"]
    assert "would score +0.5000 [+0.4000, +0.6000]" in section
    assert "| a | **0.0500** |" in section and f"{c['separation']:+.4f}" in section
    assert c["hit_share"] == 1.0 and "12 states of 4 episodes" in section
