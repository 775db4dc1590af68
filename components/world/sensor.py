"""Field-of-view sensor: eq. (1) `eq:sensor_model`, z_t^(j) = H y_t^(j) + eta_t if p(y_t^(j)) in F(x_t).

F(x_t) is an occluded circular sector [MD]: radius ``radius_px``, full opening angle ``fov_rad`` centred on
the heading, cut by walls found by casting ``n_rays`` rays evenly spread over the opening angle (the first
ray on the heading - fov / 2, the last on heading + fov / 2). A point is visible iff it lies in the sector
and is closer than the occluding ray nearest to its bearing. H = I and eta ~ N(0, R), R = diag(std^2).

Discretization [R] (the price of precomputed tables, see `build_sensor_tables`):
- The sensor origin is the centre of the robot's cell (floor(x) + 0.5, floor(y) + 0.5), at most 0.71 px
  from the robot's position, for the rays, for the visible-cell mask and for `in_fov` alike, so a cell is
  in the mask iff `in_fov` holds at its centre.
- A ray is sampled every ``ray_step_px`` from the origin; its length is the distance of its first sample
  in an obstacle cell or off the map (off-map counts as obstacle), or ``radius_px`` if none.
- Bearings are quantized to ``heading_bins`` bins per turn (0.0015 rad at the default 4096): a ray's
  direction is rounded to the nearest bin edge, a point is in the sector iff the centre of its bearing bin
  is within fov / 2 of the heading, and its occluding ray is the ray nearest that bin centre.

Speed: the cell offsets of every ray sample and of every cell of the radius disc are precomputed once per
grid width (`build_sensor_tables`) as flat offsets into an obstacle-padded grid (`pad_grid`), so nothing
needs a bounds check. Casting is one gather of n_rays x radius / step samples; within each bearing bin
the disc cells are sorted by distance, so the visible cells are one prefix per bin and marking them costs
in proportion to their number.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from params.world import SensorParams

__all__ = [
    "SensorTables",
    "build_sensor_tables",
    "cast_rays",
    "cell_base",
    "in_fov",
    "measure",
    "measurement_cov",
    "pad_grid",
    "sensor_pad",
    "visible_cells",
    "visible_region",
]


def sensor_pad(p: SensorParams) -> int:
    """Obstacle border, px, that a padded grid needs so no ray sample or sector cell leaves it.

    Args:
        p: sensor parameters.

    Returns:
        ceil(radius_px + ray_step_px) + 2 cells.
    """
    return math.ceil(p.radius_px + p.ray_step_px) + 2


def pad_grid(free: np.ndarray, pad: int) -> np.ndarray:
    """The free grid with an obstacle border of ``pad`` cells on every side.

    Args:
        free: (H, W) bool, True = free.
        pad: border width, cells, >= 0.

    Returns:
        (H + 2 pad, W + 2 pad) bool, C-contiguous; cell (r, c) of ``free`` is (r + pad, c + pad).
    """
    if free.ndim != 2 or free.dtype != np.bool_:
        raise ValueError(f"free must be an (H, W) bool grid, got {free.dtype} {free.shape}")
    if pad < 0:
        raise ValueError(f"pad must be >= 0 cells, got {pad}")
    return np.ascontiguousarray(np.pad(free, pad, constant_values=False))


@dataclass(frozen=True)
class SensorTables:
    """Precomputed flat offsets for one sensor and one padded grid width (read-only arrays).

    Bearings are quantized into ``heading_bins`` bins per turn: bin b covers [b w, (b + 1) w),
    w = 2 pi / bins.
    """

    width: int
    """Width of the padded grid the offsets index, cells."""
    pad: int
    """Obstacle border the padded grid must have, cells (>= `sensor_pad`)."""
    rel_angles: np.ndarray
    """(n_rays,) rad, ray directions relative to the heading, -fov / 2 .. fov / 2."""
    ray_radii: np.ndarray
    """(n_s,) px, distance of every sample from the origin, ray_step_px .. >= radius_px."""
    ray_offsets: np.ndarray
    """(heading_bins, n_s) int64, flat offset from the origin's cell to each sample's cell, for a ray in
    the direction b w of each bin b."""
    bin_start: np.ndarray
    """(heading_bins + 1,) int64, cells of bin b are rows bin_start[b]:bin_start[b + 1] of the cell arrays."""
    lengths: np.ndarray
    """(L,) px, every ray length `cast_rays` can return: the sample radii below radius_px, then radius_px."""
    bin_count: np.ndarray
    """(heading_bins, L) int64, number of cells of bin b closer than lengths[i] to the origin."""
    cell_offsets: np.ndarray
    """(M,) int64, flat offsets from the origin's cell to every cell of the radius disc (the origin's
    own cell excluded), sorted by bin, then by distance."""


@functools.lru_cache(maxsize=8)
def _tables(
    radius: float, fov: float, n_rays: int, step: float, bins: int, width: int, pad: int
) -> SensorTables:
    n_s = math.ceil(radius / step)
    radii = step * np.arange(1, n_s + 1, dtype=np.float64)
    alpha = 2.0 * math.pi * np.arange(bins) / bins
    sx = np.floor(0.5 + radii[None, :] * np.cos(alpha)[:, None]).astype(np.int64)
    sy = np.floor(0.5 + radii[None, :] * np.sin(alpha)[:, None]).astype(np.int64)

    rc = math.ceil(radius)
    dy, dx = np.mgrid[-rc : rc + 1, -rc : rc + 1]
    dx, dy = dx.ravel().astype(np.float64), dy.ravel().astype(np.float64)
    dist = np.hypot(dx, dy)
    keep = (dist > 0) & (dist <= radius)
    dx, dy, dist = dx[keep], dy[keep], dist[keep]
    cbin = _bearing_bin(np.arctan2(dy, dx), bins)
    order = np.lexsort((dist, cbin))
    cbin, dist = cbin[order], dist[order]
    off = (dy * width + dx).astype(np.int64)[order]
    bin_start = np.searchsorted(cbin, np.arange(bins + 1), side="left").astype(np.int64)
    lengths = np.append(radii[radii < radius], radius)
    scale = 2.0 ** math.ceil(math.log2(radius + 2.0))  # a power of two, so bin * scale + dist is exact
    query = (np.arange(bins)[:, None] * scale + lengths[None, :]).ravel()
    below = np.searchsorted(cbin * scale + dist, query, side="left").reshape(bins, lengths.size)
    bin_count = below - bin_start[:-1, None]
    tables = SensorTables(
        width=width,
        pad=pad,
        rel_angles=np.linspace(-0.5 * fov, 0.5 * fov, n_rays),
        ray_radii=radii,
        ray_offsets=sy * width + sx,
        bin_start=bin_start,
        lengths=lengths,
        bin_count=bin_count,
        cell_offsets=off,
    )
    for a in (
        tables.rel_angles,
        tables.ray_radii,
        tables.ray_offsets,
        bin_start,
        lengths,
        bin_count,
        off,
    ):
        a.setflags(write=False)
    return tables


def _bearing_bin(angle: np.ndarray, bins: int) -> np.ndarray:
    """Bin index of bearings (rad, any real) in [0, bins); one formula for the tables and for `in_fov`."""
    return np.floor(angle * (bins / (2.0 * math.pi))).astype(np.int64) % bins


def _sector_bins(theta: float, p: SensorParams) -> tuple[np.ndarray, np.ndarray]:
    """Bins whose centre is within fov / 2 of the heading, and the nearest ray of each.

    Returns:
        (bins (nb,) int64 in [0, heading_bins), ray (nb,) int64 in [0, n_rays)).
    """
    w = 2.0 * math.pi / p.heading_bins
    half = 0.5 * p.fov_rad
    first = math.ceil((theta - half) / w - 0.5)
    last = math.floor((theta + half) / w - 0.5)
    b = np.arange(first, first + min(last - first + 1, p.heading_bins), dtype=np.int64)
    rel = (b + 0.5) * w - theta  # unwrapped, in [-half, half]
    ray = ((rel + half) * ((p.n_rays - 1) / p.fov_rad) + 0.5).astype(np.int64)
    return b % p.heading_bins, np.minimum(ray, p.n_rays - 1, out=ray)  # ray >= 0 since rel >= -half


def build_sensor_tables(p: SensorParams, width: int, pad: int) -> SensorTables:
    """Precompute ray and sector-cell offsets for a padded grid of the given width (cached).

    Args:
        p: sensor parameters.
        width: width of the padded grid, cells.
        pad: its obstacle border, cells; must be >= `sensor_pad(p)`.

    Returns:
        The tables (shared, read-only).

    Raises:
        ValueError: if the border is too narrow for the sensor radius.
    """
    if pad < sensor_pad(p):
        raise ValueError(f"padded grid border {pad} is below sensor_pad(p) = {sensor_pad(p)} cells")
    return _tables(p.radius_px, p.fov_rad, p.n_rays, p.ray_step_px, p.heading_bins, width, pad)


def cell_base(pose: np.ndarray, tables: SensorTables) -> int:
    """Flat index, in the padded grid, of the cell holding the robot.

    Args:
        pose: (3,) (x px, y px, theta rad) in unpadded map coordinates.
        tables: tables of the padded grid.

    Returns:
        (floor(y) + pad) * width + floor(x) + pad.
    """
    return (math.floor(pose[1]) + tables.pad) * tables.width + math.floor(pose[0]) + tables.pad


def cast_rays(free_pad: np.ndarray, pose: np.ndarray, p: SensorParams, tables: SensorTables) -> np.ndarray:
    """Occluding ray lengths of the sector F(x_t) of eq. (1) `eq:sensor_model`.

    Args:
        free_pad: (H + 2 pad, W + 2 pad) bool padded grid (`pad_grid`), C-contiguous.
        pose: (3,) (x px, y px, theta rad), the robot inside the unpadded map.
        p: sensor parameters.
        tables: `build_sensor_tables(p, free_pad.shape[1], pad)`.

    Returns:
        (n_rays,) float64 px: distance to the first obstacle sample along each ray, at most radius_px.
    """
    bins = p.heading_bins
    b = np.rint((pose[2] + tables.rel_angles) * (bins / (2.0 * math.pi))).astype(np.int64) % bins
    samples = free_pad.reshape(-1)[cell_base(pose, tables) + tables.ray_offsets[b]]  # (n_rays, n_s)
    first = samples.argmin(axis=1)
    hit = ~samples[np.arange(samples.shape[0]), first]
    return np.where(hit, np.minimum(tables.ray_radii[first], p.radius_px), p.radius_px)


def visible_cells(
    pose: np.ndarray, ray_lengths: np.ndarray, p: SensorParams, tables: SensorTables
) -> np.ndarray:
    """Flat padded-grid indices of the cells in the visible region of eq. (1) `eq:sensor_model`.

    A cell is visible iff `in_fov` holds at its centre; the robot's own cell always is. Within each bearing
    bin the cells are sorted by distance, so the visible ones are a prefix whose length is tabulated per
    (bin, ray length), and the gather costs in proportion to the number of visible cells.

    Args:
        pose: (3,) (x px, y px, theta rad), the robot inside the unpadded map.
        ray_lengths: (n_rays,) px from `cast_rays` (only its tabulated values are accepted).
        p: sensor parameters.
        tables: tables of the padded grid.

    Returns:
        (n,) int64 flat indices into the padded grid, the robot's cell first, without repeats.

    Raises:
        ValueError: if a ray length is not one that `cast_rays` returns.
    """
    b, ray = _sector_bins(float(pose[2]), p)
    start = tables.bin_start[b]
    li = np.searchsorted(tables.lengths, ray_lengths)
    if li.max() >= tables.lengths.size or not np.array_equal(tables.lengths[li], ray_lengths):
        raise ValueError("ray_lengths must come from cast_rays (one of the tabulated sample radii)")
    counts = tables.bin_count[b, li[ray]]
    total = int(counts.sum())
    base = cell_base(pose, tables)
    out = np.empty(total + 1, dtype=np.int64)
    out[0] = base
    if total:
        shift = np.repeat(start - (np.cumsum(counts) - counts), counts)
        shift += np.arange(total)
        np.add(tables.cell_offsets[shift], base, out=out[1:])
    return out


def in_fov(points: np.ndarray, pose: np.ndarray, ray_lengths: np.ndarray, p: SensorParams) -> np.ndarray:
    """The condition p(y) in F(x_t) of eq. (1) `eq:sensor_model`, for a batch of points.

    Bearings are taken from the origin (the centre of the robot's cell) and quantized like the tables:
    a point is in the sector iff the centre of its bearing bin is within fov / 2 of the heading, and its
    occluding ray is the one nearest that bin centre.

    Args:
        points: (J, 2) px positions (x, y); NaN rows are not visible.
        pose: (3,) (x px, y px, theta rad) robot pose.
        ray_lengths: (n_rays,) px from `cast_rays` at this pose.
        p: sensor parameters.

    Returns:
        (J,) bool, True iff the point is in the sector, within radius_px, and closer than its ray.

    Raises:
        ValueError: on a malformed ``points`` or ``ray_lengths``.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points must have shape (J, 2) px, got {points.shape}")
    if ray_lengths.shape != (p.n_rays,):
        raise ValueError(f"ray_lengths must have shape ({p.n_rays},) px, got {ray_lengths.shape}")
    finite = np.isfinite(points).all(axis=1)
    pts = np.where(finite[:, None], points, 0.0)
    ox, oy = math.floor(pose[0]) + 0.5, math.floor(pose[1]) + 0.5
    rx, ry = pts[:, 0] - ox, pts[:, 1] - oy
    d = np.hypot(rx, ry)
    w = 2.0 * math.pi / p.heading_bins
    half = 0.5 * p.fov_rad
    centre = (_bearing_bin(np.arctan2(ry, rx), p.heading_bins) + 0.5) * w
    rel = (centre - pose[2] + math.pi) % (2.0 * math.pi) - math.pi
    inside = finite & (np.abs(rel) <= half) & (d <= p.radius_px)
    k = np.minimum(((rel + half) * ((p.n_rays - 1) / p.fov_rad) + 0.5).astype(np.int64), p.n_rays - 1)
    np.maximum(k, 0, out=k)
    own = finite & (d < 0.5)  # the origin's cell is always visible; d < 0.5 stays inside it
    return own | (inside & (d < ray_lengths[k]))


def measurement_cov(p: SensorParams) -> np.ndarray:
    """R of eq. (1) `eq:sensor_model` as the filters assume it: diag(meas_std_px^2), or diag(filter_var_px2).

    Args:
        p: sensor parameters (meas_std_px, filter_var_px2).

    Returns:
        (2, 2) float64, px^2.
    """
    if p.filter_var_px2 is not None:
        return np.diag(np.asarray(p.filter_var_px2, dtype=np.float64))
    return np.diag(np.square(np.asarray(p.meas_std_px, dtype=np.float64)))


def measure(y: np.ndarray, p: SensorParams, rng: np.random.Generator) -> np.ndarray:
    """z = H y + eta, eta ~ N(0, R), H = I (eq. (1) `eq:sensor_model`), for every row of ``y``.

    The same number of normals is drawn whatever is visible, so the noise stream depends only on its seed.
    With meas_std_px = (0, 0) (MATT-Diff v1's exact measurements) they are still drawn, and z = y exactly.

    Args:
        y: (J, 2) px true positions.
        p: sensor parameters (meas_std_px).
        rng: the sensor's random stream.

    Returns:
        (J, 2) float64 px measurements.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] != 2:
        raise ValueError(f"y must have shape (J, 2) px, got {y.shape}")
    return y + rng.standard_normal(y.shape) * np.asarray(p.meas_std_px, dtype=np.float64)


def visible_region(free: np.ndarray, pose: np.ndarray, p: SensorParams) -> tuple[np.ndarray, np.ndarray]:
    """The occluded sector F(x_t) of eq. (1) `eq:sensor_model` on an unpadded grid (the convenient path).

    Pads the grid and looks up the tables on every call; the environment keeps a padded grid instead.

    Args:
        free: (H, W) bool occupancy grid, True = free.
        pose: (3,) (x px, y px, theta rad), inside the map.
        p: sensor parameters.

    Returns:
        (ray_lengths, mask): (n_rays,) px occluding ray lengths and (H, W) bool visible cells.

    Raises:
        ValueError: if the pose is not finite or lies outside the map.
    """
    pose = np.asarray(pose, dtype=np.float64)
    H, W = free.shape
    if pose.shape != (3,) or not np.isfinite(pose).all() or not (0 <= pose[0] < W and 0 <= pose[1] < H):
        raise ValueError(f"pose must be a finite (3,) array inside the {W} x {H} px map, got {pose!r}")
    pad = sensor_pad(p)
    free_pad = pad_grid(free, pad)
    tables = build_sensor_tables(p, free_pad.shape[1], pad)
    lengths = cast_rays(free_pad, pose, p, tables)
    mask_pad = np.zeros(free_pad.size, dtype=bool)
    mask_pad[visible_cells(pose, lengths, p, tables)] = True
    return lengths, mask_pad.reshape(free_pad.shape)[pad : pad + H, pad : pad + W].copy()
