"""tools/row_behaviour.py: switches and expert shares by hand; rows without an expert, bad t_act refused."""

import numpy as np
import pandas as pd
import pytest

from components.artifacts import save_artifact
from components.evaluation.rollout import MethodEvaluation
from tools.row_behaviour import behaviour, main


def _steps(ks_per_episode):
    rows = [
        {"episode": e, "t": t + 1, "k": k} for e, ks in enumerate(ks_per_episode) for t, k in enumerate(ks)
    ]
    return pd.DataFrame(rows)


def test_switches_and_shares_by_hand(tmp_path, capsys):
    # T_act 2: episode 0 decides 0, 0, 2 (one switch of two); episode 1 decides 1, 1 (none)
    steps = _steps([[0, 0, 0, 0, 2, 2], [1, 1, 1, 1]])
    b = behaviour(steps, 2)
    assert b["episodes"] == 2 and b["switch"] == pytest.approx((0.5 + 0.0) / 2)
    assert b["share_explore"] == pytest.approx((4 / 6) / 2) and b["share_reacquire"] == pytest.approx(0.5)
    assert b["share_track"] == pytest.approx((2 / 6) / 2)
    assert behaviour(_steps([[2, 2, 2]]), 4)["switch"] == 0.0  # one decision: nothing to switch from
    ev = MethodEvaluation("Oracle-rule (ours)", pd.DataFrame({"seed": ["s0"], "nll": [1.0]}), steps)
    save_artifact(ev, tmp_path / "ev")
    assert main(["--t-act", "2", str(tmp_path / "ev")]) == 0
    assert "| Oracle-rule (ours) |" in capsys.readouterr().out


def test_rows_without_an_expert_and_bad_t_act_are_refused(tmp_path, capsys):
    learned = _steps([[0, 1]]).assign(k=[np.nan, np.nan])
    with pytest.raises(ValueError, match="no expert k"):
        behaviour(learned, 2)
    with pytest.raises(ValueError, match="--t-act must be a positive int, got 0"):
        behaviour(_steps([[0]]), 0)
    assert main(["--t-act", "2", str(tmp_path / "missing")]) == 2
    assert "missing" in capsys.readouterr().err
