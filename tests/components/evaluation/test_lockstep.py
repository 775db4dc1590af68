"""Lockstep evaluation gives exactly the per-episode loop's episode and step tables.

The networks have the paper profile's sizes (seeded random weights: batch invariance is a property of the
kernels the sizes select, so small networks would not exercise it) and the episodes are short. Only the
timing columns may differ between the two modes.
"""

import numpy as np
import pandas as pd
import pytest
import torch

from components.evaluation.deciders import Models, make_decider
from components.evaluation.registry import by_name, table_i, table_ii
from components.evaluation.rollout import (
    STEP_TIMING_COLUMNS,
    TIMING_COLUMNS,
    Decider,
    Decision,
    RolloutSetting,
    evaluate_method,
    lockstep_batches,
)
from components.executors import EpisodeFailed
from components.models.policy import ExpertConditionedPolicy
from components.selectors.registry import fit_selector
from components.world.floorplan import load_houseexpo
from components.world.observation import TARGET_FEATURES
from params.evaluation import EvaluationParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.models import ModelParams
from params.selectors import SelectorParams
from params.world import WorldParams

WORLD = WorldParams()
HORIZONS = HorizonParams()
EXPERTS = ExpertParams()
SETTING = RolloutSetting(WORLD, HORIZONS, EXPERTS)
MODELS = ModelParams()  # the paper profile's network sizes
PER_EPISODE = EvaluationParams(episodes=3, steps=24, seed=11, lockstep=1)
LOCKSTEP = PER_EPISODE.model_copy(update={"lockstep": 3})
SPECS = by_name(s.bind(PER_EPISODE) for s in [*table_i(), *table_ii()])  # lambda: the default 1


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)


@pytest.fixture(scope="module")
def models():
    S, J = WORLD.observation.map_px, WORLD.targets.n_max
    args = (MODELS, HORIZONS, WORLD.robot, S, J, TARGET_FEATURES)
    conditioned = ExpertConditionedPolicy(*args, conditioned=True, generator=torch.Generator().manual_seed(2))
    mattdiff = ExpertConditionedPolicy(*args, conditioned=False, generator=torch.Generator().manual_seed(1))
    rng = np.random.default_rng(0)
    N, d = 240, MODELS.encoder.d
    phi = rng.standard_normal((N, d)).astype(np.float32)
    p = SelectorParams()
    p = p.model_copy(update={"vbll": p.vbll.model_copy(update={"epochs": 3})})
    vbll = fit_selector("vbll", phi, rng.normal(-12.0, 2.0, N), np.arange(N) % 3, p)
    return Models(conditioned=conditioned.eval(), mattdiff=mattdiff.eval(), selector=vbll)


def _evaluate(spec_name, models, p, plan):
    spec = SPECS[spec_name]
    decider = make_decider(spec, models, MODELS.diffusion)
    return evaluate_method(spec.name, decider, spec.execution, (plan,), SETTING, p)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["VBLL-TS", "MATT-Diff", "DDPM-Random", "VBLL-rule", "Random-rule"])
def test_lockstep_equals_the_per_episode_loop(name, models, plan):
    loop = _evaluate(name, models, PER_EPISODE, plan)
    lock = _evaluate(name, models, LOCKSTEP, plan)
    assert (loop.episodes["lockstep_batch"] == 1).all() and (lock.episodes["lockstep_batch"] == 3).all()
    pd.testing.assert_frame_equal(
        loop.episodes.drop(columns=list(TIMING_COLUMNS)), lock.episodes.drop(columns=list(TIMING_COLUMNS))
    )
    pd.testing.assert_frame_equal(
        loop.steps.drop(columns=list(STEP_TIMING_COLUMNS)), lock.steps.drop(columns=list(STEP_TIMING_COLUMNS))
    )
    # Not a vacuous equality: the episodes differ from one another, and the robot moves.
    xy = lock.steps.pivot(index="t", columns="episode", values="x").to_numpy()
    assert not np.allclose(xy[:, 0], xy[:, 1])
    assert lock.steps.groupby("episode")["x"].agg(np.ptp).min() > 0


@pytest.mark.slow
def test_a_different_stream_per_episode_is_what_keeps_them_apart(models, plan):
    """Thompson draws and denoising seeds come from each episode's own stream: two episodes of a batch
    choose differently, and a batch of one gives each episode exactly its lockstep decisions."""
    lock = _evaluate("VBLL-TS", models, LOCKSTEP, plan)
    k = lock.steps.pivot(index="t", columns="episode", values="k").to_numpy()
    assert (k[:, 0] != k[:, 1]).any()


def test_timing_columns_are_per_step_and_per_decision(models, plan):
    ev = _evaluate("DDPM-Random", models, EvaluationParams(episodes=2, steps=10, seed=3, lockstep=2), plan)
    ep, steps = ev.episodes, ev.steps
    assert (ep["decisions"] == 3).all()  # ceil(10 / T_act)
    assert len(steps) == 20 and (steps["infer_ms"] >= 0).all()
    for e, rows in steps.groupby("episode"):
        row = ep.set_index("episode").loc[e]
        np.testing.assert_allclose(row["step_ms_mean"], rows["infer_ms"].mean())
        np.testing.assert_allclose(row["step_ms_median"], rows["infer_ms"].median())
        np.testing.assert_allclose(row["step_ms_p95"], np.percentile(rows["infer_ms"], 95))
        # A decision's time falls on the step that makes it (steps 1, 5, 9), on top of that step's acting.
        decision_steps = rows["infer_ms"].to_numpy()[[0, 4, 8]]
        assert row["decision_ms_mean"] * 3 <= decision_steps.sum() <= rows["infer_ms"].sum()


def test_batches_keep_episode_order():
    assert [len(b) for b in lockstep_batches(list(range(7)), 3)] == [3, 3, 1]
    assert [x for b in lockstep_batches(list(range(7)), 3) for x in b] == list(range(7))
    with pytest.raises(ValueError, match="batch size"):
        lockstep_batches([1], 0)


class Boom(Decider):
    """A batched decider that fails on the batch's second decision."""

    def __init__(self) -> None:
        self.calls = 0

    def decide_batch(self, contexts):
        self.calls += 1
        if self.calls == 2:
            raise ValueError("boom")
        return [Decision(None, np.tile([5.0, 0.0], (HORIZONS.T_pred, 1))) for _ in contexts]


def test_a_failing_batched_decision_names_the_batch_episodes(plan):
    with pytest.raises(EpisodeFailed, match=r"episodes 0, 1 \(a lockstep decision\) failed locally") as info:
        evaluate_method(
            "boom",
            Boom(),
            "learned",
            (plan,),
            SETTING,
            EvaluationParams(episodes=2, steps=12),
        )
    assert isinstance(info.value.__cause__, ValueError)
