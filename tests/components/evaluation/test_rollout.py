"""The closed loop of Algorithm 1: paired seeds, rule-based execution, deciders that refuse wrong models.

The paired protocol is checked with deciders that draw from their own stream at different rates; the episode
summary is checked against `episode_metrics` of a replay of the executed actions."""

import dataclasses
import warnings

import numpy as np
import pandas as pd
import pytest
import torch

from components.branching.branching import counterfactual_rewards
from components.evaluation.deciders import Models, make_decider
from components.evaluation.registry import MethodSpec, by_name, table_i
from components.evaluation.rollout import (
    STEP_TIMING_COLUMNS,
    TIMING_COLUMNS,
    Decider,
    Decision,
    EpisodeDecider,
    EpisodeJob,
    EpisodeRun,
    MethodEvaluation,
    RolloutSetting,
    episode_plan,
    evaluate_method,
    lockstep_batches,
    paired_seeds,
    run_episode,
    run_lockstep,
    timing_summary,
)
from components.executors import EpisodeError
from components.tracking.metrics import episode_metrics, step_nll
from components.world.env import TrackingEnv, stack_snapshots
from components.world.floorplan import load_houseexpo
from params.evaluation import EvaluationParams
from params.experts import ExpertParams
from params.horizons import HorizonParams
from params.models import DiffusionParams
from params.world import WorldParams

WORLD = WorldParams()
HORIZONS = HorizonParams()
EXPERTS = ExpertParams()
SETTING = RolloutSetting(WORLD, HORIZONS, EXPERTS)
EVAL = EvaluationParams(episodes=2, steps=40, seed=7)
SAMPLING = DiffusionParams()


@pytest.fixture(scope="module")
def plan(shared_data):
    return load_houseexpo(shared_data / "houseexpo" / "0d212af746a7d73618f50f9ad5aa9119.json", 100)


class ConstantActions(EpisodeDecider):
    """A learned-style decider that always drives forward at a fixed speed and turn."""

    def __init__(self, v: float, omega: float) -> None:
        self.action = np.array([v, omega])

    def decide(self, context):
        return Decision(None, np.tile(self.action, (HORIZONS.T_pred, 1)))


class AlwaysExpert(EpisodeDecider):
    def __init__(self, k: int) -> None:
        self.k = k

    def decide(self, context):
        return Decision(self.k, None)


def _targets(per_step):
    cols = [c for c in per_step.columns if c.endswith(("_x", "_y")) and c.startswith("target")]
    return per_step[cols].to_numpy()


class RandomActions(EpisodeDecider):
    """A learned-style decider whose actions are drawn from the method stream `rng`, `draws` plans per
    decision (the first is executed, the rest are discarded), so two instances consume that stream at
    different rates; it records every executed plan for a replay."""

    def __init__(self, draws: int) -> None:
        self.draws = draws
        self.plans: list[np.ndarray] = []

    def decide(self, context):
        rng = context.rng
        lo = np.array([0.0, -WORLD.robot.omega_max])
        hi = np.array([WORLD.robot.v_max, WORLD.robot.omega_max])
        plans = [rng.uniform(lo, hi, (HORIZONS.T_pred, 2)) for _ in range(self.draws)]
        self.plans.append(plans[0])
        return Decision(None, plans[0])


def test_two_methods_with_the_same_seed_see_identical_targets(plan):
    seeds = paired_seeds(EVAL)[0]
    _, a = run_episode(plan, seeds, ConstantActions(10.0, 0.3), "learned", WORLD, HORIZONS, EXPERTS, 40)
    _, b = run_episode(plan, seeds, ConstantActions(2.0, -1.0), "learned", WORLD, HORIZONS, EXPERTS, 40)
    assert not np.allclose(a[["x", "y"]].to_numpy(), b[["x", "y"]].to_numpy())
    np.testing.assert_array_equal(_targets(a), _targets(b))


def test_methods_that_draw_from_their_stream_at_different_rates_see_identical_targets(plan):
    """A decider that consumes `rng` must not move the targets: were `rng` the environment's motion or
    sensor stream, one draw per decision against three would give different target paths and beliefs."""
    seeds = paired_seeds(EVAL)[0]
    runs = [
        run_episode(plan, seeds, decider, "learned", WORLD, HORIZONS, EXPERTS, 40)[1]
        for decider in (ConstantActions(6.0, 0.2), RandomActions(1), RandomActions(3))
    ]
    for other in runs[1:]:
        np.testing.assert_array_equal(_targets(other), _targets(runs[0]))
    assert not np.allclose(runs[1][["x", "y"]].to_numpy(), runs[2][["x", "y"]].to_numpy())
    # The same EpisodeSeeds object again (run_episode must not consume it): the same episode.
    again = run_episode(plan, seeds, RandomActions(3), "learned", WORLD, HORIZONS, EXPERTS, 40)[1]
    timing = list(STEP_TIMING_COLUMNS)
    pd.testing.assert_frame_equal(again.drop(columns=timing), runs[2].drop(columns=timing))


def _replay(plan, world, seeds, plans, steps):
    """The trace of the executed plans replayed in a fresh environment of the same seed, snapshot after
    every step."""
    env = TrackingEnv(plan, world, HORIZONS, seeds.env)
    snaps = []
    for t in range(steps):
        env.step(plans[t // HORIZONS.T_act][t % HORIZONS.T_act])
        snaps.append(env.snapshot())
    return stack_snapshots(snaps)


def test_episode_summary_is_episode_metrics_of_the_replayed_trace(plan):
    """Replay the executed actions in a fresh environment of the same seed, snapshot after every step, and
    recompute `episode_metrics`: the summary and the per-step columns must be exactly those numbers."""
    seeds = paired_seeds(EVAL.model_copy(update={"seed": 9}))[0]  # detects a target within 37 steps
    decider = RandomActions(1)
    summary, per_step = run_episode(plan, seeds, decider, "learned", WORLD, HORIZONS, EXPERTS, 37)
    tr = _replay(plan, WORLD, seeds, decider.plans, 37)
    m = episode_metrics(tr.mu, tr.Sigma, tr.x_true, tr.exist, detected_mask=tr.detected, p=WORLD.metrics)
    assert len(decider.plans) == summary["decisions"] == -(-37 // HORIZONS.T_act)
    for key in ("rmse", "nll", "entropy", "rmse_detected", "nll_detected", "entropy_detected"):
        assert np.isfinite(summary[key]) and summary[key] == m[key], key
    assert summary["n_targets"] == int(tr.exist[0].sum()) and summary["steps"] == 37
    for col, key in (("nll", "nll_t"), ("rmse", "rmse_t"), ("entropy", "entropy_t")):
        np.testing.assert_array_equal(per_step[col].to_numpy(), m[key])
    np.testing.assert_array_equal(per_step[["x", "y", "theta"]].to_numpy(), tr.pose)
    assert (per_step["k"] == -1).all() and np.isnan(summary["selected_explore"])


def test_paired_seeds_differ_between_episodes_and_repeat_between_calls():
    s1, s2 = paired_seeds(EVAL), paired_seeds(EVAL)
    assert [s.env_entropy for s in s1] == [s.env_entropy for s in s2]
    assert s1[0].env_entropy != s1[1].env_entropy


def test_rule_method_that_always_selects_pi1_reproduces_explore_rule(plan):
    explore = by_name(table_i())["Explore-rule"]
    decider = make_decider(explore, Models(), SAMPLING)
    ref = evaluate_method("Explore-rule", decider, "rule", (plan,), SETTING, EVAL)
    mine = evaluate_method("always-pi1", AlwaysExpert(0), "rule", (plan,), SETTING, EVAL)
    np.testing.assert_array_equal(
        ref.steps[["x", "y", "theta", "nll"]].to_numpy(), mine.steps[["x", "y", "theta", "nll"]].to_numpy()
    )
    assert (ref.episodes["selected_explore"] == 1.0).all()
    cols = ["rmse", "nll", "entropy"]
    np.testing.assert_array_equal(ref.episodes[cols].to_numpy(), mine.episodes[cols].to_numpy())


def test_random_rule_switches_experts_and_is_reproducible(plan):
    spec = by_name(table_i())["Random-rule"]
    runs = [
        evaluate_method(spec.name, make_decider(spec, Models(), SAMPLING), "rule", (plan,), SETTING, EVAL)
        for _ in range(2)
    ]
    assert runs[0].steps["k"].nunique() == 3
    timing = list(STEP_TIMING_COLUMNS)
    pd.testing.assert_frame_equal(runs[0].steps.drop(columns=timing), runs[1].steps.drop(columns=timing))


@pytest.mark.parametrize("name", ["VBLL", "VBLL-rule", "DDPM-Explore", "MATT-Diff", "DDPM-MoE Selection"])
def test_a_method_without_its_models_fails_loudly(name):
    spec = by_name(table_i())[name]
    with pytest.raises(ValueError, match=name):
        make_decider(spec, Models(), SAMPLING)


def _tiny_policy(conditioned: bool):
    from components.models.policy import ExpertConditionedPolicy
    from params.models import EncoderParams, ModelParams, PolicyParams

    p = ModelParams(
        encoder=EncoderParams(d_map=8, d_target=8, cnn_channels=(4,), heads=1, favor_features=4),
        policy=PolicyParams(d_e=2, unet_channels=(4,)),
        diffusion=DiffusionParams(I_diff=4, ddim_steps=2),
    )
    return ExpertConditionedPolicy(p, HORIZONS, WORLD.robot, S=16, J=6, F=7, conditioned=conditioned)


def test_incompatible_checkpoint_is_refused():
    ddpm_explore = by_name(table_i())["DDPM-Explore"]
    mattdiff = by_name(table_i())["MATT-Diff"]
    with pytest.raises(ValueError, match="expert-conditioned checkpoint"):
        make_decider(ddpm_explore, Models(conditioned=_tiny_policy(conditioned=False)), SAMPLING)
    with pytest.raises(ValueError, match="unconditioned checkpoint"):
        make_decider(mattdiff, Models(mattdiff=_tiny_policy(conditioned=True)), SAMPLING)


def test_episode_metrics_are_finite_and_selection_shares_sum_to_one(plan):
    spec = MethodSpec("Random-rule", "random_rule", "rule", "random")
    result = evaluate_method(
        spec.name, make_decider(spec, Models(), SAMPLING), "rule", (plan,), SETTING, EVAL
    )
    ep = result.episodes
    assert np.isfinite(ep[["rmse", "nll", "entropy"]].to_numpy()).all()
    np.testing.assert_allclose(ep.filter(like="selected_").sum(axis=1), 1.0)
    assert len(result.steps) == EVAL.episodes * EVAL.steps


def test_progress_is_logged_once_per_episode_in_order(plan):
    lines: list[str] = []
    evaluate_method("always-pi3", AlwaysExpert(2), "rule", (plan,), SETTING, EVAL, log=lines.append)
    assert [line.split(":")[1].strip().split(" ")[1] for line in lines] == ["1/2", "2/2"]


class ConstantScores:
    """A stand-in 'vbll' selector: expert 1 has the best mean, and the only nonzero width."""

    name = "vbll"

    def scores(self, phi):
        B = phi.shape[0]
        return np.tile([0.0, 0.5, 0.0], (B, 1)), np.tile([0.0, 1.0, 0.0], (B, 1))


class ZeroFeatures:
    """A stand-in for the conditioned checkpoint's encoder (rule-based execution reads only phi)."""

    device = "cpu"

    def features(self, batch):
        return torch.zeros(1, 4)


@pytest.mark.parametrize(
    "rule, lam, share, chosen",
    [("greedy", 0.0, 0.0, "selected_reacquire"), ("lcb", 1.0, 1.0, "selected_explore")],
)
def test_rule_changed_share_is_recorded_per_episode(plan, rule, lam, share, chosen):
    """Greedy never changes its own choice; LCB (mean - width = [0, -0.5, 0]) moves every decision from
    expert 1 to expert 0. Methods that score no experts record NaN."""
    spec = MethodSpec("VBLL-rule", "vbll_rule", "rule", "vbll", rule=rule, fixed_lam=lam)
    decider = make_decider(spec, Models(conditioned=ZeroFeatures(), selector=ConstantScores()), SAMPLING)
    one = EvaluationParams(episodes=1, steps=40, seed=7)
    ep = evaluate_method(spec.name, decider, "rule", (plan,), SETTING, one).episodes
    assert ep["rule_changed_share"].tolist() == [share]
    assert ep[chosen].tolist() == [1.0]
    fixed = evaluate_method("always-pi1", AlwaysExpert(0), "rule", (plan,), SETTING, one)
    assert np.isnan(fixed.episodes["rule_changed_share"]).all()


class Alternating(EpisodeDecider):
    """Every other decision changed by the rule; the share is the mean over decisions."""

    def __init__(self) -> None:
        self.n = 0

    def decide(self, context):
        self.n += 1
        return Decision(0, None, self.n % 2 == 0)


def test_rule_changed_share_is_the_mean_over_decisions(plan):
    summary, _ = run_episode(plan, paired_seeds(EVAL)[0], Alternating(), "rule", WORLD, HORIZONS, EXPERTS, 40)
    assert summary["decisions"] == 10
    assert summary["rule_changed_share"] == 0.5


def test_paired_episode_i_does_not_depend_on_how_many_are_drawn():
    """A rule row run for 50 episodes shares its first 20 worlds with a learned row run for 20."""
    from components.evaluation.rollout import paired_seeds

    many, few = paired_seeds(EVAL, 7), paired_seeds(EVAL, 3)
    assert [s.index for s in many[:3]] == [s.index for s in few] == [0, 1, 2]
    for a, b in zip(many[:3], few, strict=True):
        for stream in ("env", "method"):
            x, y = getattr(a, stream), getattr(b, stream)
            assert (x.entropy, x.spawn_key) == (y.entropy, y.spawn_key)
            assert np.array_equal(x.generate_state(4), y.generate_state(4))
    assert len(paired_seeds(EVAL)) == EVAL.episodes


def test_method_evaluation_round_trips_through_its_parquet_files(plan, tmp_path):
    result = evaluate_method("always-pi2", AlwaysExpert(1), "rule", (plan,), SETTING, EVAL)
    result.save(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episodes.parquet", "steps.parquet"]
    stored = pd.read_parquet(tmp_path / "episodes.parquet")
    assert stored["method"].tolist() == ["always-pi2"] * EVAL.episodes
    assert "method" not in result.episodes.columns  # save does not change the object it writes
    back = MethodEvaluation.load(tmp_path)
    assert back.method == "always-pi2"
    pd.testing.assert_frame_equal(back.episodes, result.episodes)
    pd.testing.assert_frame_equal(back.steps, result.steps)
    # Readers other than pandas see exactly the table's columns (no stored index column).
    import pyarrow.parquet as pq

    assert pq.read_schema(tmp_path / "episodes.parquet").names == [*result.episodes.columns, "method"]
    assert pq.read_schema(tmp_path / "steps.parquet").names == list(result.steps.columns)
    # Tables holding a selection of rows (an index other than 0..n-1) are saved as their columns alone too,
    # and read back renumbered.
    picked = MethodEvaluation("picked", result.episodes.iloc[::-1], result.steps.iloc[::3])
    picked.save(tmp_path)
    assert pq.read_schema(tmp_path / "episodes.parquet").names == [*result.episodes.columns, "method"]
    assert pq.read_schema(tmp_path / "steps.parquet").names == list(result.steps.columns)
    back = MethodEvaluation.load(tmp_path)
    pd.testing.assert_frame_equal(back.episodes, picked.episodes.reset_index(drop=True))
    pd.testing.assert_frame_equal(back.steps, picked.steps.reset_index(drop=True))
    one = evaluate_method("one", AlwaysExpert(1), "rule", (plan,), SETTING, EVAL, episodes=1)
    one.save(tmp_path)
    assert MethodEvaluation.load(tmp_path).method == "one"


def test_a_finished_run_alone_is_a_batch_of_one_and_charges_no_observation_it_did_not_make(plan):
    """A run executed without `observe()` and given a decision of 0 s records a decision time of exactly 0."""
    run = EpisodeRun(_job(plan, AlwaysExpert(0), "rule", steps=4))
    run.execute(Decision(0, None), 0.0)
    summary = run.result()[0]
    assert run.done and summary["lockstep_batch"] == 1 and summary["decision_ms_mean"] == 0.0


def test_lockstep_batches_are_consecutive_and_refuse_an_empty_size():
    assert lockstep_batches(list(range(5)), 2) == [[0, 1], [2, 3], [4]]
    assert lockstep_batches(list(range(3)), 8) == [[0, 1, 2]]
    assert lockstep_batches(list(range(3)), 1) == [[0], [1], [2]]
    assert lockstep_batches([], 4) == []
    with pytest.raises(ValueError, match=r"^lockstep batch size must be >= 1, got 0$"):
        lockstep_batches([1], 0)


def test_episodes_cycle_through_the_plans_and_seeds_print_their_stream():
    assert [episode_plan(("a", "b", "c"), i) for i in range(5)] == ["a", "b", "c", "a", "b"]
    seeds = paired_seeds(EVAL)
    entropy = np.random.SeedSequence(EVAL.seed).entropy
    assert seeds[1].env_entropy == f"{entropy}:1/0"  # root entropy : episode 1 / its env stream 0
    assert [s.index for s in seeds] == list(range(EVAL.episodes))


def test_timing_summary_by_hand():
    step = np.array([1.0, 2.0, 3.0, 10.0])
    decision = np.array([4.0, 8.0])
    assert timing_summary(step, decision) == {
        "step_ms_mean": 4.0,
        "step_ms_median": 2.5,
        "step_ms_p95": float(np.percentile(step, 95)),
        "decision_ms_mean": 6.0,
        "decision_ms_median": 6.0,
        "decision_ms_p95": float(np.percentile(decision, 95)),
    }


class Raises(EpisodeDecider):
    def decide(self, context):
        raise KeyError("no such head")


class NoActions(EpisodeDecider):
    def decide(self, context):
        return Decision(None, None)


def _job(plan, decider, execution, experts=EXPERTS, steps=12):
    return EpisodeJob(plan, paired_seeds(EVAL)[1], decider, execution, WORLD, HORIZONS, experts, steps)


def test_a_failing_decision_is_named_by_its_episode(plan):
    with pytest.raises(EpisodeError) as info:
        run_lockstep([_job(plan, Raises(), "learned")])
    assert str(info.value) == "episode 1: KeyError: 'no such head'"
    assert isinstance(info.value.cause, KeyError)


@pytest.mark.parametrize(
    "decider, execution, message",
    [
        (NoActions(), "learned", "episode 1: RuntimeError: a learned method returned no actions"),
        (NoActions(), "rule", "episode 1: RuntimeError: a rule-based method returned no expert"),
    ],
)
def test_a_decision_the_execution_cannot_run_is_refused(plan, decider, execution, message):
    with pytest.raises(EpisodeError) as info:
        run_lockstep([_job(plan, decider, execution)])
    assert str(info.value) == message


def test_episode_runs_refuse_bad_jobs(plan):
    with pytest.raises(ValueError, match=r"^execution must be 'rule' or 'learned', got 'mixed'$"):
        EpisodeRun(_job(plan, AlwaysExpert(0), "mixed"))
    with pytest.raises(
        ValueError, match=r"^rule-based execution needs the experts params \(its planners act\)$"
    ):
        EpisodeRun(_job(plan, AlwaysExpert(0), "rule", experts=None))
    run = EpisodeRun(_job(plan, AlwaysExpert(0), "rule"))
    run.execute(Decision(0, None), 0.0)
    assert run.t == HORIZONS.T_act and not run.done
    with pytest.raises(RuntimeError, match=rf"^episode 1 has run {HORIZONS.T_act} of 12 steps$"):
        run.result()
    # Learned execution builds no planners (rule execution builds one per expert).
    assert EpisodeRun(_job(plan, NoActions(), "learned", experts=None)).planners == []
    assert len(run.planners) == 3


def test_a_lockstep_batch_holds_one_method(plan):
    a, b = AlwaysExpert(0), AlwaysExpert(0)
    message = r"^a lockstep batch must hold episodes of one method \(decider, execution, horizons\)$"
    for second in (
        _job(plan, b, "rule"),
        _job(plan, a, "learned"),
        EpisodeJob(plan, paired_seeds(EVAL)[0], a, "rule", WORLD, HorizonParams(T_act=2), EXPERTS, 12),
    ):
        with pytest.raises(ValueError, match=message):
            run_lockstep([_job(plan, a, "rule"), second])
    assert run_lockstep([]) == []


def test_the_last_window_is_cut_at_the_episode_end(plan):
    summary, per_step = run_lockstep([_job(plan, AlwaysExpert(2), "rule", steps=10)])[0]
    assert len(per_step) == 10 and per_step["t"].tolist() == list(range(1, 11))
    assert summary["decisions"] == -(-10 // HORIZONS.T_act)
    assert (per_step["k"] == 2).all() and summary["selected_track"] == 1.0
    assert summary["selected_explore"] == summary["selected_reacquire"] == 0.0
    assert summary["lockstep_batch"] == 1 and summary["plan"] == plan.name and summary["episode"] == 1
    J = sum(c.endswith("_exists") for c in per_step.columns)
    assert J == WORLD.targets.n_max  # one slot per possible target
    assert per_step.filter(like="_exists").iloc[0].sum() == summary["n_targets"]
    assert [f"target{j}_x" for j in range(J)] == [c for c in per_step.columns if c.endswith("_x")]


def test_evaluation_refuses_no_plans_and_non_finite_metrics(plan, monkeypatch):
    with pytest.raises(ValueError, match=r"^m: no floor plan to evaluate on$"):
        evaluate_method("m", AlwaysExpert(0), "rule", (), SETTING, EVAL)
    import components.evaluation.rollout as rollout

    real = rollout.episode_metrics

    def nan_nll(*args, **kwargs):
        return {**real(*args, **kwargs), "nll": float("nan")}

    monkeypatch.setattr(rollout, "episode_metrics", nan_nll)
    with pytest.raises(RuntimeError, match=r"^m: episode 0 produced non-finite metrics \{"):
        evaluate_method("m", AlwaysExpert(0), "rule", (plan,), SETTING, EVAL)


def test_progress_lines_name_the_method_episode_plan_and_metrics(plan):
    lines: list[str] = []
    result = evaluate_method("m", AlwaysExpert(2), "rule", (plan,), SETTING, EVAL, log=lines.append)
    row = result.episodes.iloc[1]
    assert lines[1] == (
        f"m: episode 2/2 on {plan.name}: RMSE {row['rmse']:.1f}, NLL {row['nll']:.2f}, "
        f"entropy {row['entropy']:.2f}, {row['step_ms_mean']:.2f} ms/step"
    )


def test_a_method_runs_its_own_episode_count(plan):
    """`episodes` (a method's own count, e.g. `rule_episodes`) replaces `p.episodes` and keeps the pairing."""
    three = evaluate_method("m", AlwaysExpert(0), "rule", (plan,), SETTING, EVAL, episodes=3)
    assert three.episodes["episode"].tolist() == [0, 1, 2]
    assert three.episodes["seed"].tolist() == [s.env_entropy for s in paired_seeds(EVAL, 3)]
    two = evaluate_method("m", AlwaysExpert(0), "rule", (plan,), SETTING, EVAL)
    assert len(two.episodes) == EVAL.episodes == 2
    cols = ["seed", "rmse", "nll", "entropy"]
    pd.testing.assert_frame_equal(three.episodes[cols].iloc[:2], two.episodes[cols])


class LosesAnEpisode:
    """An executor whose worker returns one result fewer than its batch has episodes."""

    def map(self, fn, jobs, on_result=None):
        out = []
        for i, job in enumerate(jobs):
            out.append(fn(job)[:-1])
            on_result(i, out[-1])
        return out


def test_a_batch_result_of_the_wrong_length_is_refused(plan):
    p = EVAL.model_copy(update={"lockstep": 2})
    with pytest.raises(ValueError, match="zip"):
        evaluate_method("m", AlwaysExpert(0), "rule", (plan,), SETTING, p, executor=LosesAnEpisode())


class FailsBatched(Decider):
    def decide_batch(self, contexts):
        raise ZeroDivisionError("bad batch")


@pytest.mark.parametrize("n", [2, 3])
def test_a_failing_batched_decision_names_every_episode_of_the_batch(plan, n):
    decider = FailsBatched()  # one method: every job holds the same decider
    jobs = [EpisodeJob(plan, s, decider, "rule", WORLD, HORIZONS, EXPERTS, 8) for s in paired_seeds(EVAL, n)]
    with pytest.raises(EpisodeError) as info:
        run_lockstep(jobs)
    names = ", ".join(map(str, range(n)))
    assert str(info.value) == f"episodes {names} (a lockstep decision): ZeroDivisionError: bad batch"
    # A batch of one makes the same call, named by its one episode.
    with pytest.raises(EpisodeError) as info:
        run_lockstep(jobs[:1])
    assert str(info.value) == "episode 0: ZeroDivisionError: bad batch"


class FakeClock:
    """`time` for rollout.py alone: every perf_counter() call advances a quarter second, so each timed
    interval between two consecutive calls is exactly 0.25 s (nothing else the episode runs reads this
    clock; not 1 s, where dividing by the interval would equal multiplying by it)."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        self.now += 0.25
        return self.now


@pytest.mark.parametrize("batch", [1, 2])
def test_inference_time_accounting_with_a_clock_that_ticks_per_reading(plan, monkeypatch, batch):
    """Per decision window: observe 0.25 s; the decision 0.25 s shared by the batch's episodes; each acting
    step 0.25 s. The decision's share and the observation fall on the step that makes it (Table IV)."""
    import components.evaluation.rollout as rollout

    monkeypatch.setattr(rollout, "time", FakeClock())
    decider = ConstantActions(5.0, 0.1)
    jobs = [
        EpisodeJob(plan, s, decider, "learned", WORLD, HORIZONS, None, 12) for s in paired_seeds(EVAL, batch)
    ]
    decided = 1000.0 * (0.25 + 0.25 / batch)
    for summary, per_step in run_lockstep(jobs):
        window = [decided + 250.0] + [250.0] * (HORIZONS.T_act - 1)
        np.testing.assert_array_equal(per_step["infer_ms"].to_numpy(), window * 3)
        assert summary["decisions"] == 3
        assert (
            summary["decision_ms_mean"]
            == summary["decision_ms_median"]
            == summary["decision_ms_p95"]
            == decided
        )
        assert summary["step_ms_mean"] == pytest.approx(np.mean(window))
        assert summary["step_ms_median"] == 250.0
        assert summary["step_ms_p95"] == pytest.approx(np.percentile(window * 3, 95))
        assert summary["lockstep_batch"] == batch


def test_actions_are_executed_in_float64_whatever_their_dtype(plan):
    """A sampler may return float32 actions; the simulator must step on the same float64 values."""
    seeds = paired_seeds(EVAL)[0]

    class Float32Actions(ConstantActions):
        def decide(self, context):
            return Decision(None, np.tile(self.action, (HORIZONS.T_pred, 1)).astype(np.float32))

    low = Float32Actions(10.1, 0.3)
    wide = ConstantActions(float(np.float32(10.1)), float(np.float32(0.3)))
    _, a = run_episode(plan, seeds, low, "learned", WORLD, HORIZONS, None, 20)
    _, b = run_episode(plan, seeds, wide, "learned", WORLD, HORIZONS, None, 20)
    np.testing.assert_array_equal(a[["x", "y", "theta"]].to_numpy(), b[["x", "y", "theta"]].to_numpy())


def test_summary_uses_the_worlds_metric_params_and_names_every_column(plan):
    """A covariance cap below the default changes the NLL; the summary must be computed with the world's
    own metric params. The episode table's columns are named exactly, and the step table's target columns
    are the true target positions."""
    from params.world import MetricParams

    world = WORLD.model_copy(update={"metrics": MetricParams(eig_max=20.0**2)})
    seeds = paired_seeds(EVAL.model_copy(update={"seed": 9}))[0]  # detects a target within 37 steps
    decider = RandomActions(1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. a mean over no rule decisions
        summary, per_step = run_episode(plan, seeds, decider, "learned", world, HORIZONS, None, 37)
    tr = _replay(plan, world, seeds, decider.plans, 37)
    mine = episode_metrics(tr.mu, tr.Sigma, tr.x_true, tr.exist, detected_mask=tr.detected, p=world.metrics)
    default = episode_metrics(tr.mu, tr.Sigma, tr.x_true, tr.exist, detected_mask=tr.detected)
    assert mine["nll"] != default["nll"]
    for key in ("nll", "entropy", "rmse_step_mean", "rmse_detected_step_mean", "nll_detected"):
        assert np.isfinite(mine[key]) and summary[key] == mine[key], key
    assert list(summary) == [
        "episode", "seed", "plan", "steps", "n_targets", "rmse", "nll", "entropy", "rmse_step_mean",
        "rmse_detected", "rmse_detected_step_mean", "nll_detected", "entropy_detected", "decisions",
        "rule_changed_share", *TIMING_COLUMNS[:-1], "lockstep_batch",
        "selected_explore", "selected_reacquire", "selected_track",
    ]  # fmt: skip
    assert np.isnan(summary["rule_changed_share"])
    for j in range(tr.x_true.shape[1]):
        np.testing.assert_array_equal(per_step[f"target{j}_x"].to_numpy(), tr.x_true[:, j, 0])
        np.testing.assert_array_equal(per_step[f"target{j}_y"].to_numpy(), tr.x_true[:, j, 1])
        np.testing.assert_array_equal(per_step[f"target{j}_exists"].to_numpy(), tr.exist[:, j])
        np.testing.assert_array_equal(per_step[f"target{j}_detected"].to_numpy(), tr.detected[:, j])
    assert list(per_step.columns[:10]) == [
        "episode",
        "t",
        "x",
        "y",
        "theta",
        "k",
        "nll",
        "rmse",
        "entropy",
        "infer_ms",
    ]


class ReadsSimulator(Decider):
    """An Oracle-style decider: branches every context's simulator view (3 steps) and records them."""

    def __init__(self) -> None:
        self.seen = []

    def decide_batch(self, contexts):
        self.seen.append([(c, c.simulator.counterfactual_rewards((3,))) for c in contexts])
        return [Decision(1, None) for _ in contexts]


def test_every_context_views_its_own_episodes_simulator_and_branching_changes_nothing(plan):
    from components.world.observation import Observation

    decider = ReadsSimulator()
    jobs = [EpisodeJob(plan, s, decider, "rule", WORLD, HORIZONS, EXPERTS, 8) for s in paired_seeds(EVAL, 2)]
    results = run_lockstep(jobs)
    assert [[c.episode for c, _ in call] for call in decider.seen] == [[0, 1], [0, 1]]
    (first, r0), (second, r1) = decider.seen[0]
    assert first.simulator is not second.simulator and first.simulator.n_planners == 3
    assert isinstance(first.obs, Observation) and isinstance(first.rng, np.random.Generator)
    assert first.rng is not second.rng
    for job, rewards in zip(jobs, (r0, r1), strict=True):  # each view is its own episode's, at t = 0
        run = EpisodeRun(job)
        run.observe()
        np.testing.assert_array_equal(rewards, counterfactual_rewards(run.env, run.planners, (3,)))
    assert not np.array_equal(r0, r1)
    always = AlwaysExpert(1)
    plain = run_lockstep([dataclasses.replace(j, decider=always) for j in jobs])
    for (_, a), (_, b) in zip(results, plain, strict=True):
        pd.testing.assert_frame_equal(a.drop(columns="infer_ms"), b.drop(columns="infer_ms"))


def test_learned_execution_gives_a_view_without_planners(plan):
    decider = ReadsSimulator()
    with pytest.raises(
        EpisodeError, match="^episode 1: ValueError: branch_experts needs at least one expert$"
    ):
        run_lockstep([_job(plan, decider, "learned", experts=None)])
    view = EpisodeRun(_job(plan, decider, "learned", experts=None)).simulator
    assert view.n_planners == 0


def _states(snapshots):
    trace = stack_snapshots(list(snapshots))
    return {f.name: getattr(trace, f.name) for f in dataclasses.fields(trace)}


def test_a_simulator_view_branches_every_planner_on_copies(plan):
    """`branches(H)` from t = T_act (after expert 0 has acted): branch k is expert k's H-step future, the
    states the episode itself reaches when it executes expert k from there (a fresh run of the same job),
    and the live simulator and planners are left as they were: the episode then goes on exactly as one
    that never branched."""
    H = 3
    job = _job(plan, AlwaysExpert(0), "rule", steps=8)

    def started():
        run = EpisodeRun(job)
        run.execute(Decision(0, None), 0.0)
        return run

    run = started()
    before = _states([run.env.snapshot()])
    branches = run.simulator.branches(H)
    assert [b.k for b in branches] == [0, 1, 2] and [b.H for b in branches] == [H] * 3
    for k, b in enumerate(branches):
        reached = _states(started().execute(Decision(k, None), 0.0)[:H])
        assert reached["t"].tolist() == [HORIZONS.T_act + h for h in range(1, H + 1)]
        for name, value in reached.items():
            np.testing.assert_array_equal(getattr(b.trace, name), value, err_msg=f"expert {k}: {name}")
    assert not np.array_equal(branches[0].trace.pose, branches[2].trace.pose)
    for name, value in _states([run.env.snapshot()]).items():
        np.testing.assert_array_equal(value, before[name], err_msg=name)
    plain = started()
    for r in (run, plain):
        r.execute(Decision(2, None), 0.0)
    mine, ref = (r.result()[1].drop(columns=list(STEP_TIMING_COLUMNS)) for r in (run, plain))
    pd.testing.assert_frame_equal(mine, ref)


class Batched(Decider):
    """A batched decider that records what it was given."""

    def __init__(self, short: bool = False) -> None:
        self.calls = []
        self.short = short

    def decide_batch(self, contexts):
        self.calls.append(list(contexts))
        decisions = [Decision(2, None) for _ in contexts]
        return decisions[:-1] if self.short else decisions


def test_a_batched_decision_gets_every_live_episodes_observation_and_stream(plan):
    from components.world.observation import Observation

    decider = Batched()
    jobs = [EpisodeJob(plan, s, decider, "rule", WORLD, HORIZONS, EXPERTS, 8) for s in paired_seeds(EVAL, 2)]
    run_lockstep(jobs)
    assert len(decider.calls) == 2
    contexts = decider.calls[0]
    assert [c.episode for c in contexts] == [0, 1] and all(isinstance(c.obs, Observation) for c in contexts)
    assert contexts[0].rng is not contexts[1].rng
    short = Batched(short=True)
    jobs = [EpisodeJob(plan, s, short, "rule", WORLD, HORIZONS, EXPERTS, 8) for s in paired_seeds(EVAL, 2)]
    with pytest.raises(EpisodeError) as info:
        run_lockstep(jobs)
    assert str(info.value) == (
        "episodes 0, 1 (a lockstep decision): RuntimeError: decide_batch returned 1 decisions for 2 episodes"
    )


class Observes(AlwaysExpert):
    """Records every observe call, and raises in it when told to."""

    def __init__(self, k: int, fail: bool = False) -> None:
        super().__init__(k)
        self.fail, self.decided, self.observed = fail, [], []

    def decide_batch(self, contexts):
        decisions = super().decide_batch(contexts)
        self.decided.append(list(zip(contexts, decisions, strict=True)))
        return decisions

    def observe(self, outcomes):
        if self.fail:
            raise LookupError("no posterior")
        self.observed.append(list(outcomes))


def test_the_decider_observes_each_decisions_outcome_after_it_ran(plan):
    """10 steps, T_act 4: three decisions per episode, the last running 2 steps. Each outcome holds the
    context and decision of its call, in order, and the states its steps reached: their NLL is the step
    table's under the world's metric params (a covariance cap below the default, which changes it), their
    reward eq. (8) over those steps."""
    from params.world import MetricParams

    world = WORLD.model_copy(update={"metrics": MetricParams(eig_max=20.0**2)})
    decider = Observes(2)
    jobs = [EpisodeJob(plan, s, decider, "rule", world, HORIZONS, EXPERTS, 10) for s in paired_seeds(EVAL, 2)]
    results = run_lockstep(jobs)
    assert len(decider.observed) == len(decider.decided) == 3
    for decided, outcomes in zip(decider.decided, decider.observed, strict=True):
        assert [(o.context, o.decision) for o in outcomes] == decided
    for e, (_, per_step) in enumerate(results):
        mine = [call[e] for call in decider.observed]
        assert [len(o.reached) for o in mine] == [4, 4, 2]
        assert [o.context.episode for o in mine] == [e] * 3
        np.testing.assert_array_equal(np.concatenate([o.trace.t for o in mine]), per_step["t"].to_numpy())
        nll = per_step["nll"].to_numpy()
        np.testing.assert_array_equal(np.concatenate([o.nll_t for o in mine]), nll)
        default = [step_nll(s.mu, s.Sigma, s.x_true, s.exist) for o in mine for s in o.reached]
        assert not np.allclose(default, nll)
        assert [o.reward for o in mine] == pytest.approx([-nll[:4].mean(), -nll[4:8].mean(), -nll[8:].mean()])
    failing = Observes(2, fail=True)
    jobs = [EpisodeJob(plan, s, failing, "rule", WORLD, HORIZONS, EXPERTS, 10) for s in paired_seeds(EVAL, 2)]
    with pytest.raises(EpisodeError) as info:
        run_lockstep(jobs)
    assert str(info.value) == "episodes 0, 1 (a lockstep decision): LookupError: no posterior"


def test_failures_building_or_observing_an_episode_name_it(plan, monkeypatch):
    with pytest.raises(EpisodeError) as info:
        run_lockstep([_job(plan, AlwaysExpert(0), "mixed")])
    assert str(info.value) == "episode 1: ValueError: execution must be 'rule' or 'learned', got 'mixed'"

    def broken(self):
        raise OSError("render failed")

    monkeypatch.setattr(EpisodeRun, "observe", broken)
    with pytest.raises(EpisodeError) as info:
        run_lockstep([_job(plan, AlwaysExpert(0), "rule")])
    assert str(info.value) == "episode 1: OSError: render failed"


def test_a_one_step_episode(plan):
    summary, per_step = run_lockstep([_job(plan, AlwaysExpert(1), "rule", steps=1)])[0]
    assert len(per_step) == 1 and summary["decisions"] == 1 and summary["selected_reacquire"] == 1.0
    assert summary["n_targets"] == int(per_step.filter(like="_exists").iloc[0].sum()) >= WORLD.targets.n_min
