"""Print the stale selection: assets that are missing or stale, plus everything downstream of them.

    python -m pipeline.stale            # e.g. "eval_vbll,eval_vbll_rule,table_i,..."
    python -m pipeline.stale --check    # exit 1 if anything is stale or missing (CI)

Dagster's `status:stale` selection works only in the UI; this is its command-line counterpart, so an
incremental re-run is
`dagster asset materialize -m pipeline.definitions --select "$(python -m pipeline.stale)"`
(or `./dev rerun`). Staleness is Dagster's own: a changed code version (which hashes the asset's params
slice) or a newer upstream materialization.
"""

from __future__ import annotations

import argparse
import importlib
import sys

import dagster as dg

DAGSTER_INTERNALS = (
    ("dagster._core.definitions.data_version", "CachingStaleStatusResolver"),
    ("dagster._core.definitions.data_version", "StaleStatus"),
    ("dagster._core.loader", "LoadingContext"),
)
"""What this module takes from Dagster's private API (pinned dagster 1.13.27); tests/pipeline/test_stale.py
fails naming the one a Dagster upgrade moved."""


def _internal(module: str, name: str):
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ImportError(
            f"pipeline.stale needs {module}.{name} from Dagster's private API (present in dagster 1.13.27, "
            f"installed: {dg.__version__}); find where this Dagster moved it and update pipeline/stale.py"
        ) from err


CachingStaleStatusResolver, StaleStatus, LoadingContext = (_internal(m, n) for m, n in DAGSTER_INTERNALS)


class _CommandLineLoadingContext(LoadingContext):
    """The batching cache Dagster's stale-status resolver needs; one per command invocation."""

    def __init__(self, instance: dg.DagsterInstance) -> None:
        self._instance = instance
        self._loaders: dict = {}

    @property
    def instance(self) -> dg.DagsterInstance:
        return self._instance

    @property
    def loaders(self) -> dict:
        return self._loaders


def stale_keys(defs: dg.Definitions, instance: dg.DagsterInstance) -> list[dg.AssetKey]:
    """Missing or stale assets and all their descendants, in topological order."""
    graph = defs.resolve_asset_graph()
    resolver = CachingStaleStatusResolver(
        instance, asset_graph=graph, loading_context=_CommandLineLoadingContext(instance)
    )
    keys = [k for k in graph.toposorted_asset_keys if graph.get(k).is_materializable]
    roots = {k for k in keys if resolver.get_status(k) in (StaleStatus.MISSING, StaleStatus.STALE)}
    selected = set(roots)
    for k in roots:
        selected |= set(graph.get(k).child_keys) | _descendants(graph, k)
    return [k for k in keys if k in selected]


def _descendants(graph, key: dg.AssetKey) -> set[dg.AssetKey]:
    out: set[dg.AssetKey] = set()
    frontier = [key]
    while frontier:
        for child in graph.get(frontier.pop()).child_keys:
            if child not in out:
                out.add(child)
                frontier.append(child)
    return out


def selection_string(keys: list[dg.AssetKey]) -> str:
    """A `--select` value naming exactly these assets."""
    return ",".join(k.to_user_string() for k in keys)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when anything is stale or missing")
    args = parser.parse_args(argv)
    from pipeline.definitions import defs

    with dg.DagsterInstance.get() as instance:
        keys = stale_keys(defs, instance)
    if args.check:
        if keys:
            print(f"stale or missing: {selection_string(keys)}", file=sys.stderr)
            return 1
        print("every asset is fresh")
        return 0
    print(selection_string(keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
