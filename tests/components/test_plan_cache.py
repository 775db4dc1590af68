"""The per-plan cache (`components/plan_cache.py`).

Cases: a hit returns the very object built; values are keyed by grid identity and key; writeable grids are
never cached; the least recently used entry goes first; a lockstep-like cycle over as many (plan, key)
pairs as the cache holds builds each value once (a first-in-first-out cache rebuilt all of them on every
step); bad sizes are refused.
"""

from __future__ import annotations

import numpy as np
import pytest

from components.plan_cache import GridCache


def _grid(n: int = 4) -> np.ndarray:
    g = np.zeros((n, n), dtype=bool)
    g.setflags(write=False)
    return g


def test_hit_returns_the_built_object_and_keys_are_distinct() -> None:
    cache: GridCache[object] = GridCache(4)
    a, b = _grid(), _grid()
    va = cache.get(a, 1, object)
    assert cache.get(a, 1, object) is va
    assert cache.get(a, 2, object) is not va
    assert cache.get(b, 1, object) is not va
    assert cache.builds == 3 and len(cache) == 3


def test_writeable_grids_are_never_cached() -> None:
    cache: GridCache[object] = GridCache(4)
    g = np.zeros((3, 3), dtype=bool)
    assert cache.get(g, 0, object) is not cache.get(g, 0, object)
    assert len(cache) == 0 and cache.builds == 2


def test_least_recently_used_goes_first() -> None:
    cache: GridCache[object] = GridCache(2)
    a, b, c = _grid(), _grid(), _grid()
    va = cache.get(a, 0, object)
    cache.get(b, 0, object)
    cache.get(a, 0, object)  # a is now the most recent
    cache.get(c, 0, object)  # evicts b
    assert cache.get(a, 0, object) is va
    builds = cache.builds
    cache.get(b, 0, object)
    assert cache.builds == builds + 1


def test_a_cycle_that_fits_builds_each_value_once() -> None:
    plans = [_grid() for _ in range(6)]
    cache: GridCache[object] = GridCache(12)
    for _ in range(5):  # five lockstep steps over six plans and two band widths
        for g in plans:
            for band in (8.0, 11.0):
                cache.get(g, band, object)
    assert cache.builds == 12


def test_an_entry_keeps_its_grid_alive() -> None:
    cache: GridCache[int] = GridCache(4)
    cache.get(_grid(), 0, lambda: 1)
    # the grid built above is referenced by the cache, so a new array cannot take its id and hit
    assert cache.get(_grid(), 0, lambda: 2) == 2


def test_a_cache_of_one_keeps_the_latest() -> None:
    cache: GridCache[object] = GridCache(1)
    a, b = _grid(), _grid()
    cache.get(a, 0, object)
    vb = cache.get(b, 0, object)
    assert len(cache) == 1 and cache.get(b, 0, object) is vb and cache.builds == 2


@pytest.mark.parametrize("size", [0, -1])
def test_bad_size_is_refused(size: int) -> None:
    with pytest.raises(ValueError, match="cache size"):
        GridCache(size)
