"""The floor-plan value every part of the world shares.

Frame convention used everywhere in `components/`: image frame in px. A position is (x, y) with x the
column and y the row of the occupancy grid (y grows downward); a heading theta is measured from +x
towards +y. HouseExpo's y-up metres are flipped into this frame when rasterized.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FloorPlan:
    """A boolean free-space grid with where it came from."""

    name: str
    """Plan id: a HouseExpo id, a PNG stem, or `procedural-<seed>`."""
    free: np.ndarray
    """(H, W) bool, True where the cell is walkable; row = y px, column = x px."""
    px_per_m: float
    """Grid resolution, px per m."""
    source: str
    """'houseexpo', 'png' or 'procedural'."""

    def __post_init__(self) -> None:
        if not isinstance(self.free, np.ndarray) or self.free.dtype != np.bool_ or self.free.ndim != 2:
            raise TypeError(f"FloorPlan {self.name!r}: free must be a 2-D bool array")
        if not self.free.any():
            raise ValueError(f"FloorPlan {self.name!r}: the grid has no free cell")
        self.free.setflags(write=False)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in px."""
        return self.free.shape  # type: ignore[return-value]
