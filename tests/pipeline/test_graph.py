"""The asset graph itself: a snapshot of keys, deps, groups and declared params, and what each code version
hashes, tested by property (an edit of a declared param changes the version, of any other leaves it alone)."""

import importlib.util
import json
from pathlib import Path
from typing import get_args

import dagster as dg
import pytest
import yaml

from components.evaluation.registry import table_layouts, world_fidelity
from components.reports.records import RECORDS
from params import Profile, ProfileError, load_profile, profile_path
from pipeline.definitions import build_definitions
from pipeline.versioning import covers
from tests.components.reports.test_fidelity import _evaluation as fidelity_evaluation
from tests.pipeline.lambda_contract import LAMBDA_CODE_VERSION_CHANGED

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "golden"
_spec = importlib.util.spec_from_file_location("regenerate_graph", GOLDEN_DIR / "regenerate_graph.py")
regenerate_graph = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(regenerate_graph)


@pytest.fixture(scope="module")
def smoke_defs():
    return build_definitions(load_profile(profile_path("smoke")), Path("/nonexistent-store"))


def _versions(defs: dg.Definitions) -> dict[str, str]:
    graph = defs.resolve_asset_graph()
    return {k.to_user_string(): graph.get(k).code_version for k in graph.get_all_asset_keys()}


@pytest.fixture(scope="module")
def smoke_versions(smoke_defs) -> dict[str, str]:
    return _versions(smoke_defs)


def test_graph_matches_snapshot(smoke_defs):
    """A failing diff here is a graph change to review; see regenerate_graph.py for when to regenerate."""
    golden = json.loads((GOLDEN_DIR / "graph_smoke.json").read_text())
    assert regenerate_graph.graph_snapshot(smoke_defs) == golden


def test_every_table_row_has_an_evaluation_asset(smoke_defs):
    keys = {k.to_user_string() for k in smoke_defs.resolve_asset_graph().get_all_asset_keys()}
    layouts = table_layouts(load_profile(profile_path("smoke")).evaluation)
    rows = {spec.asset_name for layout in layouts.values() for spec in layout}
    assert {k for k in keys if k.startswith("eval_")} == rows
    assert len(rows) == 15 + 5 + 2 + 4  # Table I and ours, Table II's UCB and TS, Table III's four lambdas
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


def test_report_assets_are_made_from_their_records(smoke_defs):
    """Each report asset's group, kinds, description, code-version prefix and params come from its record."""
    graph = smoke_defs.resolve_asset_graph()
    declared = regenerate_graph.declared_params(smoke_defs)
    keys = {k.to_user_string() for k in graph.get_all_asset_keys()}
    made = [rec for rec in RECORDS.values() if rec.asset in keys]
    assert {"table_i", "table_iv", "claims", "figure_1", "selector_diagnostics"} <= {r.asset for r in made}
    for rec in made:
        node = graph.get(dg.AssetKey(rec.asset))
        assert node.group_name == rec.group and set(node.kinds) == set(rec.kinds), rec.asset
        assert node.code_version.startswith(f"{rec.prefix}-") and set(rec.params) <= set(declared[rec.asset])
        rows = len(table_layouts(load_profile(profile_path("smoke")).evaluation).get(rec.asset, ()))
        assert node.description == rec.description.format(rows=rows)


def test_world_fidelity_reads_its_rows_evaluations_and_renders(smoke_defs):
    """Its deps are the evaluations of `registry.world_fidelity` (the smoke profile has no held-out plans);
    called on hand-made evaluations it renders both tables and reads exactly what it declares."""
    graph = smoke_defs.resolve_asset_graph()
    node = graph.get(dg.AssetKey("world_fidelity"))
    layout = world_fidelity()
    assert {k.to_user_string() for k in node.parent_keys} == {s.asset_name for s in layout}
    inputs = {
        s.asset_name: fidelity_evaluation(s.name, switch_every=4 if s.selects else 0, stop=20) for s in layout
    }
    out = smoke_defs.get_assets_def(dg.AssetKey("world_fidelity"))(**inputs)
    rule = [s.name for s in layout if s.execution == "rule"]
    rows = [
        line.split(" | ")[0].lstrip("| ")
        for line in out.value.markdown.splitlines()[2:]
        if " | ours | " in line
    ]
    assert rows == rule
    assert "World: as the paper describes it" in out.value.extras["settings"]
    assert (
        sorted(out.metadata["params_read"].value)
        == regenerate_graph.declared_params(smoke_defs)["world_fidelity"]
    )
    assert "World fidelity: switches and standstills on the training map" in out.metadata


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
    return _versions(build_definitions(load_profile(path), tmp_path / "store"))


@pytest.mark.parametrize(
    ("old", "new", "changed"),
    [
        ("", "", set()),
        ("  lam: 1.0\n", "  lam: 3.0\n", LAMBDA_CODE_VERSION_CHANGED),
        ("  vbll:\n    epochs: 100\n", "  vbll:\n    epochs: 7\n", {"vbll_heads", "vbll_cf_heads"}),
        ("  steps_per_episode: 200\n", "  steps_per_episode: 150\n", {"expert_demonstrations"}),
        ("  counterfactual_every: 25\n", "  counterfactual_every: 10\n", {"expert_demonstrations"}),
        (
            "  oracle_horizon: 20\n",
            "  oracle_horizon: 8\n",
            {"eval_oracle_rule", "table_i", "oracle_state_diagnostics"},
        ),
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


# Every leaf of smoke.yaml, edited alone: the code versions that change are exactly those of the assets that
# declare a path holding the leaf; everything downstream of them goes stale through Dagster's data versions
# (tests/pipeline/test_automation.py and the lambda contract of test_end_to_end.py show that part).
# With the recorded-reads check of tests/pipeline/test_end_to_end.py (every body reads exactly what it
# declares), this is "an edit makes stale exactly the assets whose output depends on it".

SMOKE = profile_path("smoke")


def _leaves(node: dict, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for key, value in node.items():
        path = (*prefix, key)
        out += _leaves(value, path) if isinstance(value, dict) else [path]
    return out


def _annotation(path: tuple[str, ...]):
    model = Profile
    for part in path[:-1]:
        model = model.model_fields[part].annotation
    return model.model_fields[path[-1]].annotation


def _candidates(path: tuple[str, ...], value):
    """Edits of one leaf, most natural first; the first that validates is used."""
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 1, value * 2, value - 1]
    if isinstance(value, float):
        return [value * 1.5, value + 0.5, value / 2]
    if isinstance(value, str):
        return [a for a in get_args(_annotation(path)) if a != value]
    if value is None:  # an optional field left unset: set it to a value of its type
        kinds = set(get_args(_annotation(path))) - {type(None)}
        return ["edited.csv"] if Path in kinds else [k() for k in kinds if k in (int, float, str)]
    if isinstance(value, list) and value:
        return [value[:-1] + [value[-1] + 1], value + [value[-1] + 1]]
    raise AssertionError(f"smoke.yaml leaf {'.'.join(path)} has a value of unexpected type: {value!r}")


NO_SINGLE_LEAF_EDIT = {
    "floorplans.source": "'houseexpo' and 'png' need a data path beside them: no edit of it alone validates",
}
"""Leaves with no valid single-leaf edit, and why."""


def _edited(tmp_path: Path, path: tuple[str, ...]):
    raw = yaml.safe_load(SMOKE.read_text())
    node = raw
    for part in path[:-1]:
        node = node[part]
    for candidate in _candidates(path, node[path[-1]]):
        node[path[-1]] = candidate
        target = tmp_path / "smoke.yaml"  # same stem: the profile name stays 'smoke'
        target.write_text(yaml.safe_dump(raw))
        try:
            return load_profile(target)
        except ProfileError:
            continue
    return None


@pytest.mark.parametrize("leaf", [".".join(p) for p in _leaves(yaml.safe_load(SMOKE.read_text()))])
def test_editing_one_leaf_changes_the_code_version_of_exactly_its_declarers(tmp_path, smoke_versions, leaf):
    """The code-version property, for every asset at once: against the unedited smoke profile's versions,
    an edit changes the version of every asset that declares the leaf and of no other."""
    profile = _edited(tmp_path, tuple(leaf.split(".")))
    if profile is None:
        assert leaf in NO_SINGLE_LEAF_EDIT, f"no valid edit of {leaf}: add a candidate in _candidates"
        return
    assert leaf not in NO_SINGLE_LEAF_EDIT, f"{leaf} has a valid edit now: drop it from NO_SINGLE_LEAF_EDIT"
    defs = build_definitions(profile, tmp_path / "store")
    now = _versions(defs)
    declared = regenerate_graph.declared_params(defs)
    declaring = {name for name, paths in declared.items() if any(covers(d, leaf) for d in paths)}
    common = set(now) & set(smoke_versions)
    changed = {k for k in common if now[k] != smoke_versions[k]}
    assert changed == declaring & common
    assert declaring, f"no asset declares {leaf}: a smoke.yaml value nothing reads"
    added, removed = set(now) - set(smoke_versions), set(smoke_versions) - set(now)
    if leaf == "evaluation.lambdas":
        # The Table III sweep: one evaluation per lambda, so the edited lambda's asset is replaced.
        assert len(added) == len(removed) == 1 and all(
            k.startswith("eval_vbll_lam_") for k in added | removed
        )
    else:
        assert not added and not removed


def test_the_critical_path_runs_first_and_checks_keep_their_assets_priority(smoke_defs):
    """Step order (`dagster/priority`): demonstrations, then Oracle-rule and training, then the encoder
    features and the selectors before any evaluation; a blocking check takes its asset's priority, so it
    does not queue behind the rule-based evaluations that are ready at the same time."""
    graph = smoke_defs.resolve_asset_graph()

    def priority(name: str) -> int:
        return int(graph.get(dg.AssetKey(name)).assets_def.op.tags["dagster/priority"])

    assert priority("expert_demonstrations") > priority("eval_oracle_rule") > priority("diffusion_checkpoint")
    assert (
        priority("diffusion_checkpoint")
        == priority("mattdiff_checkpoint")
        > priority("demonstration_features")
    )
    assert priority("demonstration_features") > priority("vbll_heads") > priority("eval_track_rule") == 0
    for check in smoke_defs.asset_checks:
        (key,) = {k.asset_key for k in check.check_keys}
        assert check.node_def.tags["dagster/priority"] == str(priority(key.to_user_string())), (
            check.node_def.name
        )
