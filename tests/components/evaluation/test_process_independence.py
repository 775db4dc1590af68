"""An episode's result does not depend on what ran before it in the process (issue 13).

Each rule-based episode runs on the paper's map (`params/paper.yaml`, MATT-Diff's 1909 x 955 PNG), long
enough that every expert calls RRT*, (a) alone in a fresh interpreter and (b) after other episodes and
other methods in one interpreter; poses, metrics and the number of RRT* runs must be identical. Then the
Dask engine's tables must equal the local loop's for every rule method on that map. The cause this guards
against: a stateful `SeedSequence.spawn` on the shared episode seeds, and OMPL objects cached per plan
whose samplers keep random state across runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pandas as pd
import pytest

from components.evaluation.deciders import Models, make_decider
from components.evaluation.registry import by_name, table_i
from components.evaluation.rollout import STEP_TIMING_COLUMNS, TIMING_COLUMNS, RolloutSetting, evaluate_method
from components.executors import DaskExecutor
from components.world.floorplan import load_floorplans
from params import load_profile, profile_path

EPISODE = 1
"""Paired episode of the paper profile in which all three experts run RRT* within STEPS steps."""
STEPS = 600
RULE_ROWS = ("Explore-rule", "Reacq-rule", "Track-rule")

# Runs (method, episode) pairs in order in one interpreter and prints, per run, a digest of the step table,
# the episode metrics and how many times RRT* ran.
_RUNNER = textwrap.dedent(
    """
    import hashlib, json, sys
    import components.experts.planner as planner
    from components.evaluation.deciders import Models, make_decider
    from components.evaluation.registry import by_name, table_i
    from components.evaluation.rollout import STEP_TIMING_COLUMNS, episode_plan, paired_seeds, run_episode
    from components.world.floorplan import load_floorplans
    from params import load_profile, profile_path

    calls = [0]
    rrt_star = planner._rrt_star

    def counted(*args):
        calls[0] += 1
        return rrt_star(*args)

    planner._rrt_star = counted
    prof = load_profile(profile_path("paper"))
    plans = tuple(load_floorplans(prof.floorplans))
    specs = by_name(table_i())
    # One set of episode seeds for every run, as a process evaluating several methods holds it.
    episode_seeds = paired_seeds(prof.evaluation)
    out = []
    for name, episode, steps in json.loads(sys.argv[1]):
        calls[0] = 0
        decider = make_decider(specs[name], Models(), prof.models.diffusion)
        seeds = episode_seeds[episode]
        plan = episode_plan(plans, episode)
        summary, per_step = run_episode(
            plan, seeds, decider, "rule", prof.world, prof.horizons, prof.experts, steps
        )
        table = per_step.drop(columns=list(STEP_TIMING_COLUMNS)).to_csv(index=False)  # no timings
        digest = hashlib.sha256(table.encode()).hexdigest()
        out.append({"run": [name, episode, steps], "steps": digest, "rrt_star": calls[0],
                    "nll": summary["nll"], "rmse": summary["rmse"], "entropy": summary["entropy"]})
    print("RESULT " + json.dumps(out))
    """
)


def _run_in_fresh_interpreter(repo_root, runs: list[tuple[str, int, int]]) -> list[dict]:
    env = {**os.environ, "PYTHONPATH": str(repo_root), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", _RUNNER, json.dumps(runs)],
        cwd=repo_root,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line.removeprefix("RESULT "))


@pytest.fixture(scope="module")
def paper_profile(shared_data):
    return load_profile(profile_path("paper"))


@pytest.mark.slow
def test_a_rule_episode_is_the_same_alone_and_after_other_episodes_and_methods(repo_root, paper_profile):
    alone = {name: _run_in_fresh_interpreter(repo_root, [(name, EPISODE, STEPS)])[0] for name in RULE_ROWS}
    # Other methods and other episodes first, then every expert, in the reverse of the table's order.
    busy_runs = [("Random-rule", EPISODE, STEPS), ("Explore-rule", 0, 200)] + [
        (name, EPISODE, STEPS) for name in reversed(RULE_ROWS)
    ]
    busy = _run_in_fresh_interpreter(repo_root, busy_runs)
    after = {r["run"][0]: r for r in busy if r["run"][1] == EPISODE and r["run"][0] in RULE_ROWS}
    for name in RULE_ROWS:
        assert alone[name]["rrt_star"] > 0, f"{name} never ran RRT*: the test would not cover OMPL"
        assert after[name] == alone[name], name


@pytest.mark.slow
def test_the_dask_engine_gives_the_local_tables_on_the_paper_map(paper_profile):
    prof = paper_profile
    plans = tuple(load_floorplans(prof.floorplans))
    specs = by_name(table_i())
    ev = prof.evaluation.model_copy(update={"episodes": 2, "steps": 300})
    timing, step_timing = list(TIMING_COLUMNS), list(STEP_TIMING_COLUMNS)
    with DaskExecutor(None, n_workers=2, threads_per_worker=1) as dask:
        for name in (*RULE_ROWS, "Random-rule"):
            decider = make_decider(specs[name], Models(), prof.models.diffusion)
            setting = RolloutSetting(prof.world, prof.horizons, prof.experts)
            args = (name, decider, "rule", plans, setting, ev)
            local = evaluate_method(*args)
            remote = evaluate_method(*args, executor=dask)
            pd.testing.assert_frame_equal(
                local.episodes.drop(columns=timing), remote.episodes.drop(columns=timing)
            )
            pd.testing.assert_frame_equal(
                local.steps.drop(columns=step_timing), remote.steps.drop(columns=step_timing)
            )
