"""Episode executors: a Dask cluster of worker processes gives exactly the local loop's tables.

The engine is a resource, invisible to staleness, so it must not change results; these tests are what
allows that. One `LocalCluster` of 2 worker processes is shared by the module (start-up dominates).
"""

import hashlib
import sys

import cloudpickle
import numpy as np
import pandas as pd
import pytest

from components.evaluation.deciders import Models, make_decider
from components.evaluation.registry import MethodSpec, by_name, table_i
from components.evaluation.rollout import (
    STEP_TIMING_COLUMNS,
    TIMING_COLUMNS,
    Decision,
    EpisodeDecider,
    RolloutSetting,
    evaluate_method,
    paired_seeds,
)
from components.executors import DaskExecutor, EpisodeFailed, LocalExecutor
from components.models.policy import ExpertConditionedPolicy
from components.world.env import TrackingEnv
from components.world.floorplan import load_houseexpo
from params.evaluation import EvaluationParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.models import DiffusionParams, EncoderParams, ModelParams, PolicyParams
from params.world import WorldParams

WORLD = WorldParams()
HORIZONS = HorizonParams()
EXPERTS = ExpertParams()
SETTING = RolloutSetting(WORLD, HORIZONS, EXPERTS)
EVAL = EvaluationParams(episodes=3, steps=30, lockstep=2)  # two tasks: a batch of 2 and a batch of 1
SAMPLING = DiffusionParams()

# The test deciders below live in this module, which workers cannot import: ship them by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)


@pytest.fixture(scope="module")
def dask():
    with DaskExecutor(None, n_workers=2, threads_per_worker=1) as executor:
        yield executor


def _map_digest(obs) -> str:
    return hashlib.sha1(obs.map.tobytes()).hexdigest()


class FailsInOneEpisode(EpisodeDecider):
    """Drives straight, but raises at the first decision of the episode whose first map frame is `digest`."""

    def __init__(self, digest: str) -> None:
        self.digest = digest

    def decide(self, context):
        if _map_digest(context.obs) == self.digest:
            raise ValueError("boom in the chosen episode")
        return Decision(None, np.tile([5.0, 0.0], (HORIZONS.T_pred, 1)))


def _assert_same(a, b):
    assert a.method == b.method
    timing, step_timing = list(TIMING_COLUMNS), list(STEP_TIMING_COLUMNS)
    pd.testing.assert_frame_equal(a.episodes.drop(columns=timing), b.episodes.drop(columns=timing))
    pd.testing.assert_frame_equal(a.steps.drop(columns=step_timing), b.steps.drop(columns=step_timing))


@pytest.mark.slow
def test_random_rule_on_dask_workers_equals_the_local_loop(plan, dask):
    spec = by_name(table_i())["Random-rule"]
    decider = make_decider(spec, Models(), SAMPLING)
    local = evaluate_method(spec.name, decider, "rule", (plan,), SETTING, EVAL)
    remote = evaluate_method(spec.name, decider, "rule", (plan,), SETTING, EVAL, executor=dask)
    _assert_same(local, remote)
    assert list(remote.episodes["episode"]) == [0, 1, 2]
    assert remote.steps["k"].nunique() == 3


@pytest.mark.slow
def test_a_learned_decider_round_trips_through_the_cluster(plan, dask):
    p = ModelParams(
        encoder=EncoderParams(d_map=8, d_target=8, cnn_channels=(4,), heads=1, favor_features=4),
        policy=PolicyParams(d_e=2, unet_channels=(4,)),
        diffusion=DiffusionParams(I_diff=4, ddim_steps=2),
    )
    obs = TrackingEnv(plan, WORLD, HORIZONS, paired_seeds(EVAL)[0].env).observation()
    _, J, F = obs.targets.shape
    policy = ExpertConditionedPolicy(
        p, HORIZONS, WORLD.robot, S=obs.map.shape[-1], J=J, F=F, conditioned=True
    )
    spec = MethodSpec("DDPM-Random", "ddpm_random", "learned", "random")
    decider = make_decider(spec, Models(conditioned=policy), p.diffusion)
    local = evaluate_method(spec.name, decider, "learned", (plan,), SETTING, EVAL)
    remote = evaluate_method(spec.name, decider, "learned", (plan,), SETTING, EVAL, executor=dask)
    _assert_same(local, remote)
    assert remote.steps[["x", "y"]].diff().abs().sum().sum() > 0


@pytest.mark.slow
@pytest.mark.parametrize("where", ["local", "dask"])
def test_an_episode_that_raises_is_named_by_its_index(plan, dask, where):
    digests = [
        _map_digest(TrackingEnv(plan, WORLD, HORIZONS, s.env).observation()) for s in paired_seeds(EVAL)
    ]
    assert len(set(digests)) == EVAL.episodes
    executor = LocalExecutor() if where == "local" else dask
    with pytest.raises(
        EpisodeFailed, match=r"episode 1 failed .*ValueError: boom in the chosen episode"
    ) as info:
        evaluate_method(
            "fails",
            FailsInOneEpisode(digests[1]),
            "learned",
            (plan,),
            SETTING,
            EVAL,
            executor=executor,
        )
    assert isinstance(info.value.__cause__, ValueError)
