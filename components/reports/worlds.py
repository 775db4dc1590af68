"""The paper's claims decided in two worlds: the one the paper's text describes and MATT-Diff v1's.

Each profile's export (`pipeline/export_results.py`, e.g. `results/paper_profile.md` and
`results/paper_v1_profile.md`) holds, per setting (training map; held-out plans), the claims table and the
table of its raw comparisons (id, better, worse, metric, means, diff, ci_lo, ci_hi, n_paired, verdict).
This module reads those two tables back from the exported Markdown (the exports are the one record of a
profile that travels with the repository: a store is made on one machine and stays there) and lays the
claims out as one table, claims x {world} x {setting}, each cell the verdict and the comparisons' paired
bootstrap 95 % intervals. Nothing is recomputed: a verdict is the claims asset's own.

`mechanism_ablation` decides one claim (C1) in each world of an ablation: the v1 world with one mechanism
switched off at a time (`WorldParams.with_switches`), to show which mechanism a verdict depends on.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import pandas as pd

from components.reports.claims import Claim, decide_claims

__all__ = [
    "FULL_WORLD",
    "ExportedClaims",
    "ablation_label",
    "claims_in_worlds",
    "claims_worlds_markdown",
    "mechanism_ablation",
    "mechanism_ablation_markdown",
    "read_exported_claims",
]

SETTINGS = {"map": "training map", "heldout": "held-out plans"}
"""Setting key -> words; the export's claims sections in that order."""

_SECTION = {
    "map": re.compile(r"^## Claims\b(?!.*held-out)"),
    "heldout": re.compile(r"^## Claims on the held-out"),
}
"""The export's section headings of each setting (`RECORDS['claims']`, `RECORDS['claims_heldout']`)."""

_COMPARISONS = re.compile(r"^\*\*(raw )?comparisons\*\*$")
"""The label of the raw comparisons table inside a claims section (older exports: 'comparisons')."""

COMPARISON_COLUMNS = ("id", "better", "worse", "metric", "diff", "ci_lo", "ci_hi", "n_paired", "verdict")
"""Columns a raw comparisons table must have."""


@dataclass(frozen=True)
class ExportedClaims:
    """The claims of one profile's export."""

    source: str
    """The file read."""
    machine: str
    """The export's machine line ('' when it names none)."""
    verdicts: pd.DataFrame
    """One row per (setting, claim): setting, id, verdict."""
    comparisons: pd.DataFrame
    """One row per (setting, comparison): setting plus `COMPARISON_COLUMNS`."""
    versions: dict[str, str]
    """Setting -> the claims asset's code version named in the section."""


def _pipe_table(lines: list[str], start: int, source: str) -> tuple[pd.DataFrame, int]:
    """The Markdown pipe table that begins at or after line `start`, and the index after it."""
    i = start
    while i < len(lines) and not lines[i].startswith("|"):
        i += 1
    if i + 1 >= len(lines):
        raise ValueError(f"{source}: no table after line {start + 1}")
    rows = []
    while i < len(lines) and lines[i].startswith("|"):
        rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
        i += 1
    header, body = rows[0], [r for r in rows[2:]]
    if any(len(r) != len(header) for r in body):
        raise ValueError(f"{source}: a row of the table at line {start + 1} has the wrong number of cells")
    return pd.DataFrame(body, columns=header), i


def read_exported_claims(text: str, source: str) -> ExportedClaims:
    """The claims sections of an exported profile document.

    Args:
        text: the Markdown written by `pipeline.export_results`.
        source: its file name, for messages and the table's sources line.

    Returns:
        The verdicts and raw comparisons of every setting the document has (the training map always).

    Raises:
        ValueError: naming `source`, when the training map's claims section, its raw comparisons table or one
            of their columns is missing.
    """
    lines = text.splitlines()
    machine = next((ln.removeprefix("Machine: ") for ln in lines if ln.startswith("Machine: ")), "")
    machine = machine.split(" (Table IV")[0]
    verdicts, comparisons, versions = [], [], {}
    for setting, heading in _SECTION.items():
        at = next((i for i, ln in enumerate(lines) if heading.match(ln)), None)
        if at is None:
            if setting == "map":
                raise ValueError(f"{source}: no '## Claims' section of the training map")
            continue
        end = next((i for i in range(at + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        version = re.search(r"code version `([^`]+)`", "\n".join(lines[at:end]))
        versions[setting] = version.group(1) if version else ""
        table, after = _pipe_table(lines[:end], at + 1, source)
        if not {"Claim", "Verdict"} <= set(table.columns):
            raise ValueError(
                f"{source}: the claims table of the {SETTINGS[setting]} has no Claim/Verdict column"
            )
        verdicts.append(
            pd.DataFrame(
                {"setting": setting, "id": table["Claim"], "verdict": table["Verdict"].str.strip("*")}
            )
        )
        label = next((i for i in range(after, end) if _COMPARISONS.match(lines[i])), None)
        if label is None:
            raise ValueError(f"{source}: the {SETTINGS[setting]}'s claims have no raw comparisons table")
        raw, _ = _pipe_table(lines[:end], label + 1, source)
        missing = [c for c in COMPARISON_COLUMNS if c not in raw.columns]
        if missing:
            raise ValueError(f"{source}: raw comparisons of the {SETTINGS[setting]} lack columns {missing}")
        raw = raw[list(COMPARISON_COLUMNS)].copy()
        for c in ("diff", "ci_lo", "ci_hi"):
            raw[c] = raw[c].astype(float)
        raw["n_paired"] = raw["n_paired"].astype(int)
        raw.insert(0, "setting", setting)
        comparisons.append(raw)
    return ExportedClaims(
        source,
        machine,
        pd.concat(verdicts, ignore_index=True),
        pd.concat(comparisons, ignore_index=True),
        versions,
    )


def _interval(d: pd.Series) -> str:
    if d["metric"] == "step_ms_mean":  # C6: a relative overhead
        lo, hi = 100 * d["ci_lo"], 100 * d["ci_hi"]
        return f"{d['better']} vs {d['worse']}: {100 * d['diff']:+.1f} % [{lo:+.1f}, {hi:+.1f}]"
    return f"{d['better']} - {d['worse']}: {d['diff']:+.3f} [{d['ci_lo']:+.3f}, {d['ci_hi']:+.3f}]"


def claims_in_worlds(worlds: dict[str, ExportedClaims]) -> pd.DataFrame:
    """One row per claim, one verdict and one intervals column per (world, setting).

    Args:
        worlds: world name (e.g. 'as described', 'MATT-Diff v1') -> its export's claims, in column order.

    Returns:
        Columns `id`, then `<world>, <setting>` (verdict) and `<world>, <setting>: intervals` (the
        comparisons' intervals, '; '-joined) for every setting any world has; '' where a world's export has
        no such claim (the held-out plans decide only Table I's claims).
    """
    ids = dict.fromkeys(i for ex in worlds.values() for i in ex.verdicts["id"])
    out = pd.DataFrame({"id": sorted(ids, key=lambda s: (len(s), s))})
    for setting, words in SETTINGS.items():
        for world, ex in worlds.items():
            v = ex.verdicts[ex.verdicts["setting"] == setting].set_index("id")["verdict"]
            c = ex.comparisons[ex.comparisons["setting"] == setting]
            col = f"{world}, {words}"
            out[col] = out["id"].map(lambda i, v=v: v.get(i, ""))
            out[f"{col}: intervals"] = out["id"].map(
                lambda i, c=c: "; ".join(_interval(d) for _, d in c[c["id"] == i].iterrows())
            )
    return out


def claims_worlds_markdown(worlds: dict[str, ExportedClaims]) -> str:
    """The claims in both worlds as one Markdown document: a verdict grid, then every interval, then the
    sources (file, machine, claims asset code version) of each world."""
    table = claims_in_worlds(worlds)
    verdict_cols = [c for c in table.columns if c != "id" and not c.endswith(": intervals")]
    grid = table[["id", *verdict_cols]].rename(columns={"id": "Claim"})
    lines = [
        "# The paper's claims in two worlds",
        "",
        "Each claim decided in the world the paper's text describes (our default, DESIGN.md sections 3 "
        "and 5) and in MATT-Diff v1's world (the paper's numbers were measured there; DESIGN.md section 5b, "
        "`world.variant.preset: mattdiff_v1`), on the training map and on the held-out plans. A verdict is "
        "the profile's `claims` / `claims_heldout` asset's, from paired bootstrap 95 % intervals; fewer than "
        "10 paired episodes is always unresolved. The held-out plans evaluate Table I's rows only, so C4 "
        "and C5 are decided on the training map alone.",
        "",
        grid.to_markdown(index=False),
        "",
        "## Intervals",
        "",
        "Paired bootstrap 95 % interval of the better method's NLL minus the worse one's (nats; C6: the "
        "relative per-step time overhead), as each export lists them.",
        "",
    ]
    for _, r in table.iterrows():
        lines += [f"**{r['id']}**", ""]
        for col in verdict_cols:
            if r[col]:
                lines.append(f"- {col} (**{r[col]}**): {r[f'{col}: intervals']}")
        lines.append("")
    lines += ["## Sources", ""]
    for world, ex in worlds.items():
        versions = ", ".join(f"{SETTINGS[s]} `{v}`" for s, v in ex.versions.items())
        lines.append(
            f"- {world}: `{ex.source}`; {ex.machine or 'no machine named'}; claims code versions: {versions}"
        )
    return "\n".join(lines) + "\n"


FULL_WORLD = "every mechanism on"
"""Label of the ablation row that changes nothing (the profile's own world)."""


def ablation_label(switch: str) -> str:
    """The ablation row of a world with `switch` turned off."""
    return f"without {switch}"


def mechanism_ablation(
    worlds: Mapping[str, Mapping[str, pd.DataFrame]], claim: Claim, n_boot: int, seed: int
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One claim decided in each world of an ablation (e.g. MATT-Diff v1 with one mechanism off).

    Args:
        worlds: world label -> method -> per-episode frame (seed, nll, ...) of every method the claim names,
            the episodes paired across worlds and methods (the same evaluation seeds).
        claim: the claim to decide (C1: `paper_claims(...)[0]`).
        n_boot: bootstrap resamples; seed: bootstrap seed (`decide_claims`).

    Returns:
        (table, comparisons): one row per world (world, verdict, n_paired, the mean NLL of every method) and
        one row per (world, comparison) with its paired interval.
    """
    rows, details = [], []
    for world, results in worlds.items():
        decided, comps = decide_claims([claim], results, n_boot, seed)
        row = {
            "world": world,
            "verdict": decided["verdict"].iloc[0],
            "n_paired": int(decided["n_paired"].iloc[0]),
        }
        row |= {m: float(f["nll"].mean()) for m, f in results.items()}
        rows.append(row)
        details.append(comps.assign(world=world))
    return pd.DataFrame(rows), pd.concat(details, ignore_index=True)


def mechanism_ablation_markdown(table: pd.DataFrame, comparisons: pd.DataFrame, claim: Claim) -> str:
    """The ablation as Markdown: the verdict and mean NLLs per world, then every interval."""
    methods = [c for c in table.columns if c not in ("world", "verdict", "n_paired")]
    lines = [
        f"{claim.id} ('{claim.statement}') decided in each world of the ablation: the profile's world "
        "with every mechanism on, then with one mechanism switched off at a time (a switch that needs "
        "another goes off with it), on the same paired episodes. Mean NLL per row (nats; the lowest of each "
        "world in bold) and the verdict from paired bootstrap 95 % intervals.",
        "",
        "| World | Verdict | Paired episodes | " + " | ".join(methods) + " |",
        "|---|:---:|:---:|" + "---:|" * len(methods),
    ]
    for _, r in table.iterrows():
        best = min(methods, key=lambda m: r[m])
        cells = [f"**{r[m]:.3f}**" if m == best else f"{r[m]:.3f}" for m in methods]
        lines.append(f"| {r['world']} | **{r['verdict']}** | {r['n_paired']} | " + " | ".join(cells) + " |")
    lines += ["", "| World | Comparison | Difference [95 % interval] | Verdict |", "|---|---|---|:---:|"]
    for _, d in comparisons.iterrows():
        lines.append(
            f"| {d['world']} | {d['better']} - {d['worse']} | {d['diff']:+.3f} [{d['ci_lo']:+.3f}, "
            f"{d['ci_hi']:+.3f}] | {d['verdict']} |"
        )
    return "\n".join(lines) + "\n"
