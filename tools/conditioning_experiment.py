"""One conditioning-fidelity experiment (issue 22): train the expert-conditioned policy of a profile with some
params changed, on the demonstrations already in that profile's store, and score it as `policy_diagnostics`
does (action-error separation and hit share on the held-out demonstration states, episode bootstrap).

    python tools/conditioning_experiment.py --profile paper --name lr3e-4 --set models.train.lr=3e-4
    python tools/conditioning_experiment.py --profile paper --name cfg \
        --set models.policy.condition_dropout=0.1 --guidance 1 2 3

Every `--set PATH=VALUE` (VALUE read as YAML) changes one profile value; the changed profile is validated like
a profile file. Prints `name: value unit` lines (separation with its interval, hit share, the training's CPU
minutes, the CPU) and appends one row per guidance weight to `--log` (default
docs/experiments/conditioning.csv), which docs/CONDITIONING.md reads. The stored demonstrations must be the
ones the changed profile would collect; a variant that changes what they depend on (`data`, `world`,
`horizons`, `experts`, `floorplans`: e.g. more or shorter worlds) needs `--collect`, which records them anew
with the changed params (their CPU minutes are logged too).

`--closed-loop N` also runs the variant's DDPM-Explore / DDPM-Reacq / DDPM-Track rows and the matching
k-rule rows on the first N paired evaluation episodes of the training plans, exactly as the pipeline's
evaluation assets do (same seeds, sampler and steps), and appends each expert's imitation gap
NLL(DDPM-k) - NLL(k-rule), with its paired bootstrap interval, to `--closed-loop-log`
(default docs/experiments/conditioning_closed_loop.csv).
"""

from __future__ import annotations

import argparse
import csv
import fcntl
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from components.artifacts import load_artifact, read_manifest, save_artifact  # noqa: E402
from components.data.collect import collect_demonstrations  # noqa: E402
from components.data.dataset import CF_ACTIONS, training_samples  # noqa: E402
from components.evaluation.deciders import Models, make_decider  # noqa: E402
from components.evaluation.policy_fidelity import (  # noqa: E402
    action_errors,
    counterfactual_errors,
    counterfactual_probe_rows,
    counterfactual_separation,
    exact_imitator_errors,
    probe_rows,
    separation,
)
from components.evaluation.registry import by_name, table_i  # noqa: E402
from components.evaluation.rollout import MethodEvaluation, RolloutSetting, evaluate_method  # noqa: E402
from components.models.checkpoint import PolicyCheckpoint  # noqa: E402
from components.models.train import train_policy  # noqa: E402
from components.reports.fidelity import evaluation_episodes  # noqa: E402
from components.reports.machine import cpu_model  # noqa: E402
from components.reports.policy_report import imitation_gaps  # noqa: E402
from components.reports.stats import pair_episodes, paired_bootstrap_ci  # noqa: E402
from components.world.plan_set import load_plan_set  # noqa: E402
from params import Profile, load_profile, profile_path  # noqa: E402

DEMONSTRATION_SECTIONS = ("data", "world", "horizons", "experts", "floorplans")
"""What the stored demonstrations depend on: a variant changes them only with --collect."""
CF_LOG_COLUMNS = (
    "cf_separation", "cf_separation_lo", "cf_separation_hi", "cf_hit_share", "cf_hit_share_lo",
    "cf_hit_share_hi", "cf_states", "cf_exact_separation",
)  # fmt: skip
"""The counterfactual scores' columns, empty for demonstrations without counterfactual actions."""
LOG_COLUMNS = (
    "date", "name", "changes", "guidance", "steps", "collect_cpu_min", "train_cpu_min", "separation",
    "separation_lo", "separation_hi", "hit_share", "hit_share_lo", "hit_share_hi", "diag_error", "states",
    "cpu", *CF_LOG_COLUMNS,
)  # fmt: skip


SCORE_KEYS = ("separation", "separation_lo", "separation_hi", "hit_share", "hit_share_lo", "hit_share_hi")
"""The scores of `separation` and `counterfactual_separation` the log keeps."""
CLOSED_LOOP_COLUMNS = (
    "date", "name", "changes", "steps", "expert", "episodes", "nll_learned", "nll_rule", "gap", "gap_lo",
    "gap_hi", "eval_cpu_min", "cpu", "against", "nll_against", "vs_against", "vs_against_lo", "vs_against_hi",
)  # fmt: skip
IMITATION_ROWS = {"explore": ("DDPM-Explore", "Explore-rule"), "reacquire": ("DDPM-Reacq", "Reacq-rule"),
                  "track": ("DDPM-Track", "Track-rule")}  # fmt: skip
"""Expert -> (its expert-conditioned learned row, its rule row) of Table I."""
RULE_ROWS = tuple(rule for _, rule in IMITATION_ROWS.values())


def closed_loop_runs(
    policy, p: Profile, episodes: int, names: tuple[str, ...]
) -> dict[str, MethodEvaluation]:
    """The registry's rows `names` on the first `episodes` paired episodes of the training plans, run as the
    evaluation assets run them (`evaluate_method`); the learned rows execute `policy`."""
    plans = load_plan_set(p.floorplans).plans
    specs = by_name(table_i())
    runs = {}
    for name in names:
        spec = specs[name].bind(p.evaluation)
        learned = spec.execution == "learned"
        decider = make_decider(spec, Models(conditioned=policy), p.models.diffusion if learned else None)
        setting = RolloutSetting(p.world, p.horizons, None if learned else p.experts)
        runs[name] = evaluate_method(
            name, decider, spec.execution, plans, setting, p.evaluation, episodes=episodes
        )
    return runs


def closed_loop_gaps(
    policy, p: Profile, episodes: int, rule_runs: dict[str, MethodEvaluation] | None = None
) -> tuple[pd.DataFrame, dict]:
    """Each expert's imitation gap on the first `episodes` paired episodes of the training plans: the
    registry's DDPM-k and k-rule rows (`closed_loop_runs`; the k-rule rows are taken from `rule_runs` when
    given, so a learning curve runs them once). Returns the gaps and, per expert, the DDPM-k evaluation."""
    if rule_runs is None:
        rule_runs = closed_loop_runs(policy, p, episodes, RULE_ROWS)
    learned_runs = closed_loop_runs(policy, p, episodes, tuple(ddpm for ddpm, _ in IMITATION_ROWS.values()))
    pairs = {expert: (learned_runs[ddpm], rule_runs[rule]) for expert, (ddpm, rule) in IMITATION_ROWS.items()}
    gaps = imitation_gaps(
        pairs, p.horizons.T_act, p.evaluation.bootstrap_samples, p.evaluation.bootstrap_seed
    )
    return gaps, {expert: pairs[expert][0] for expert in IMITATION_ROWS}


def training_branched_rows(demos, heldout: int, n: int) -> np.ndarray:
    """About n evenly spaced branched rows of the selectors' training episodes that start a full sample."""
    rows = demos.branched_sample_rows(heldout, held_out=False)
    return rows[:: max(1, len(rows) // n)]


def changed_profile(profile: Profile, changes: list[str], collect: bool = False) -> Profile:
    """`profile` with every `PATH=VALUE` applied (VALUE as YAML), validated as a whole; a path the stored
    demonstrations depend on is refused unless they are collected anew (`collect`)."""
    raw = profile.model_dump(mode="json")
    for change in changes:
        path, sep, value = change.partition("=")
        if not sep or not path:
            raise SystemExit(f"--set needs PATH=VALUE, got {change!r}")
        keys = path.split(".")
        if keys[0] in DEMONSTRATION_SECTIONS and not collect:
            raise SystemExit(
                f"--set {path}: the stored demonstrations depend on {keys[0]!r}; pass --collect to record "
                "them anew with the changed params"
            )
        node = raw
        for key in keys[:-1]:
            if not isinstance(node, dict) or key not in node:
                raise SystemExit(f"--set {path}: no params section {key!r}")
            node = node[key]
        if keys[-1] not in node:
            raise SystemExit(f"--set {path}: no parameter {keys[-1]!r}")
        node[keys[-1]] = yaml.safe_load(value)
    return Profile.model_validate(raw)


def append_rows(log: Path, rows: list[dict], columns: tuple[str, ...] = LOG_COLUMNS) -> None:
    """Append rows to the CSV log under an exclusive lock, with the header if the file is empty.

    The rows are computed before the file is opened and the emptiness test is made under the lock, so two
    experiments that finish at once append whole rows after one header (a log shared by concurrent runs).
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a+", newline="") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            writer = csv.DictWriter(fh, fieldnames=columns)
            if fh.seek(0, 2) == 0:
                writer.writeheader()
            else:
                fh.seek(0)
                header = next(csv.reader(fh), [])
                fh.seek(0, 2)
                if tuple(header) != columns:
                    raise SystemExit(f"{log}: its header is not this tool's columns {list(columns)}")
            writer.writerows(rows)
            fh.flush()
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper")
    parser.add_argument("--store", type=Path, default=None, help="default: assets_store/<profile>")
    parser.add_argument("--name", required=True, help="the variant's name in the log")
    parser.add_argument("--set", dest="changes", action="append", default=[], metavar="PATH=VALUE")
    parser.add_argument("--guidance", type=float, nargs="+", default=[1.0])
    parser.add_argument("--log", type=Path, default=ROOT / "docs" / "experiments" / "conditioning.csv")
    parser.add_argument("--collect", action="store_true", help="record the demonstrations anew (slow)")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (default 1, as a pipeline step)"
    )
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="score the checkpoint in this asset folder (<store>/diffusion_checkpoint) instead of training",
    )
    parser.add_argument("--training-states", type=int, default=0, metavar="N",
                        help="also score the counterfactual separation on ~N trained-on states")  # fmt: skip
    parser.add_argument("--against", type=Path, default=None,
                        help="with --closed-loop: pair each DDPM-k row with this store's")  # fmt: skip
    parser.add_argument("--save", type=Path, default=None, help="keep the trained checkpoint in this folder")
    parser.add_argument("--closed-loop", type=int, default=0, metavar="N",
                        help="also run DDPM-k and k-rule on N paired episodes (0: not)")  # fmt: skip
    parser.add_argument(
        "--closed-loop-log", type=Path, default=ROOT / "docs" / "experiments" / "conditioning_closed_loop.csv"
    )
    args = parser.parse_args(argv)
    if args.threads < 1:
        raise SystemExit(f"--threads must be >= 1, got {args.threads}")
    if args.closed_loop < 0 or args.closed_loop == 1:
        raise SystemExit(f"--closed-loop needs 0 or >= 2 paired episodes, got {args.closed_loop}")
    # One thread by default, like a materialized step: torch would take every core, and two experiments side
    # by side would then oversubscribe them and time each other's minutes.
    torch.set_num_threads(args.threads)

    base = load_profile(profile_path(args.profile))
    p = changed_profile(base, args.changes, args.collect)
    collect_cpu = 0.0
    if args.collect:
        cpu0 = time.process_time()
        plans = load_plan_set(p.floorplans).plans
        demos = collect_demonstrations(plans, p.world, p.horizons, p.experts, p.data)
        collect_cpu = (time.process_time() - cpu0) / 60
    else:
        store = args.store or ROOT / "assets_store" / base.name
        folder = store / "expert_demonstrations"
        demos = load_artifact(folder, expected_kind="demonstrations")
        stored = read_manifest(folder).get("params", {})
        dumped = p.model_dump(mode="json")
        differ = sorted(section for section, values in stored.items() if dumped.get(section) != values)
        if differ:
            raise SystemExit(f"{folder}: stored with other {differ} params than profile {base.name!r}")

    cpu0, wall0 = time.process_time(), time.perf_counter()
    if args.checkpoint is not None:  # score a checkpoint trained elsewhere (the pipeline's, say)
        checkpoint = load_artifact(args.checkpoint, expected_kind=PolicyCheckpoint.KIND)
        train_cpu = 0.0
    else:
        samples = training_samples(
            demos, True, p.models.train.counterfactual_repeats, p.selectors.heldout_episodes
        )
        print(f"training_samples_{args.name}: {samples.n_demonstration} demonstration + "
              f"{len(samples) - samples.n_demonstration} counterfactual")  # fmt: skip
        result = train_policy(samples, p.models, p.horizons, p.world.robot, conditioned=True)
        train_cpu = (time.process_time() - cpu0) / 60
        checkpoint = PolicyCheckpoint.from_training(result)
    if args.save is not None:  # the variant's checkpoint, in the store layout (load_artifact reads it)
        save_artifact(checkpoint, args.save, {"params": {"changes": args.changes}})
    e, d = p.evaluation, p.models.diffusion
    rows = probe_rows(demos, p.selectors.heldout_episodes, e.policy_diagnostics_every)
    # the counterfactual scores need demonstrations collected with counterfactual actions
    cf_rows = (
        counterfactual_probe_rows(demos, p.selectors.heldout_episodes) if CF_ACTIONS in demos.arrays else None
    )
    K = len(demos.meta["experts"])
    cpu = cpu_model()
    final = p.models.train.steps
    # every EMA snapshot kept along training (`models.train.snapshot_steps`), then the final weights: a
    # learning curve, each point scored (and, with --closed-loop, run) as the final checkpoint is
    points = [*checkpoint.snapshot_steps, final]
    rule_runs = None
    for steps in points:
        policy = checkpoint.policy if steps == final else checkpoint.snapshot(steps)
        label = args.name if steps == final else f"{args.name}_step{steps}"
        rows_out = []
        for w in args.guidance:
            errs = action_errors(policy, demos, rows, e.policy_diagnostics_samples, e.seed, d.sampler,
                                 d.ddim_steps, guidance=w)  # fmt: skip
            s = separation(errs, K, e.bootstrap_samples, e.bootstrap_seed)
            diag = float(errs.errors[range(len(errs.errors)), errs.expert].mean())
            tag = f"{label}_w{w:g}"
            print(
                f"separation_{tag}: {s['separation']:+.4f} "
                f"[{s['separation_lo']:+.4f}, {s['separation_hi']:+.4f}]"
            )
            print(f"hit_share_{tag}: {s['hit_share']:.3f} (chance {s['chance']:.3f})")
            cf = dict.fromkeys(CF_LOG_COLUMNS, "")
            if cf_rows is not None:
                cf_errs = counterfactual_errors(policy, demos, cf_rows, e.policy_diagnostics_samples, e.seed,
                                                d.sampler, d.ddim_steps, guidance=w)  # fmt: skip
                episode = demos.steps["episode"].to_numpy()[cf_rows]
                c = counterfactual_separation(cf_errs, episode, e.bootstrap_samples, e.bootstrap_seed)
                print(
                    f"cf_separation_{tag}: {c['separation']:+.4f} [{c['separation_lo']:+.4f}, "
                    f"{c['separation_hi']:+.4f}] over {c['states']} branched states"
                )
                print(f"cf_hit_share_{tag}: {c['hit_share']:.3f} (chance {c['chance']:.3f})")
                cf = {f"cf_{k}": round(float(c[k]), 4) for k in SCORE_KEYS}
                cf["cf_states"] = int(c["states"])  # fmt: skip
                exact = counterfactual_separation(
                    exact_imitator_errors(demos, cf_rows, p.world.robot), episode, 1, 0
                )
                cf["cf_exact_separation"] = round(float(exact["separation"]), 4)
                print(f"cf_separation_of_an_exact_imitator: {exact['separation']:+.4f}")
                if args.training_states:
                    # the same score on branched states the policy trained on (their counterfactual samples
                    # too, when the variant has them): does it fit what it was shown?
                    seen = training_branched_rows(demos, p.selectors.heldout_episodes, args.training_states)
                    seen_errs = counterfactual_errors(
                        policy, demos, seen, e.policy_diagnostics_samples, e.seed, d.sampler, d.ddim_steps,
                        guidance=w,
                    )  # fmt: skip
                    seen_episode = demos.steps["episode"].to_numpy()[seen]
                    t = counterfactual_separation(
                        seen_errs, seen_episode, e.bootstrap_samples, e.bootstrap_seed
                    )
                    x = counterfactual_separation(
                        exact_imitator_errors(demos, seen, p.world.robot), seen_episode, 1, 0
                    )
                    interval = (
                        f"{t['separation']:+.4f} [{t['separation_lo']:+.4f}, {t['separation_hi']:+.4f}]"
                    )
                    print(
                        f"cf_separation_training_states_{tag}: {interval} over {t['states']} states "
                        f"(exact imitator {x['separation']:+.4f})"
                    )
            rows_out.append(
                {
                    "date": datetime.now(UTC).date().isoformat(),
                    "name": args.name,
                    "changes": " ".join(args.changes),
                    "guidance": w,
                    "steps": steps,
                    "collect_cpu_min": round(collect_cpu, 1),
                    "train_cpu_min": round(train_cpu, 1),
                    **{k: round(float(s[k]), 4) for k in SCORE_KEYS},
                    "diag_error": round(diag, 4),
                    "states": int(s["states"]),
                    "cpu": cpu,
                    **cf,
                }
            )
        append_rows(args.log, rows_out)
        if args.closed_loop:
            if rule_runs is None:  # the k-rule rows do not depend on the policy: run once for the whole curve
                rule_runs = closed_loop_runs(policy, p, args.closed_loop, RULE_ROWS)
            cpu0 = time.process_time()  # eval_cpu_min: the DDPM-k rows of this point
            gaps, learned_runs = closed_loop_gaps(policy, p, args.closed_loop, rule_runs)
            eval_cpu = (time.process_time() - cpu0) / 60
            loop_rows = []
            for _, g in gaps.iterrows():
                interval = f"{g['gap']:+.3f} [{g['gap_lo']:+.3f}, {g['gap_hi']:+.3f}] nats"
                rows_nll = f"{g['learned']} {g['nll_learned']:.3f}, {g['rule']} {g['nll_rule']:.3f}"
                print(f"imitation_gap_{label}_{g['expert']}: {interval} ({rows_nll}, {g['n_paired']} paired)")
                loop_rows.append(
                    {
                        "date": datetime.now(UTC).date().isoformat(),
                        "name": args.name,
                        "changes": " ".join(args.changes),
                        "steps": steps,
                        "expert": g["expert"],
                        "episodes": int(g["n_paired"]),
                        **{
                            k: round(float(g[k]), 4)
                            for k in ("nll_learned", "nll_rule", "gap", "gap_lo", "gap_hi")
                        },
                        "eval_cpu_min": round(eval_cpu, 1),
                        "cpu": cpu,
                    }  # fmt: skip
                )
                if args.against is not None:
                    # the same DDPM-k row of another store (the pipeline's checkpoint), paired by episode seed
                    asset = by_name(table_i())[IMITATION_ROWS[g["expert"]][0]].asset_name
                    other = load_artifact(args.against / asset, expected_kind=MethodEvaluation.KIND)
                    nll = pair_episodes(
                        {"variant": evaluation_episodes(learned_runs[g["expert"]], p.horizons.T_act),
                         "against": evaluation_episodes(other, p.horizons.T_act)}, "nll")  # fmt: skip
                    diff, lo, hi = paired_bootstrap_ci(
                        nll["variant"].to_numpy(), nll["against"].to_numpy(), p.evaluation.bootstrap_samples,
                        np.random.default_rng(p.evaluation.bootstrap_seed),
                    )  # fmt: skip
                    print(f"vs_against_{label}_{g['expert']}: {diff:+.3f} [{lo:+.3f}, {hi:+.3f}] nats "
                          f"({len(nll)} paired, {asset} of {args.against})")  # fmt: skip
                    loop_rows[-1] |= {
                        "against": str(args.against / asset),
                        "nll_against": round(float(nll["against"].mean()), 4),
                        "vs_against": round(diff, 4),
                        "vs_against_lo": round(lo, 4),
                        "vs_against_hi": round(hi, 4),
                    }
            append_rows(args.closed_loop_log, loop_rows, CLOSED_LOOP_COLUMNS)
    print(f"train_cpu_{args.name}: {train_cpu:.1f} min")
    print(f"train_wall_{args.name}: {(time.perf_counter() - wall0) / 60:.1f} min")
    print(f"machine: {cpu}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
