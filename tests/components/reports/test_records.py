"""The table records (components/reports/records.py): one per report asset, each declaring what the renderers
and the pipeline read, with nothing said twice."""

from __future__ import annotations

import pytest

from components.evaluation.registry import table_layouts
from components.reports import records
from params.evaluation import EvaluationParams
from params.profile import Profile


def test_every_table_layout_and_report_asset_has_one_record():
    layouts = table_layouts(EvaluationParams())
    assert set(layouts) <= set(records.RECORDS)
    assert set(records.RECORDS) == set(layouts) | {
        "claims",
        "table_i_heldout",
        "claims_heldout",
        "figure_1",
        "selector_diagnostics",
        "policy_diagnostics",
        "world_fidelity",
        "online_vbll_curve",
        "online_vbll_cf_curve",
        "rule_selector_diagnostics",
        "rule_selector_diagnostics_heldout",
        "oracle_state_diagnostics",
        "oracle_state_diagnostics_heldout",
    }
    assert all(key == rec.asset for key, rec in records.RECORDS.items())
    for field in ("title", "short"):
        names = [getattr(rec, field) for rec in records.RECORDS.values()]
        assert len(set(names)) == len(names), field
    assert all(rec.title.startswith(rec.short.split(" held-out")[0]) for rec in records.RECORDS.values())
    assert all(rec.kinds for rec in records.RECORDS.values())  # every report asset carries a kind tag


@pytest.mark.parametrize("rec", records.RECORDS.values(), ids=lambda r: r.asset)
def test_a_record_declares_real_params_once(rec):
    assert len(set(rec.params)) == len(rec.params)
    for path in rec.params:
        section, *rest = path.split(".")
        assert section in Profile.model_fields, path
        node = Profile.model_fields[section].annotation
        for part in rest:
            assert part in node.model_fields, path
            node = node.model_fields[part].annotation


def test_the_paper_tables_are_captioned_and_labelled_as_in_the_paper():
    labels = {a: records.record(a).label for a in ("table_i", "table_ii", "table_iii", "table_iv")}
    assert labels == {
        "table_i": "tab:main_results",
        "table_ii": "tab:ablation_strategy",
        "table_iii": "tab:beta_sensitivity",
        "table_iv": "tab:inference_time",
    }
    t1 = records.record("table_i")
    assert t1.caption.format(E=5).startswith("Tracking performance over 5 episodes.")
    assert t1.description.format(rows=17).startswith("Table I `tab:main_results`: all 17 rows")


def test_table_iii_shows_lambda_as_a_letter_in_markdown_and_as_math_in_latex():
    rec = records.record("table_iii")
    assert rec.row_header == "λ" and rec.latex_row_header == "$\\lambda$"


def test_an_unknown_asset_names_the_records():
    with pytest.raises(KeyError, match="no table record for 'table_v'.*table_i"):
        records.record("table_v")
