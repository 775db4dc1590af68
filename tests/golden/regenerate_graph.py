"""Regenerate tests/golden/graph_smoke.json: every asset's key, deps and code_version on the smoke profile.

Regenerating is legitimate when a change is *meant* to alter the graph: an asset added or removed, a
dependency changed, a params field added to a slice, a smoke value edited, or a code-version prefix bumped
because an asset's code changed meaning. Review the diff of the JSON: every changed code version is an
asset that users will see as stale.

    .venv/bin/python tests/golden/regenerate_graph.py
"""

import json
from pathlib import Path

import dagster as dg

from params import load_profile, profile_path
from pipeline.definitions import build_definitions

GOLDEN = Path(__file__).with_name("graph_smoke.json")


def graph_snapshot(defs: dg.Definitions) -> dict:
    """{asset key: {deps, code_version, group}} plus the asset checks."""
    graph = defs.resolve_asset_graph()
    assets = {}
    for key in sorted(graph.get_all_asset_keys(), key=lambda k: k.to_user_string()):
        node = graph.get(key)
        assets[key.to_user_string()] = {
            "deps": sorted(k.to_user_string() for k in node.parent_keys),
            "code_version": node.code_version,
            "group": node.group_name,
        }
    checks = sorted(f"{c.asset_key.to_user_string()}:{c.name}" for c in graph.asset_check_keys)
    return {"assets": assets, "checks": checks}


def main() -> None:
    defs = build_definitions(load_profile(profile_path("smoke")), Path("/nonexistent-store"))
    GOLDEN.write_text(json.dumps(graph_snapshot(defs), indent=2, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
