"""tools/compare_evaluations.py: two stored evaluations paired on their shared seeds, the interval the claims
use, and clear errors."""

import numpy as np
import pandas as pd
import pytest

from components.artifacts import save_artifact
from components.evaluation.rollout import MethodEvaluation
from components.reports.stats import paired_bootstrap_ci
from tools.compare_evaluations import compare, main


def _save(folder, seeds, nll):
    episodes = pd.DataFrame({"seed": seeds, "nll": nll, "rmse": 1.0, "entropy": 0.0})
    save_artifact(MethodEvaluation("Oracle-rule (ours)", episodes, pd.DataFrame({"step": [0]})), folder)


def test_two_stores_are_paired_on_the_seeds_both_ran(tmp_path, capsys):
    rng = np.random.default_rng(3)
    a_nll, b_nll = 12 + rng.normal(0, 1, 12), 11 + rng.normal(0, 1, 10)
    _save(tmp_path / "a" / "eval_oracle_rule", [f"s{i}" for i in range(12)], a_nll)
    _save(tmp_path / "b" / "eval_oracle_rule", [f"s{i}" for i in range(10)], b_nll)
    r = compare(tmp_path / "a" / "eval_oracle_rule", tmp_path / "b" / "eval_oracle_rule")
    expected = paired_bootstrap_ci(a_nll[:10], b_nll, 2000, np.random.default_rng(0))
    assert r["paired_episodes"] == 10 and r["mean_a"] == pytest.approx(a_nll[:10].mean())
    assert (r["diff"], r["ci_lo"], r["ci_hi"]) == pytest.approx(expected)
    assert main([str(tmp_path / "a" / "eval_oracle_rule"), str(tmp_path / "b" / "eval_oracle_rule")]) == 0
    out = capsys.readouterr().out
    assert "paired_episodes: 10 episodes" in out and f"a_minus_b: {expected[0]:+.3f} nats [" in out


def test_a_missing_folder_or_no_shared_seed_is_a_clear_error(tmp_path, capsys):
    _save(tmp_path / "a", ["s0", "s1"], [1.0, 2.0])
    _save(tmp_path / "b", ["t0", "t1"], [1.0, 2.0])
    assert main([str(tmp_path / "a"), str(tmp_path / "nope")]) == 2
    assert f"{tmp_path / 'nope'}: no materialized evaluation" in capsys.readouterr().err
    with pytest.raises(ValueError, match="share no"):
        compare(tmp_path / "a", tmp_path / "b")
