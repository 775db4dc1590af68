"""Regenerate tests/golden/graph_smoke.json: every asset's key, deps, group and declared params on the smoke
profile, and every asset check.

The snapshot holds no code versions: those are hashes of params values, so they would change on every smoke
edit and get regenerated unread. What a code version hashes is tested by property instead (a declared param
changes it, an undeclared one does not: tests/pipeline/test_graph.py). Regenerating is legitimate when a
change is *meant* to alter the graph: an asset or check added or removed, a dependency changed, an asset
moved to another group, or a params path added to or dropped from an asset's slice. Review the diff of the
JSON: a path added to a slice makes that asset stale whenever the value is edited, a path dropped means its
body no longer reads it.

    .venv/bin/python tests/golden/regenerate_graph.py
"""

import json
from pathlib import Path

import dagster as dg

from params import load_profile, profile_path
from pipeline.definitions import build_definitions
from pipeline.versioning import params_record

GOLDEN = Path(__file__).with_name("graph_smoke.json")


def declared_params(defs: dg.Definitions) -> dict[str, list[str]]:
    """Asset key -> the params paths it declares (the keys of its params record), sorted."""
    return {
        key.to_user_string(): sorted(params_record(meta))
        for assets_def in defs.assets
        for key, meta in assets_def.metadata_by_key.items()
    }


def graph_snapshot(defs: dg.Definitions) -> dict:
    """{asset key: {deps, group, params}} plus the asset checks."""
    graph = defs.resolve_asset_graph()
    params = declared_params(defs)
    assets = {}
    for key in sorted(graph.get_all_asset_keys(), key=lambda k: k.to_user_string()):
        node = graph.get(key)
        name = key.to_user_string()
        assets[name] = {
            "deps": sorted(k.to_user_string() for k in node.parent_keys),
            "group": node.group_name,
            "params": params[name],
        }
    checks = sorted(f"{c.asset_key.to_user_string()}:{c.name}" for c in graph.asset_check_keys)
    return {"assets": assets, "checks": checks}


def main() -> None:
    defs = build_definitions(load_profile(profile_path("smoke")), Path("/nonexistent-store"))
    GOLDEN.write_text(json.dumps(graph_snapshot(defs), indent=2, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
