"""The claims in two worlds: exports read back exactly (the committed old-format export and one laid out by
today's claims functions), one row per claim, '' where a world's export lacks a setting's claim, and a
document without claims refused with its file named."""

import numpy as np
import pandas as pd
import pytest

from components.reports.claims import claims_markdown
from components.reports.worlds import claims_in_worlds, claims_worlds_markdown, read_exported_claims
from params import PROJECT_ROOT


def _export(details: pd.DataFrame, setting_title: str, machine: str) -> str:
    """A document laid out as `pipeline.export_results.export` lays out a claims section."""
    decided = (
        details.groupby("id", sort=False)
        .agg(
            verdict=("verdict", lambda v: "refuted" if (v == "refuted").any() else v.iloc[0]),
            n_paired=("n_paired", "min"),
        )
        .reset_index()
    )
    decided["statement"] = "a claim"
    body = claims_markdown(decided, details, "paper map")
    return "\n".join(
        [
            "# Results of the `x` profile",
            "",
            f"Machine: {machine} (Table IV's device; every asset of the run materialized there).",
            "",
            f"## {setting_title}",
            "",
            "(asset `claims`, code version `clm9-abc`)",
            "",
            body,
            "**raw comparisons**",
            "",
            details.to_markdown(index=False, floatfmt=".3f"),
            "",
            "## Table I: tracking performance",
            "",
            "| a | b |",
            "|---|---|",
            "| 1 | 2 |",
        ]
    )


def _details(c1_diff: float) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "id": ["C1", "C1", "C6"],
            "better": ["VBLL-rule", "VBLL-rule", "VBLL"],
            "worse": ["Track-rule", "Explore-rule", "MATT-Diff"],
            "metric": ["nll", "nll", "step_ms_mean"],
            "better_mean": [13.0, 13.0, 3.1],
            "worse_mean": [12.5, 13.5, 3.0],
            "diff": [c1_diff, -0.5, 0.033],
            "ci_lo": [c1_diff - 0.2, -0.7, 0.02],
            "ci_hi": [c1_diff + 0.2, -0.3, 0.05],
            "threshold": [0.0, 0.0, 0.1],
            "n_paired": [50, 50, 20],
            "verdict": ["refuted" if c1_diff - 0.2 > 0 else "holds", "holds", "holds"],
        }
    )


def test_an_export_laid_out_by_the_claims_functions_reads_back_exactly():
    details = _details(0.5)
    ex = read_exported_claims(_export(details, "Claims C1-C6 on the training map", "AMD EPYC"), "a.md")
    assert ex.machine == "AMD EPYC" and ex.versions == {"map": "clm9-abc"}
    assert ex.verdicts.to_dict("list") == {
        "setting": ["map", "map"],
        "id": ["C1", "C6"],
        "verdict": ["refuted", "holds"],
    }
    got = ex.comparisons.drop(columns="setting")
    np.testing.assert_allclose(
        got[["diff", "ci_lo", "ci_hi"]].to_numpy(), details[["diff", "ci_lo", "ci_hi"]].to_numpy()
    )
    assert got["n_paired"].tolist() == [50, 50, 20] and got["better"].tolist() == details["better"].tolist()


def test_two_worlds_give_one_row_per_claim_and_blank_cells_for_a_missing_setting():
    described = read_exported_claims(_export(_details(0.5), "Claims C1-C6 on the training map", "m"), "d.md")
    v1 = read_exported_claims(_export(_details(-0.5), "Claims C1-C6 on the training map", "m"), "v.md")
    table = claims_in_worlds({"as described": described, "MATT-Diff v1": v1})
    assert table["id"].tolist() == ["C1", "C6"]
    assert table["as described, training map"].tolist() == ["refuted", "holds"]
    assert table["MATT-Diff v1, training map"].tolist() == ["holds", "holds"]
    assert table["MATT-Diff v1, held-out plans"].tolist() == ["", ""]
    assert (
        "VBLL-rule - Track-rule: -0.500 [-0.700, -0.300]" in table["MATT-Diff v1, training map: intervals"][0]
    )
    assert "+3.3 % [+2.0, +5.0]" in table["as described, training map: intervals"][1]
    doc = claims_worlds_markdown({"as described": described, "MATT-Diff v1": v1})
    assert "`d.md`" in doc and "`v.md`" in doc and doc.count("| C1 ") == 1


def test_the_committed_paper_export_reads_back():
    path = PROJECT_ROOT / "results" / "paper_profile.md"
    ex = read_exported_claims(path.read_text(), "results/paper_profile.md")
    assert set(ex.verdicts["setting"]) == {"map", "heldout"}
    mine = ex.verdicts.set_index(["setting", "id"])["verdict"]
    assert set(mine.values) <= {"holds", "refuted", "unresolved"}
    assert len(ex.comparisons) >= len(ex.verdicts)  # every claim has at least one comparison
    assert (ex.comparisons["ci_lo"] <= ex.comparisons["diff"]).all()
    assert (ex.comparisons["diff"] <= ex.comparisons["ci_hi"]).all()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("# nothing\n", "no '## Claims' section"),
        (
            "## Claims C1-C6 on the training map\n\n| Claim | Verdict |\n|---|---|\n| C1 | **holds** |\n",
            "no raw comparisons",
        ),
    ],
)
def test_a_document_without_claims_is_refused_naming_it(text, message):
    with pytest.raises(ValueError, match=message) as err:
        read_exported_claims(text, "broken.md")
    assert "broken.md" in str(err.value)


def test_the_command_line_writes_the_document(tmp_path):
    from pipeline.export_results import main

    a, b = tmp_path / "a.md", tmp_path / "b.md"
    a.write_text(_export(_details(0.5), "Claims C1-C6 on the training map", "m"))
    b.write_text(_export(_details(-0.5), "Claims C1-C6 on the training map", "m"))
    out = tmp_path / "both.md"
    assert main(["--both-worlds", str(a), str(b), "--out", str(out)]) == 0
    assert out.read_text().startswith("# The paper's claims in two worlds")
    assert not list(tmp_path.glob("*.tmp"))
    with pytest.raises(SystemExit, match="no such export"):
        main(["--both-worlds", str(a), str(tmp_path / "missing.md"), "--out", str(out)])


def _episodes(nll: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame({"seed": np.arange(len(nll)), "episode": np.arange(len(nll)), "nll": nll})


def test_the_ablation_decides_the_claim_in_every_world_on_the_paired_episodes():
    """C1 holds where VBLL-rule is lowest on every paired episode, is refuted where a row beats it on every
    one, and each world's row reports the mean NLL of every method."""
    from components.evaluation.registry import table_i, table_ii, table_iii
    from components.reports.claims import paper_claims
    from components.reports.worlds import (
        FULL_WORLD,
        ablation_label,
        mechanism_ablation,
        mechanism_ablation_markdown,
    )

    claim = paper_claims(table_i(), table_ii(), table_iii((0.0, 0.1, 1.0, 3.0)))[0]
    rows = sorted({n for c in claim.comparisons for n in (c.better, c.worse)})
    rng = np.random.default_rng(0)
    base = 14.0 + rng.normal(0.0, 0.3, 12)
    wins = {m: _episodes(base + (0.0 if m == "VBLL-rule" else 0.5)) for m in rows}
    loses = {m: _episodes(base + (0.5 if m == "VBLL-rule" else 0.0)) for m in rows}
    table, comparisons = mechanism_ablation(
        {FULL_WORLD: wins, ablation_label("planning_band"): loses}, claim, 500, 0
    )
    assert table["world"].tolist() == [FULL_WORLD, "without planning_band"]
    assert table["verdict"].tolist() == ["holds", "refuted"]
    assert table["n_paired"].tolist() == [12, 12]
    assert table.loc[0, "VBLL-rule"] == pytest.approx(base.mean())
    assert table.loc[1, "VBLL-rule"] == pytest.approx(base.mean() + 0.5)
    assert len(comparisons) == 2 * len(claim.comparisons)
    doc = mechanism_ablation_markdown(table, comparisons, claim)
    assert doc.count("**holds**") == 1 and doc.count("**refuted**") == 1
    short = mechanism_ablation({FULL_WORLD: {m: f.head(9) for m, f in wins.items()}}, claim, 500, 0)[0]
    assert short["verdict"].tolist() == ["unresolved"]  # fewer than 10 paired episodes
