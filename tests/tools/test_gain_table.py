"""tools/gain_table.py: each row paired with the base and the top on the seeds all three ran; gain, shortfall
and share against the stats functions by hand; clear errors."""

import numpy as np
import pandas as pd
import pytest

from components.artifacts import save_artifact
from components.evaluation.rollout import MethodEvaluation
from components.reports.stats import gap_share_ci, paired_bootstrap_ci
from tools.gain_table import gain_rows, main


def _save(folder, method, seeds, nll):
    episodes = pd.DataFrame({"seed": seeds, "nll": nll, "rmse": 1.0, "entropy": 0.0})
    save_artifact(MethodEvaluation(method, episodes, pd.DataFrame({"step": [0]})), folder)


def test_rows_are_paired_with_base_and_top_and_scored_by_hand(tmp_path, capsys):
    rng = np.random.default_rng(1)
    base, top = 13 + rng.normal(0, 1, 20), 12 + rng.normal(0, 1, 20)
    row = 12.5 + rng.normal(0, 1, 12)
    _save(tmp_path / "base", "Track-rule", [f"s{i:02d}" for i in range(20)], base)
    _save(tmp_path / "top", "Oracle-rule (ours)", [f"s{i:02d}" for i in range(20)], top)
    _save(tmp_path / "row", "Oracle-rule, variant (ours)", [f"s{i:02d}" for i in range(12)], row)
    t = gain_rows(tmp_path / "base", tmp_path / "top", [("variant", tmp_path / "row")])
    assert list(t["row"]) == ["Oracle-rule (ours) (the top)", "variant"] and list(t["episodes"]) == [20, 12]
    first, second = t.iloc[0], t.iloc[1]
    assert first["share"] == 1.0 and first["behind"] == 0.0
    b, tp = base[:12], top[:12]
    assert (second["gain"], second["gain_lo"], second["gain_hi"]) == pytest.approx(
        paired_bootstrap_ci(b, row, 2000, np.random.default_rng(0))
    )
    assert (second["behind"], second["behind_lo"], second["behind_hi"]) == pytest.approx(
        paired_bootstrap_ci(row, tp, 2000, np.random.default_rng(0))
    )
    assert (second["share"], second["share_lo"], second["share_hi"]) == pytest.approx(
        gap_share_ci(b, row, tp, 2000, np.random.default_rng(0))[:3]
    )
    argv = [
        "--base",
        str(tmp_path / "base"),
        "--top",
        str(tmp_path / "top"),
        "--row",
        f"variant={tmp_path / 'row'}",
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "| Track-rule NLL |" in out and f"| variant | 12 | {row.mean():.3f} |" in out


def test_a_missing_folder_and_a_malformed_row_are_clear_errors(tmp_path, capsys):
    _save(tmp_path / "base", "Track-rule", ["s0", "s1"], [1.0, 2.0])
    assert main(["--base", str(tmp_path / "base"), "--top", str(tmp_path / "nope")]) == 2
    assert f"{tmp_path / 'nope'}: no materialized evaluation" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--base", str(tmp_path / "base"), "--top", str(tmp_path / "base"), "--row", "no-equals-sign"])
    assert "--row must be LABEL=FOLDER" in capsys.readouterr().err
