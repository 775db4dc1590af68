"""Demonstration collection does not depend on scheduling (issue 13): the local loop or 2 Dask workers,
or the episodes recorded in reverse order with the same specs in a process that already recorded them,
give the same dataset, on the paper's map with episodes long enough that RRT* runs."""

import numpy as np
import pandas as pd
import pytest

import components.experts.planner as planner
from components.data.collect import collect_demonstrations, episode_specs, record_episode
from components.data.dataset import ARRAYS
from components.executors import DaskExecutor
from components.world.floorplan import load_floorplans
from params import load_profile, profile_path

STEPS = 600


@pytest.fixture(scope="module")
def setting(shared_data):
    prof = load_profile(profile_path("paper"))
    data = prof.data.model_copy(update={"episodes_per_expert": 1, "steps_per_episode": STEPS})
    return prof, tuple(load_floorplans(prof.floorplans)), data


@pytest.fixture(scope="module")
def in_order(setting):
    prof, plans, data = setting
    return collect_demonstrations(plans, prof.world, prof.horizons, prof.experts, data)


@pytest.mark.slow
def test_two_dask_workers_give_the_local_dataset(setting, in_order):
    prof, plans, data = setting
    with DaskExecutor(None, n_workers=2, threads_per_worker=1) as executor:
        parallel = collect_demonstrations(
            plans, prof.world, prof.horizons, prof.experts, data, executor=executor
        )
    pd.testing.assert_frame_equal(parallel.steps, in_order.steps)
    for name in ARRAYS:
        np.testing.assert_array_equal(parallel.arrays[name], in_order.arrays[name])


@pytest.mark.slow
def test_reversed_order_with_reused_specs_gives_the_same_episodes(setting, in_order, monkeypatch):
    prof, plans, data = setting
    specs = episode_specs(plans, data)
    for spec in specs:  # record once, so the specs and the per-plan caches have been used before
        record_episode(spec, prof.world, prof.horizons, prof.experts, 50)
    calls = []
    rrt_star = planner._rrt_star
    monkeypatch.setattr(planner, "_rrt_star", lambda *a: calls.append(1) or rrt_star(*a))
    for spec in reversed(specs):
        table, arrays = record_episode(
            spec,
            prof.world,
            prof.horizons,
            prof.experts,
            STEPS,
            data.counterfactual_every,
            data.counterfactual_horizon,
        )
        mine = in_order.steps["episode"] == spec.episode
        pd.testing.assert_frame_equal(table, in_order.steps[mine].reset_index(drop=True))
        for name in ARRAYS:
            np.testing.assert_array_equal(arrays[name], in_order.arrays[name][mine.to_numpy()])
    assert calls, "no expert ran RRT*: OMPL would go untested"
