"""Write one Markdown file with every table and the figure caption of a materialized profile.

    MATT_PROFILE=paper python -m pipeline.export_results            # -> results/paper_profile.md
    python -m pipeline.export_results --out somewhere.md --notes my_notes.md
    python -m pipeline.export_results --both-worlds results/paper_profile.md results/paper_v1_profile.md
                                                     # -> results/claims_both_worlds.md

`--partial` exports a run that materialized only part of the graph (e.g. the rule-execution block alone): a
section whose asset is not in the store is listed as missing instead of stopping the export, and when the
`claims` assets are not there, the claims whose rows are all in the store are decided on them by the same
code the assets run (`components.reports.claims.claims_table`), under a heading that says so.

`--both-worlds` reads two exports back (the world the paper's text describes, then MATT-Diff v1's) and writes
the claims of both side by side (`components/reports/worlds.py`); it needs no store.

The file holds what the assets hold: the claims C1-C6 (and on the held-out plans, when the profile has
them), Tables I-IV (ours, the paper's numbers beside them, the paired-bootstrap intervals, Table IV with its
device), the world fidelity table (how the rule-based rows behave, beside MATT-Diff v1's logs), Table I on
the held-out plans, the selector diagnostics, Fig. 1's caption, and the stage timings
that each asset's manifest recorded (`started_at`, `wall_s`, `cpu_s`: pipeline/assets/common.py), with the
machine named; when `--notes` is given, a reader's commentary after them. Nothing is recomputed: an asset
that was never materialized is an error naming it.
"""

from __future__ import annotations

import argparse
import io
import sys
from collections.abc import Mapping
from datetime import datetime, timedelta
from pathlib import Path

import pandas as pd

from components.artifacts import CURRENT, load_artifact, read_manifest
from components.reports.claims import claims_table
from components.reports.records import RECORDS
from params import PROJECT_ROOT


def _titled(*assets: str) -> tuple[tuple[str, str], ...]:
    """(asset, section title) of each asset, the title from its record (components/reports/records.py)."""
    return tuple((a, RECORDS[a].title) for a in assets)


TABLES = _titled(
    "table_i",
    "table_ii",
    "table_iii",
    "table_iv",
    "world_fidelity",
    "policy_diagnostics",
    "rule_selector_diagnostics",
    "oracle_state_diagnostics",
    "online_vbll_curve",
    "online_vbll_cf_curve",
)
(CLAIMS,) = _titled("claims")
HELDOUT = _titled(
    "claims_heldout",
    "table_i_heldout",
    "rule_selector_diagnostics_heldout",
    "oracle_state_diagnostics_heldout",
)
DIAGNOSTICS = "selector_diagnostics"
ABLATION = ("mechanism_ablation", "C1 with each MATT-Diff v1 mechanism switched off (ours)")
"""The mechanism ablation's section, in a profile that builds it (`pipeline/assets/ablation.py`)."""


def _rendered(store: Path, key: str, title: str) -> list[str]:
    table = load_artifact(store / key, expected_kind="rendered_table")
    version = read_manifest(store / key).get("code_version")
    parts = [f"## {title}", "", f"(asset `{key}`, code version `{version}`)", "", table.markdown, ""]
    for name, body in table.extras.items():
        parts += [f"**{name}**", "", body, ""]
    return parts


def materialized(store: Path, key: str) -> bool:
    """Whether `key` has a current version under `store`."""
    return (store / key / CURRENT).exists()


PARTIAL_CLAIMS = (
    "decided by `claims_table` on the evaluations of a partial run; the claims asset was not materialized"
)
"""What the heading of claims decided by the export itself says (`--partial`)."""


def partial_claims(store: Path, key: str, title: str, evaluation, setting: str) -> list[str]:
    """The claims section of `key` ('claims' or 'claims_heldout') decided on the evaluation assets in `store`
    for that stage (held-out ones end in '_heldout'): every claim whose rows are all there (`claims_table`),
    and the oracle gap when Oracle-rule and the fixed rule rows are there (`oracle_gap`).

    Args:
        evaluation: the profile's evaluation params (lambdas, bootstrap samples and seed, oracle horizon).
    """
    from components.evaluation.registry import oracle_rule
    from components.evaluation.rollout import MethodEvaluation
    from components.reports.stats import FIXED_RULE_ROWS, oracle_gap
    from pipeline.assets.tables import ORACLE_GAP

    heldout = key.endswith("_heldout")
    results = {}
    for folder in sorted(p for p in store.iterdir() if materialized(store, p.name)):
        if folder.name.startswith("eval_") and folder.name.endswith("_heldout") == heldout:
            if read_manifest(folder).get("kind") == MethodEvaluation.KIND:
                ev = load_artifact(folder, expected_kind=MethodEvaluation.KIND)
                results[ev.method] = ev.episodes
    if not results:
        return [
            f"## {title}",
            "",
            f"(no evaluation of this stage in the store: `{key}` cannot be decided)",
            "",
        ]
    e = evaluation
    table, _ = claims_table(results, e.lambdas, e.bootstrap_samples, e.bootstrap_seed, setting)
    rows = ", ".join(sorted(results))
    parts = [f"## {title}", "", f"({PARTIAL_CLAIMS}; rows: {rows})", "", table.markdown, ""]
    extras = dict(table.extras)
    # The oracle gap is Table I's extra; a partial run without that table still has its rows.
    oracle = oracle_rule().name
    if {oracle, *FIXED_RULE_ROWS} <= set(results):
        extras[ORACLE_GAP] = oracle_gap(
            results, oracle, e.oracle_horizon, e.bootstrap_samples, e.bootstrap_seed
        )
    for name, body in extras.items():
        parts += [f"**{name}**", "", body, ""]
    return parts


def machine(store: Path) -> str | None:
    """The device Table IV was measured on (its CSV's `device` column), or None if it names none."""
    csv = load_artifact(store / "table_iv", expected_kind="rendered_table").csv
    frame = pd.read_csv(io.StringIO(csv))
    return str(frame["device"].iloc[0]) if "device" in frame.columns and len(frame) else None


def stage_timings(store: Path, stages: Mapping[str, str]) -> pd.DataFrame:
    """Per stage: assets, first start and last finish (UTC), the span between them, and the sums of the
    asset bodies' wall and CPU minutes, from the manifests of the current versions; stages in the order
    they started.

    Args:
        stages: asset key -> stage label.

    Raises:
        ValueError: if a manifest lacks the timing fields (an asset written before they were recorded).
    """
    rows = []
    for key, stage in stages.items():
        m = read_manifest(store / key)
        if not {"started_at", "wall_s", "cpu_s"} <= set(m):
            raise ValueError(f"{store / key}: the manifest records no timing; materialize {key} again")
        start = datetime.fromisoformat(m["started_at"])
        end = start + timedelta(seconds=float(m["wall_s"]))
        rows.append({"stage": stage, "start": start, "end": end, "wall": m["wall_s"], "cpu": m["cpu_s"]})
    frame = pd.DataFrame(rows)
    g = frame.groupby("stage", sort=False)
    order = list(g["start"].min().sort_values(kind="stable").index)
    out = pd.DataFrame(
        {
            "assets": g.size(),
            "first start (UTC)": g["start"].min().dt.strftime("%H:%M:%S"),
            "last finish (UTC)": g["end"].max().dt.strftime("%H:%M:%S"),
            "span, min": ((g["end"].max() - g["start"].min()).dt.total_seconds() / 60).round(1),
            "body wall, min": (g["wall"].sum() / 60).round(1),
            "body CPU, min": (g["cpu"].sum() / 60).round(1),
        }
    ).loc[order]
    total = {
        "assets": len(frame),
        "first start (UTC)": frame["start"].min().strftime("%H:%M:%S"),
        "last finish (UTC)": frame["end"].max().strftime("%H:%M:%S"),
        "span, min": round((frame["end"].max() - frame["start"].min()).total_seconds() / 60, 1),
        "body wall, min": round(frame["wall"].sum() / 60, 1),
        "body CPU, min": round(frame["cpu"].sum() / 60, 1),
    }
    return pd.concat([out, pd.DataFrame([total], index=["whole graph"])]).rename_axis("stage")


def runs_of(store: Path, stages: Mapping[str, str]) -> list[dict[str, str]]:
    """`stages` split by the Dagster run that made each asset's current version (its manifest's `run_id`):
    the run with the most assets first, then the others by their first start."""
    by_run: dict[str, dict[str, str]] = {}
    first: dict[str, str] = {}
    for key, stage in stages.items():
        m = read_manifest(store / key)
        run = str(m.get("run_id", "?"))
        by_run.setdefault(run, {})[key] = stage
        first[run] = min(first.get(run, m.get("started_at", "")), m.get("started_at", ""))
    main = min(by_run, key=lambda r: (-len(by_run[r]), first[r]))  # ties: the earlier run
    rest = sorted((r for r in by_run if r != main), key=lambda r: first[r])
    return [by_run[main], *(by_run[r] for r in rest)]


PICTURES = {"fig1": ("figure_1", "figure.png"), "calibration": (DIAGNOSTICS, "calibration.png")}
"""Picture name -> (asset, file in its current version) that the document shows."""


def pictures(store: Path, partial: bool = False) -> dict[str, bytes]:
    """The PNG bytes of every picture of `PICTURES`, read from the store (`partial`: of those whose asset
    was materialized)."""
    out = {}
    for name, (key, file) in PICTURES.items():
        path = store / key / "current" / file
        if partial and not materialized(store, key):
            continue
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no {file} in the current version of {key}; materialize {key}")
        out[name] = path.read_bytes()
    return out


def export(
    store: Path,
    profile_name: str,
    notes: str | None = None,
    heldout: bool = False,
    stages: Mapping[str, str] | None = None,
    picture_files: Mapping[str, str] | None = None,
    ablation: bool = False,
    apart: tuple[str, ...] = (),
    by_run: bool = False,
    partial=None,
) -> str:
    """The Markdown document for the assets under `store`.

    Args:
        heldout: the profile evaluates held-out plans: include their claims, Table I and the rule-execution
            selectors' diagnostics.
        ablation: the profile builds `mechanism_ablation`: include it after the tables.
        stages: asset key -> stage label for the stage timings (none when None).
        picture_files: picture name (`PICTURES`) -> file name beside the document to show it from; None
            names the files in the store instead.
        apart: stage labels materialized in a run of their own (e.g. 'ablation'): timed in a table of their
            own after the graph's, so the graph's span is not stretched to the other run.
        by_run: time the assets of each Dagster run (the manifests' `run_id`) in a table of their own, the
            run that made the most assets first (the graph's), then the others in the order they started.
        partial: the profile's evaluation params to export a partial run with (`--partial`): sections whose
            asset is missing are named in a list at the end, the claims are decided here when their assets
            are missing (`partial_claims`), the timings cover what was materialized; None: every asset must
            be there.
    """
    missing: list[str] = []

    def section(key: str, title: str) -> list[str]:
        if partial is None or materialized(store, key):
            return _rendered(store, key, title)
        if key.startswith("claims"):
            setting = "held-out plans" if key.endswith("_heldout") else "training plans"
            return partial_claims(store, key, title, partial, setting)
        missing.append(key)
        return []

    def picture(name: str, alt: str) -> str:
        key, file = PICTURES[name]
        if picture_files is None:
            return f"The PNG is `{store / key / 'current' / file}`."
        return f"![{alt}]({picture_files[name]})"

    parts = [f"# Results of the `{profile_name}` profile", ""]
    if partial is not None:
        parts += [
            "A partial run: only part of the graph was materialized (the end lists what is left out).",
            "",
        ]
    device = machine(store) if partial is None or materialized(store, "table_iv") else None
    if device:
        parts += [f"Machine: {device} (Table IV's device; every asset of the run materialized there).", ""]
    parts += section(*CLAIMS)
    if heldout:
        parts += section(*HELDOUT[0])
    for key, title in TABLES:
        parts += section(key, title)
    if ablation:
        parts += section(*ABLATION)
    if heldout:
        for key, title in HELDOUT[1:]:
            parts += section(key, title)
    if partial is None or materialized(store, DIAGNOSTICS):
        diag = load_artifact(store / DIAGNOSTICS, expected_kind="selector_diagnostics")
        version = read_manifest(store / DIAGNOSTICS).get("code_version")
        parts += [
            f"## {RECORDS[DIAGNOSTICS].title}",
            "",
            f"(asset `{DIAGNOSTICS}`, code version `{version}`; the legend under the table names each "
            "column)",
            "",
            diag.to_markdown(),
            picture("calibration", "Calibration: central predictive interval against observed coverage"),
            "",
        ]
    else:
        missing.append(DIAGNOSTICS)
    if partial is None or materialized(store, "figure_1"):
        figure = load_artifact(store / "figure_1", expected_kind="figure")
        parts += [
            f"## {RECORDS['figure_1'].title}",
            "",
            figure.caption,
            "",
            picture("fig1", "Fig. 1: trajectories of one paired episode"),
            "",
        ]
    else:
        missing.append("figure_1")
    if stages and partial is not None:
        stages = {k: v for k, v in stages.items() if materialized(store, k)}
    if stages:
        unknown = sorted(set(apart) - set(stages.values()))  # not `missing`: that lists the absent sections
        if unknown:
            raise ValueError(f"--apart names stages the graph does not have: {unknown}")
        graph = {k: v for k, v in stages.items() if v not in apart}
        runs = runs_of(store, graph) if by_run else [graph]
        parts += [
            "## Stage timings",
            "",
            "From each asset's manifest: when its body started and its wall and CPU time (its own process; "
            "two assets run at a time). The span runs from a stage's first start to its last finish; stages "
            "overlap, so the spans do not add up to the whole graph's.",
            "",
            stage_timings(store, runs[0]).to_markdown(),
            "",
        ]
        for own in runs[1:]:
            run = read_manifest(store / next(iter(own))).get("run_id", "?")
            parts += [
                f"## Stage timings: a later run ({len(own)} assets, Dagster run {run[:8]})",
                "",
                stage_timings(store, own).to_markdown(),
                "",
            ]
        for label in apart:
            own = {k: v for k, v in stages.items() if v == label}
            parts += [
                f"## Stage timings: {label}, materialized in a run of its own",
                "",
                stage_timings(store, own).to_markdown(),
                "",
            ]
    if missing:
        names = ", ".join(f"`{m}`" for m in missing)
        parts += ["## Not materialized in this partial run", "", f"Sections left out: {names}.", ""]
    if notes:
        parts += [notes.strip(), ""]
    return "\n".join(parts)


def stage_labels(defs, profile) -> dict[str, str]:
    """Asset key -> stage label of `profile`'s graph `defs`: the asset's group in words, the models group
    split into training and encoder features, evaluations split by plans (training map or held-out) and
    execution (rule-based, learned, Oracle-rule)."""
    from components.evaluation.registry import all_methods, table_i_heldout
    from pipeline.assets.evaluations import HELDOUT_SUFFIX

    specs = {s.asset_name: s for s in all_methods(profile.evaluation)}
    specs |= {s.asset_name + HELDOUT_SUFFIX: s for s in table_i_heldout()}
    graph = defs.resolve_asset_graph()
    names = {"world": "floor plans", "data": "demonstrations", "selectors": "selector heads"}
    names |= {"heldout": "held-out tables", "tables": "tables"}
    labels = {}
    for key in graph.toposorted_asset_keys:
        name = key.to_user_string()
        group = graph.get(key).group_name
        if group == "models":
            group = "training" if name.endswith("_checkpoint") else "encoder features"
        elif name.endswith("_diagnostics"):
            group = name.replace("_", " ")  # selector, rule selector and policy diagnostics
        elif name.endswith("_diagnostics" + HELDOUT_SUFFIX):
            group = name.removesuffix(HELDOUT_SUFFIX).replace("_", " ") + ", held-out plans"
        elif name.startswith("online_vbll"):
            group = "online VBLL"  # its deployment rounds and learning curve
        else:
            group = names.get(group, group)
        spec = specs.get(name)
        if spec is not None:
            kind = (
                "Oracle-rule"
                if spec.chooser == "oracle"
                else {"rule": "rule-based"}.get(spec.execution, "learned")
            )
            group = f"{'held-out' if name.endswith(HELDOUT_SUFFIX) else 'training-map'} evaluation, {kind}"
        labels[name] = group
    return labels


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="default: results/<profile>_profile.md")
    parser.add_argument("--notes", type=Path, default=None, help="Markdown appended after the tables")
    parser.add_argument(
        "--apart",
        action="append",
        default=[],
        metavar="STAGE",
        help="a stage materialized in a run of its own (e.g. ablation): timed in its own table",
    )
    parser.add_argument(
        "--by-run",
        action="store_true",
        help="time the assets of each Dagster run in a table of their own (the graph's run first)",
    )
    parser.add_argument(
        "--partial",
        action="store_true",
        help="export a run that materialized part of the graph: missing sections are listed, not an error, "
        "and missing claims are decided on the evaluations in the store",
    )
    parser.add_argument(
        "--both-worlds",
        nargs=2,
        type=Path,
        metavar=("DESCRIBED_MD", "V1_MD"),
        help="two exports (as described, MATT-Diff v1): write their claims side by side "
        "(default --out results/claims_both_worlds.md)",
    )
    args = parser.parse_args(argv)
    if args.both_worlds:
        return _both_worlds(args.both_worlds, args.out or PROJECT_ROOT / "results" / "claims_both_worlds.md")
    from pipeline.assets import ablation
    from pipeline.assets.evaluations import has_heldout
    from pipeline.definitions import PROFILE, STORE, defs

    out = args.out or PROJECT_ROOT / "results" / f"{PROFILE.name}_profile.md"
    notes = args.notes.read_text() if args.notes else None
    files = {name: f"{out.stem}_{name}.png" for name in PICTURES}
    stages = stage_labels(defs, PROFILE)
    text = export(
        STORE,
        PROFILE.name,
        notes,
        has_heldout(PROFILE),
        stages,
        picture_files=files,
        ablation=bool(ablation.build(PROFILE)),
        apart=tuple(args.apart),
        by_run=args.by_run,
        partial=PROFILE.evaluation if args.partial else None,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    # Every file is written to a temporary name first and renamed, the document last.
    written = pictures(STORE, args.partial)  # a partial run may lack some: name only those written
    for name, data in written.items():
        tmp = out.parent / (files[name] + ".tmp")
        tmp.write_bytes(data)
        tmp.replace(out.parent / files[name])
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(out)
    print(f"wrote {out}" + "".join(f", {files[name]}" for name in written))
    return 0


def _both_worlds(exports: list[Path], out: Path) -> int:
    from components.reports.worlds import claims_worlds_markdown, read_exported_claims

    worlds = {}
    for name, path in zip(("as described", "MATT-Diff v1"), exports, strict=True):
        if not path.is_file():
            raise SystemExit(
                f"{path}: no such export; write it with `MATT_PROFILE=... python -m pipeline.export_results`"
            )
        shown = (
            path.resolve().relative_to(PROJECT_ROOT) if path.resolve().is_relative_to(PROJECT_ROOT) else path
        )
        worlds[name] = read_exported_claims(path.read_text(), str(shown))
    text = claims_worlds_markdown(worlds)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
