"""Random-walk targets y_t^(j) of paper section III-A: count, spawn rules and motion [MD].

- Count: N uniform in {n_min, ..., n_max}.
- Spawn: on cell centres whose clearance (Euclidean distance from the cell centre to the nearest obstacle
  cell centre, off-map counting as obstacle; `clearance_map`) is >= clearance_px, at least pairwise_px
  from every other target and robot_px from the robot; sequential rejection sampling.
- Motion: y_{t+1} = y_t + w_t, w_t ~ N(0, diag(sx^2, sy^2)) per step; a step whose end lies in an
  obstacle cell or off the map is rejected and the target stays.

Paired protocol: every function draws a fixed number of variates from its own generator, whatever the
robot does, so with separate spawn and motion streams the target trajectories depend only on the seed.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt

from params.world import TargetParams

__all__ = ["clearance_map", "random_walk_step", "sample_count", "spawn_targets"]

_BATCH = 256
"""Candidates drawn per rejection round (a fixed block, so the stream does not depend on timing)."""
_MAX_ROUNDS = 200
"""Rejection rounds per target before spawning is declared impossible."""


def clearance_map(free: np.ndarray) -> np.ndarray:
    """Distance from every cell centre to the nearest obstacle cell centre, off-map being obstacle.

    Args:
        free: (H, W) bool occupancy grid, True = free.

    Returns:
        (H, W) float64 px; 0 on obstacle cells.
    """
    if free.ndim != 2 or free.dtype != np.bool_:
        raise ValueError(f"free must be an (H, W) bool grid, got {free.dtype} {free.shape}")
    return distance_transform_edt(np.pad(free, 1, constant_values=False))[1:-1, 1:-1]


def sample_count(p: TargetParams, rng: np.random.Generator) -> int:
    """N uniform in {n_min, ..., n_max} [P].

    Args:
        p: target parameters.
        rng: the target spawn stream.

    Returns:
        The number of targets of the episode.
    """
    return int(rng.integers(p.n_min, p.n_max + 1))


def spawn_targets(
    clearance: np.ndarray, n: int, robot_xy: np.ndarray, p: TargetParams, rng: np.random.Generator
) -> np.ndarray:
    """Place n targets on cell centres that satisfy the clearance, pairwise and robot distances [MD].

    Args:
        clearance: (H, W) px from `clearance_map`.
        n: number of targets, >= 0.
        robot_xy: (2,) px robot position.
        p: target parameters (clearance_px, pairwise_px, robot_px).
        rng: the target spawn stream.

    Returns:
        (n, 2) float64 px positions (x, y).

    Raises:
        ValueError: if no cell has enough clearance, or a target cannot be placed after many draws.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    robot_xy = np.asarray(robot_xy, dtype=np.float64)
    if robot_xy.shape != (2,):
        raise ValueError(f"robot_xy must have shape (2,) px, got {robot_xy.shape}")
    cells = np.flatnonzero(clearance >= p.clearance_px)  # row-major, as np.nonzero orders them
    if cells.size == 0:
        raise ValueError(f"no cell has clearance >= {p.clearance_px} px from obstacles")
    # Candidates are gathered per draw, not stacked up front: (C, 2) floats of a plan's C ~ 10^6 cells
    # cost up to 0.16 s per episode; the same rng calls pick the same cells.
    W = clearance.shape[1]
    placed = np.empty((0, 2))
    for j in range(n):
        for _ in range(_MAX_ROUNDS):
            rows, cols = np.divmod(cells[rng.integers(0, cells.size, size=_BATCH)], W)
            c = np.stack([cols + 0.5, rows + 0.5], axis=1)  # (B, 2) px
            ok = np.hypot(*(c - robot_xy).T) >= p.robot_px
            if placed.shape[0]:
                gap = np.hypot(c[:, None, 0] - placed[None, :, 0], c[:, None, 1] - placed[None, :, 1])
                ok &= (gap >= p.pairwise_px).all(axis=1)
            if ok.any():
                placed = np.vstack([placed, c[np.argmax(ok)]])
                break
        else:
            raise ValueError(
                f"could not place target {j + 1} of {n} with clearance {p.clearance_px} px, pairwise "
                f"{p.pairwise_px} px and robot distance {p.robot_px} px after {_MAX_ROUNDS * _BATCH} draws"
            )
    return placed


def random_walk_step(
    free: np.ndarray,
    y: np.ndarray,
    p: TargetParams,
    rng: np.random.Generator,
    exist: np.ndarray | None = None,
) -> np.ndarray:
    """One random-walk step y + w, w ~ N(0, diag(step_std^2)), rejecting steps into obstacles [MD].

    Noise is drawn for every row (J x 2 normals), moved or not, so the stream never depends on the state.

    Args:
        free: (H, W) bool occupancy grid, True = free.
        y: (J, 2) px target positions.
        p: target parameters (step_std_px).
        rng: the target motion stream.
        exist: (J,) bool, rows that hold a target; other rows are returned unchanged. None = all rows.

    Returns:
        (J, 2) float64 px new positions (a new array).
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] != 2:
        raise ValueError(f"y must have shape (J, 2) px, got {y.shape}")
    exist = np.ones(y.shape[0], dtype=bool) if exist is None else np.asarray(exist, dtype=bool)
    if exist.shape != (y.shape[0],):
        raise ValueError(f"exist must have shape ({y.shape[0]},), got {exist.shape}")
    prop = y + rng.standard_normal(y.shape) * np.asarray(p.step_std_px, dtype=np.float64)
    H, W = free.shape
    ok = exist & np.isfinite(prop).all(axis=1)
    safe = np.where(ok[:, None], prop, 0.0)
    c, r = np.floor(safe[:, 0]).astype(np.int64), np.floor(safe[:, 1]).astype(np.int64)
    ok &= (c >= 0) & (c < W) & (r >= 0) & (r < H)
    ok[ok] = free[r[ok], c[ok]]
    return np.where(ok[:, None], prop, y)
