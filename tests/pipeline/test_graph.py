"""The asset graph itself: a snapshot of keys, deps and code versions, and what each code version hashes."""

import importlib.util
import json
from pathlib import Path

import pytest

from params import load_profile, profile_path
from pipeline.definitions import build_definitions
from tests.pipeline.lambda_contract import LAMBDA_CODE_VERSION_CHANGED

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "golden"
_spec = importlib.util.spec_from_file_location("regenerate_graph", GOLDEN_DIR / "regenerate_graph.py")
regenerate_graph = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(regenerate_graph)


@pytest.fixture(scope="module")
def smoke_defs():
    return build_definitions(load_profile(profile_path("smoke")), Path("/nonexistent-store"))


def test_graph_matches_snapshot(smoke_defs):
    """A failing diff here is a graph change to review; see regenerate_graph.py for when to regenerate."""
    golden = json.loads((GOLDEN_DIR / "graph_smoke.json").read_text())
    assert regenerate_graph.graph_snapshot(smoke_defs) == golden


def test_every_table_row_has_an_evaluation_asset(smoke_defs):
    keys = {k.to_user_string() for k in smoke_defs.resolve_asset_graph().get_all_asset_keys()}
    assert len([k for k in keys if k.startswith("eval_")]) == 23
    assert {
        "floorplans",
        "expert_demonstrations",
        "diffusion_checkpoint",
        "mattdiff_checkpoint",
        "vbll_heads",
        "table_i",
        "table_ii",
        "table_iii",
        "table_iv",
        "figure_1",
        "eval_oracle_rule",
        "eval_vbll_cf",
        "vbll_cf_heads",
        "selector_diagnostics",
    } <= keys


def test_rule_methods_do_not_depend_on_checkpoints(smoke_defs):
    graph = smoke_defs.resolve_asset_graph()
    parents = {
        k.to_user_string(): {p.to_user_string() for p in graph.get(k).parent_keys}
        for k in graph.get_all_asset_keys()
    }
    assert parents["eval_explore_rule"] == {"floorplans"}
    assert parents["eval_vbll_rule"] == {"floorplans", "diffusion_checkpoint", "vbll_heads"}
    assert parents["eval_mattdiff"] == {"floorplans", "mattdiff_checkpoint"}


def _code_versions(tmp_path: Path, old: str = "", new: str = "") -> dict[str, str]:
    text = profile_path("smoke").read_text()
    assert old in text, f"smoke.yaml no longer contains {old!r}"
    path = tmp_path / "edited.yaml"
    path.write_text(text.replace(old, new, 1))
    graph = build_definitions(load_profile(path), tmp_path / "store").resolve_asset_graph()
    return {k.to_user_string(): graph.get(k).code_version for k in graph.get_all_asset_keys()}


@pytest.mark.parametrize(
    ("old", "new", "changed"),
    [
        ("", "", set()),
        ("  lam: 1.0\n", "  lam: 3.0\n", LAMBDA_CODE_VERSION_CHANGED),
        ("  vbll:\n    epochs: 100\n", "  vbll:\n    epochs: 7\n", {"vbll_heads", "vbll_cf_heads"}),
        ("  steps_per_episode: 200\n", "  steps_per_episode: 150\n", {"expert_demonstrations"}),
        ("  counterfactual_every: 25\n", "  counterfactual_every: 10\n", {"expert_demonstrations"}),
        ("  oracle_horizon: 20\n", "  oracle_horizon: 8\n", {"eval_oracle_rule", "table_i"}),
        ("    ddim_steps: 8\n", "    ddim_steps: 4\n", "learned"),
    ],
)
def test_code_versions_hash_exactly_the_params_read(tmp_path, old, new, changed):
    """Only the assets whose params slice holds the edited value change code version; the rest of the
    graph goes stale through Dagster's data versions, not through a code version."""
    base = _code_versions(tmp_path)
    now = _code_versions(tmp_path, old, new)
    diff = {k for k in base if base[k] != now[k]}
    if changed == "learned":
        assert "eval_vbll" in diff and "eval_mattdiff" in diff and "eval_explore_rule" not in diff
        assert not {"diffusion_checkpoint", "mattdiff_checkpoint"} & diff
    else:
        assert diff == changed
