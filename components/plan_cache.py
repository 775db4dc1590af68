"""Per-plan data built once and shared: a least-recently-used cache keyed by a read-only grid's identity.

The planner, the experts and v1's planning band derive maps from a floor plan's free grid that take
100-600 ms to build (distance transforms, labels). A FloorPlan's grid is read-only, so its identity implies
its content; a writeable grid may change after the build and is never cached. A lockstep batch steps its
episodes in turn, and the held-out batch cycles through every held-out plan each step: the cache must hold
every (plan, key) pair a batch touches, or each step rebuilds every map (a first-in-first-out cache of 8
did so for v1's two band widths on the five held-out plans, 4x the episode cost).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")

DEFAULT_SIZE = 32
"""Entries per cache: above the plans x keys of any profile's lockstep batch (6 plans x 2 bands)."""


class GridCache(Generic[T]):
    """Least-recently-used values keyed by (identity of a read-only grid, a hashable key).

    An entry keeps its grid alive, so the grid's id cannot be reused by another array while cached.

    Args:
        size: most entries kept, >= 1.
    """

    def __init__(self, size: int = DEFAULT_SIZE) -> None:
        if size < 1:
            raise ValueError(f"cache size must be >= 1, got {size}")
        self.size = size
        self._entries: OrderedDict[tuple[int, Hashable], tuple[np.ndarray, T]] = OrderedDict()
        self.builds = 0
        """Values built so far (misses), for tests and benchmarks."""

    def get(self, grid: np.ndarray, key: Hashable, build: Callable[[], T]) -> T:
        """The cached value for (grid, key), or `build()`; cached only when `grid` is read-only.

        Args:
            grid: the array the value is derived from.
            key: every other input the value depends on.
            build: makes the value on a miss.

        Returns:
            The value.
        """
        k = (id(grid), key)
        hit = self._entries.get(k)
        if hit is not None and hit[0] is grid:
            self._entries.move_to_end(k)
            return hit[1]
        value = build()
        self.builds += 1
        if not grid.flags.writeable:
            self._entries[k] = (grid, value)
            self._entries.move_to_end(k)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        """Drop every entry."""
        self._entries.clear()
