"""components/reports/online_report.py: the learning curve pairs every round with round 0 and counts the
decisions each round's heads learned from (rounds 1..r)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from components.evaluation.online import OnlineRun
from components.evaluation.rollout import MethodEvaluation
from components.reports.online_report import online_curve, render_online_curve
from components.selectors.base import Standardizer
from components.selectors.vbll import VBLLHeads


def _heads():
    std = Standardizer(np.zeros(2, np.float32), np.ones(2, np.float32), np.zeros(3), np.ones(3))
    return VBLLHeads(
        np.zeros((3, 2), np.float32), np.stack([np.eye(2, dtype=np.float32)] * 3), np.ones(3, np.float32), std
    )


def _evaluation(nll):
    episodes = pd.DataFrame({"seed": [f"s{i}" for i in range(len(nll))], "nll": nll})
    for name in ("explore", "reacquire", "track"):
        episodes[f"selected_{name}"] = 1 / 3
    return MethodEvaluation("x", episodes, pd.DataFrame())


def test_curve_pairs_rounds_with_round_0_and_counts_what_each_learned_from():
    obs = pd.DataFrame({"round": [1, 1, 1, 2, 2], "episode": 0, "decision": range(5), "k": 0, "reward": -1.0})
    deployments = pd.DataFrame({"round": [1, 1, 2], "episode": [0, 1, 0], "nll": [15.0, 16.0, 14.0]})
    run = OnlineRun((_heads(),) * 3, obs, np.zeros((5, 2), np.float32), deployments)
    curve = online_curve(
        run, [_evaluation([14.0, 15.0]), _evaluation([13.0, 14.0]), _evaluation([14.0, 15.0])], 200, 0
    )
    assert list(curve["learned_from"]) == [0, 3, 5]
    assert list(curve["diff"]) == [0.0, -1.0, 0.0] and list(curve["nll"]) == [14.5, 13.5, 14.5]
    assert np.isnan(curve["deployment_nll"][0]) and list(curve["deployment_nll"][1:]) == [15.5, 14.0]
    assert "| 1 | 3 | 15.500 | 13.500 | -1.000" in render_online_curve(curve, "Settings: x").markdown
