"""pipeline/stale.py on a four-asset graph in an ephemeral instance (the full graph runs only end to end).

a -> b -> c, and d alone: all missing at first; nothing after materializing; a new code version of b makes
b and c stale, not a or d; a new code version of a makes a and its descendants stale.
"""

from __future__ import annotations

import dagster as dg

from pipeline.stale import selection_string, stale_keys


def _defs(b_version: str, a_version: str = "1") -> dg.Definitions:
    @dg.asset(code_version=a_version)
    def a() -> int:
        return 1

    @dg.asset(code_version=b_version)
    def b(a: int) -> int:
        return a + 1

    @dg.asset(code_version="1")
    def c(b: int) -> int:
        return b + 1

    @dg.asset(code_version="1")
    def d() -> int:
        return 0

    return dg.Definitions(assets=[a, b, c, d])


def _names(defs: dg.Definitions, instance: dg.DagsterInstance) -> list[str]:
    return [k.to_user_string() for k in stale_keys(defs, instance)]


def test_stale_selection_follows_code_versions_and_their_descendants() -> None:
    with dg.DagsterInstance.ephemeral() as instance:
        v1 = _defs("1")
        first = _names(v1, instance)
        assert sorted(first) == ["a", "b", "c", "d"]
        assert first.index("a") < first.index("b") < first.index("c")  # topological order
        assets = list(v1.assets)
        assert dg.materialize(assets, instance=instance).success
        assert _names(v1, instance) == []
        v2 = _defs("2")
        assert _names(v2, instance) == ["b", "c"]
        assert selection_string(stale_keys(v2, instance)) == "b,c"
        assert dg.materialize(list(v2.assets), instance=instance, selection=["b", "c"]).success
        assert _names(v2, instance) == []
        assert _names(_defs("2", a_version="2"), instance) == ["a", "b", "c"]
