"""pipeline/stale.py: the private Dagster API it stands on, and its answer on a small in-memory graph.

`stale.py` takes Dagster's stale-status resolver from `dagster._core`, which a Dagster upgrade may move
without notice. The first tests fail naming the exact function and what was expected of it, so the fix is
obvious; the last ones run `stale_keys` on a four-asset graph in an ephemeral instance (no
materialization of the real pipeline, a few seconds).
"""

import importlib
import inspect

import dagster as dg
import pytest

from pipeline import stale


@pytest.mark.parametrize(("module", "name"), stale.DAGSTER_INTERNALS)
def test_the_private_dagster_api_is_where_stale_py_expects_it(module, name):
    try:
        found = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        pytest.fail(
            f"pipeline/stale.py imports {module}.{name}, which dagster {dg.__version__} no longer has "
            f"({type(err).__name__}: {err}); find where it moved and update pipeline/stale.py"
        )
    assert getattr(stale, name) is found


def test_the_private_dagster_api_has_the_shape_stale_py_uses():
    init = inspect.signature(stale.CachingStaleStatusResolver.__init__).parameters
    missing = {"instance", "asset_graph", "loading_context"} - set(init)
    assert not missing, f"CachingStaleStatusResolver.__init__ lacks {missing} (dagster {dg.__version__})"
    assert callable(getattr(stale.CachingStaleStatusResolver, "get_status", None)), (
        "CachingStaleStatusResolver.get_status is gone"
    )
    assert {"MISSING", "STALE", "FRESH"} <= set(stale.StaleStatus.__members__), "StaleStatus lost a member"
    abstract = getattr(stale.LoadingContext, "__abstractmethods__", frozenset())
    assert abstract <= {"instance", "loaders"}, (
        f"LoadingContext now also needs {abstract - {'instance', 'loaders'}}"
    )
    stale._CommandLineLoadingContext(dg.DagsterInstance.ephemeral())  # instantiable: nothing abstract left


def _defs(version_a: str) -> dg.Definitions:
    """a -> b -> c, and d on its own; `a`'s code version is the knob."""

    @dg.asset(code_version=version_a)
    def a() -> int:
        return 1

    @dg.asset(code_version="1")
    def b(a: int) -> int:
        return a + 1

    @dg.asset(code_version="1")
    def c(b: int) -> int:
        return b + 1

    @dg.asset(code_version="1")
    def d() -> int:
        return 0

    return dg.Definitions(assets=[a, b, c, d], resources={"io_manager": dg.InMemoryIOManager()})


def _names(keys: list[dg.AssetKey]) -> list[str]:
    return [k.to_user_string() for k in keys]


def _materialize(defs: dg.Definitions, instance: dg.DagsterInstance, *names: str) -> None:
    job = defs.resolve_implicit_global_asset_job_def()
    selection = [dg.AssetKey(n) for n in names]
    assert job.execute_in_process(instance=instance, asset_selection=selection).success


def test_stale_keys_on_a_small_graph():
    with dg.DagsterInstance.ephemeral() as instance:
        v1 = _defs("1")
        missing = stale.stale_keys(v1, instance)
        assert set(_names(missing)) == {"a", "b", "c", "d"}
        assert _names(missing).index("a") < _names(missing).index("b") < _names(missing).index("c")

        _materialize(v1, instance, "a", "b", "c", "d")
        assert stale.stale_keys(v1, instance) == []

        v2 = _defs("2")  # a's code changed: a is stale, and b and c are downstream of it; d is fresh
        assert _names(stale.stale_keys(v2, instance)) == ["a", "b", "c"]
        assert stale.selection_string(stale.stale_keys(v2, instance)) == "a,b,c"

        _materialize(v2, instance, "a")  # a is new now, so b (and c below it) must still re-run
        assert _names(stale.stale_keys(v2, instance)) == ["b", "c"]
