"""tools/conditioning_experiment.py: a variant changes profile values by dotted path and is validated as a
profile; it may not change what the stored demonstrations depend on; it trains and scores a policy on a
store's demonstrations and logs one row per guidance weight."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

from params import load_profile, profile_path

_TOOL = Path(__file__).resolve().parents[2] / "tools" / "conditioning_experiment.py"
_spec = importlib.util.spec_from_file_location("conditioning_experiment", _TOOL)
ce = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ce)


def test_changes_apply_by_path_and_validate():
    p = load_profile(profile_path("smoke"))
    q = ce.changed_profile(p, ["models.train.lr=3e-4", "models.policy.condition_dropout=0.1"])
    assert (q.models.train.lr, q.models.policy.condition_dropout) == (3e-4, 0.1)
    assert q.model_dump(exclude={"models"}) == p.model_dump(exclude={"models"})
    for bad, message in (
        ("data.seed=3", "stored demonstrations depend on 'data'; pass --collect"),
        ("models.nope=1", "no parameter 'nope'"),
        ("models.train", "PATH=VALUE"),
    ):
        with pytest.raises(SystemExit, match=message):
            ce.changed_profile(p, [bad])
    with pytest.raises(ValueError, match="models.train.lr"):
        ce.changed_profile(p, ["models.train.lr=-1"])
    assert ce.changed_profile(p, ["data.steps_per_episode=100"], collect=True).data.steps_per_episode == 100


def _append_many(log: str, name: str, n: int) -> None:
    row = dict.fromkeys(ce.LOG_COLUMNS, 0) | {"name": name}
    for i in range(n):
        ce.append_rows(Path(log), [row | {"guidance": i}, row | {"guidance": i + 0.5}])


def test_concurrent_experiments_append_whole_rows_after_one_header(tmp_path):
    """Two experiments finishing at once (the same log, separate processes): one header, on top, and every
    row whole; an existing empty log also gets its header."""
    import multiprocessing

    log = tmp_path / "log.csv"
    log.touch()
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_append_many, args=(str(log), name, 25)) for name in ("a", "b")]
    for proc in procs:
        proc.start()
    for proc in procs:
        proc.join(60)
        assert proc.exitcode == 0
    lines = log.read_text().splitlines()
    assert lines[0].split(",") == list(ce.LOG_COLUMNS)
    assert sum(line.startswith("date,") for line in lines) == 1
    rows = list(csv.DictReader(log.open()))
    assert len(rows) == 100
    assert sorted({r["name"] for r in rows}) == ["a", "b"]
    assert all(len(r) == len(ce.LOG_COLUMNS) and None not in r for r in rows)


@pytest.mark.slow
def test_a_tiny_variant_trains_scores_and_logs(tmp_path, capsys):
    """The smoke profile's demonstrations, 20 training steps with condition dropout and a snapshot at step 10
    (a learning curve of two points), two guidance weights, one sampled action sequence per probe."""
    from components.artifacts import save_artifact
    from components.data.collect import collect_demonstrations
    from components.world.plan_set import load_plan_set

    p = load_profile(profile_path("smoke"))
    demos = collect_demonstrations(load_plan_set(p.floorplans).plans, p.world, p.horizons, p.experts, p.data)
    stored = {s: p.model_dump(mode="json")[s] for s in ("data", "experts", "horizons", "world")}
    save_artifact(demos, tmp_path / "expert_demonstrations", {"params": stored})
    log = tmp_path / "log.csv"
    args = ["--profile", "smoke", "--store", str(tmp_path), "--name", "tiny", "--log", str(log)]
    args += [
        "--set",
        "models.train.steps=20",
        "--set",
        "models.train.snapshot_steps=[10]",
        "--set",
        "models.policy.condition_dropout=0.2",
        "--set",
        "models.train.counterfactual_repeats=2",
        "--set",  # one action sequence per (state, condition): the test checks the plumbing, not the scores
        "evaluation.policy_diagnostics_samples=1",
        "--guidance",
        "1",
        "2",
    ]
    loop_log = tmp_path / "loop.csv"
    saved = tmp_path / "ckpt"
    assert (
        ce.main([*args, "--closed-loop", "2", "--closed-loop-log", str(loop_log), "--save", str(saved)]) == 0
    )
    rows = list(csv.DictReader(log.open()))
    # the snapshot's point first, then the final weights', one row per guidance weight each
    assert [(r["steps"], r["guidance"]) for r in rows] == [
        ("10", "1.0"),
        ("10", "2.0"),
        ("20", "1.0"),
        ("20", "2.0"),
    ]
    assert {r["name"] for r in rows} == {"tiny"}
    assert rows[0]["separation"] != rows[2]["separation"]  # the two points are different weights
    assert all(-4 <= float(r["cf_separation"]) <= 4 and int(r["cf_states"]) > 0 for r in rows)
    out = capsys.readouterr().out
    assert (
        "separation_tiny_w2:" in out
        and "cf_separation_tiny_w2:" in out
        and "separation_tiny_step10_w1:" in out
    )
    assert "counterfactual" in out and " 0 counterfactual" not in out  # the variant trained on them
    loop = list(csv.DictReader(loop_log.open()))
    assert [(r["steps"], r["expert"]) for r in loop] == [
        (steps, expert) for steps in ("10", "20") for expert in ("explore", "reacquire", "track")
    ]
    # the k-rule rows ran once for both points: the same NLL; the DDPM-k rows are each point's own
    assert [r["nll_rule"] for r in loop[:3]] == [r["nll_rule"] for r in loop[3:]]
    assert all(
        int(r["episodes"]) == 2 and float(r["gap_lo"]) <= float(r["gap"]) <= float(r["gap_hi"]) for r in loop
    )
    # the gap is the difference of the two rows' means over the paired episodes
    assert all(abs(float(r["nll_learned"]) - float(r["nll_rule"]) - float(r["gap"])) < 1e-3 for r in loop)
    # the saved checkpoint scored again without training: the same scores, no training minutes
    assert ce.main([*args, "--checkpoint", str(saved), "--training-states", "5"]) == 0
    assert "cf_separation_training_states_tiny_w1:" in capsys.readouterr().out
    again = list(csv.DictReader(log.open()))[4:]
    assert [r["separation"] for r in again] == [r["separation"] for r in rows]
    assert [r["cf_separation"] for r in again] == [r["cf_separation"] for r in rows]
    assert {r["train_cpu_min"] for r in again} == {"0.0"}
    # the variant against a store holding its own DDPM-k rows: every paired difference exactly 0
    from components.evaluation.registry import by_name, table_i

    variant = ce.load_artifact(saved, expected_kind="policy_checkpoint")
    changes = [a for flag, a in zip(args, args[1:], strict=False) if flag == "--set"]
    _, learned_runs = ce.closed_loop_gaps(variant.policy, ce.changed_profile(p, changes), 2)
    for expert, run in learned_runs.items():
        save_artifact(run, tmp_path / "against" / by_name(table_i())[ce.IMITATION_ROWS[expert][0]].asset_name)
    assert ce.main([*args, "--checkpoint", str(saved), "--closed-loop", "2", "--closed-loop-log",
                    str(loop_log), "--against", str(tmp_path / "against")]) == 0  # fmt: skip
    against = list(csv.DictReader(loop_log.open()))[6:]
    assert [float(r["vs_against"]) for r in against[3:]] == [0.0] * 3  # the final point: its own rows
    assert [r["nll_against"] for r in against[3:]] == [r["nll_learned"] for r in against[3:]]
    assert [r["nll_against"] for r in against[:3]] == [r["nll_against"] for r in against[3:]]
    stored["data"]["seed"] += 1  # demonstrations of other worlds are refused
    save_artifact(demos, tmp_path / "expert_demonstrations", {"params": stored})
    with pytest.raises(SystemExit, match="other \\['data'\\] params"):
        ce.main(args)


def test_a_log_with_other_columns_is_refused(tmp_path):
    log = tmp_path / "old.csv"
    log.write_text("date,name\n2026-12-22,x\n")
    with pytest.raises(SystemExit, match="header is not this tool's columns"):
        ce.append_rows(log, [dict.fromkeys(ce.LOG_COLUMNS, 0)])
    assert log.read_text() == "date,name\n2026-12-22,x\n"  # nothing appended
    with pytest.raises(SystemExit, match="--closed-loop needs 0 or >= 2"):
        ce.main(["--name", "x", "--closed-loop", "1"])
