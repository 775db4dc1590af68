"""Frontier exploration, the goal selection of expert pi1 (paper section III-B `subsec:experts`).

Frontier-based exploration (Yamauchi 1997): a frontier cell is a seen free cell 4-adjacent to an unseen
free cell. Frontier cells are found on the full grid with shifted-array operations, then grouped into
connected components on a grid of `block_px` blocks (8-connected), and components shorter than
`min_component_cells` are dropped. Each component's representative (its frontier cell nearest the
component centroid, moved onto the planner's safe grid) is scored by [MD]

    score = w_gain * gain - w_distance * distance - w_visits * visits

with gain the unseen free cells within the sensor radius over the disc area, distance the geodesic
distance from the robot over the largest candidate distance (Dijkstra on a coarse block grid), and visits
the robot's visit counts near the representative over the largest such sum [R for the normalizations].
A goal is held `goal_hold_steps`; a goal that was reached is not chosen again; a robot that made no
progress for `stall_steps` gets a random reachable goal; with no frontier left the goal is the least
visited reachable block (ties: the nearest). Every search is one pass over fixed-size arrays, so goal
selection always terminates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from components.experts.planner import PlanningMap, cell_of, reachable, snap_to_safe
from params.experts import FrontierParams, PlannerParams

_EIGHT = np.ones((3, 3), dtype=bool)
DISTANCE_CACHE_SIZE = 128
"""Sources whose geodesic distances a GeodesicGrid keeps (~23 MB on a 1.45 M-cell plan at 8 px blocks); 0
keeps none (the baseline of benchmarks/bench_explorer_scans.py)."""


def frontier_mask(seen: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Frontier cells: seen free cells with an unseen free 4-neighbour.

    Args:
        seen: (H, W) bool, cells ever inside the field of view.
        free: (H, W) bool, walkable cells of the floor plan.

    Returns:
        (H, W) bool frontier mask.
    """
    if seen.shape != free.shape or seen.ndim != 2:
        raise ValueError(f"seen and free must be the same (H, W), got {seen.shape} and {free.shape}")
    known = seen & free
    unknown = free & ~seen
    near = np.zeros_like(unknown)
    near[1:, :] |= unknown[:-1, :]
    near[:-1, :] |= unknown[1:, :]
    near[:, 1:] |= unknown[:, :-1]
    near[:, :-1] |= unknown[:, 1:]
    return known & near


def block_sum(a: np.ndarray, block: int) -> np.ndarray:
    """Sum of a grid over block x block tiles (the last row and column of tiles may be partial).

    Args:
        a: (H, W) array (bool counts as 0/1).
        block: tile side, cells.

    Returns:
        (ceil(H / block), ceil(W / block)) float64 sums.
    """
    H, W = a.shape
    Hb, Wb = -(-H // block), -(-W // block)
    if H % block or W % block:
        padded = np.zeros((Hb * block, Wb * block), dtype=a.dtype)
        padded[:H, :W] = a
        a = padded
    return a.reshape(Hb, block, Wb, block).sum(axis=(1, 3), dtype=np.float64)


Box = tuple[int, int, int, int]
"""(r0, r1, c0, c1): rows r0:r1 and columns c0:c1 of a grid."""


def nonzero_window(a: np.ndarray, grow: int = 0, align: int = 1, box: Box | None = None) -> Box | None:
    """Bounding box of a grid's nonzero cells, grown by `grow` cells and aligned outward to `align`.

    Frontier work reads only the seen part of a plan (and the visits only where the robot went), often a
    small part of it early in an episode; a computation restricted to this box equals the full-grid one,
    and so does one restricted to any larger box.

    Args:
        a: (H, W) array.
        grow: cells added on every side (clipped to the grid).
        align: the box's top-left corner is a multiple of it (so block grids of the box and of the whole
            grid coincide), >= 1.
        box: a box known to hold every nonzero cell of `a` (the environment keeps one as cells are seen
            or visited: `TrackingEnv.seen_box`), used instead of scanning the whole grid; an empty box
            (r1 <= r0 or c1 <= c0) means `a` has no nonzero cell. None scans.

    Returns:
        (r0, r1, c0, c1), rows r0:r1 and columns c0:c1; None if `a` has no nonzero cell.
    """
    H, W = a.shape
    if box is None:
        rows = np.flatnonzero(a.any(axis=1))
        if len(rows) == 0:
            return None
        cols = np.flatnonzero(a.any(axis=0))
        top, bottom, left, right = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    else:
        top, bottom, left, right = max(box[0], 0), min(box[1], H), max(box[2], 0), min(box[3], W)
        if bottom <= top or right <= left:
            return None
    r0, c0 = max(top - grow, 0), max(left - grow, 0)
    r0, c0 = r0 - r0 % align, c0 - c0 % align
    return r0, min(bottom + grow, H), c0, min(right + grow, W)


def block_sum_sparse(a: np.ndarray, block: int, box: Box | None = None) -> np.ndarray:
    """`block_sum` computed on the box of a's nonzero cells only (the same values, exactly).

    Args:
        a: (H, W) array, mostly zero.
        block: tile side, cells.
        box: a box holding every nonzero cell (`nonzero_window`), or None to find it.

    Returns:
        (ceil(H / block), ceil(W / block)) float64 sums.
    """
    H, W = a.shape
    out = np.zeros((-(-H // block), -(-W // block)), dtype=np.float64)
    win = nonzero_window(a, align=block, box=box)
    if win is not None:
        r0, r1, c0, c1 = win
        part = block_sum(a[r0:r1, c0:c1], block)
        out[r0 // block : r0 // block + part.shape[0], c0 // block : c0 // block + part.shape[1]] = part
    return out


def frontier_window(
    seen: np.ndarray, free: np.ndarray, align: int = 1, box: Box | None = None
) -> tuple[np.ndarray, int, int]:
    """The frontier mask on the box of the seen cells grown by one cell (every frontier cell's neighbours).

    Args:
        seen: (H, W) bool, cells ever inside the field of view.
        free: (H, W) bool, walkable cells.
        align: the box's top-left corner is a multiple of it.
        box: a box holding every seen cell (`nonzero_window`), or None to find it.

    Returns:
        (mask, r0, c0): the (h, w) bool frontier mask of the box (`frontier_mask` restricted to it) and its
        top-left cell; an empty mask at (0, 0) when nothing was seen.
    """
    win = nonzero_window(seen, grow=1, align=align, box=box)
    if win is None:
        return np.zeros((0, 0), dtype=bool), 0, 0
    r0, r1, c0, c1 = win
    return frontier_mask(seen[r0:r1, c0:c1], free[r0:r1, c0:c1]), r0, c0


@dataclass(frozen=True)
class Frontier:
    """One frontier component."""

    goal: np.ndarray
    """(2,) px, the representative on the safe grid (x, y)."""
    cells: int
    """Frontier length, cells (blocks x block_px)."""


def frontier_components(
    mask: np.ndarray,
    pmap: PlanningMap,
    p: FrontierParams,
    max_snap_px: float,
    origin: tuple[int, int] = (0, 0),
) -> list[Frontier]:
    """Group frontier cells into components on the block grid and pick one representative each.

    Args:
        mask: (h, w) bool frontier cells (`frontier_mask`), the whole plan or a box of it holding every
            frontier cell (`frontier_window`).
        pmap: planning map of the plan (representatives move onto its safe grid).
        p: frontier parameters (block_px, min_component_cells).
        max_snap_px: representatives farther than this from the safe grid are dropped, px.
        origin: (row, col) of mask's top-left cell in the plan, multiples of block_px.

    Returns:
        Frontier components at least min_component_cells long, in label order.
    """
    b = p.block_px
    r0, c0 = origin
    if r0 % b or c0 % b:
        raise ValueError(f"origin {origin} must be multiples of block_px {b}")
    blocks = block_sum(mask, b) > 0
    labels, n = ndimage.label(blocks, structure=_EIGHT)
    if n == 0:
        return []
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    ys, xs = np.nonzero(mask)
    lab = labels[ys // b, xs // b]
    cx = np.bincount(lab, weights=xs, minlength=n + 1)
    cy = np.bincount(lab, weights=ys, minlength=n + 1)
    cnt = np.bincount(lab, minlength=n + 1)
    out = []
    for k in range(1, n + 1):
        if sizes[k] * b < p.min_component_cells:
            continue
        members = np.flatnonzero(lab == k)
        mx, my = cx[k] / cnt[k], cy[k] / cnt[k]
        i = members[np.argmin((xs[members] - mx) ** 2 + (ys[members] - my) ** 2)]
        goal, moved = snap_to_safe(pmap, np.array([xs[i] + c0 + 0.5, ys[i] + r0 + 0.5]))
        if moved <= max_snap_px:
            out.append(Frontier(goal=goal, cells=int(sizes[k] * b)))
    return out


@dataclass(frozen=True, eq=False)
class GeodesicGrid:
    """A coarse 8-connected graph over blocks that hold a safe cell, for cheap geodesic distances."""

    block: int
    """Block side, px."""
    index: np.ndarray
    """(Hb, Wb) int64 node of each block, -1 for blocks without a safe cell."""
    graph: csr_matrix
    """Symmetric adjacency, edge weights in px."""
    _distances: dict[int, np.ndarray] = field(default_factory=dict, repr=False)
    """Distances from a source node, read-only, at most DISTANCE_CACHE_SIZE sources (see distances_from)."""

    @staticmethod
    def build(pmap: PlanningMap, block: int) -> GeodesicGrid:
        """The graph of a planning map's safe grid at `block` px resolution.

        Args:
            pmap: planning map.
            block: block side, px.

        Returns:
            The GeodesicGrid.
        """
        nb = block_sum(pmap.safe, block) > 0
        Hb, Wb = nb.shape
        index = np.full((Hb, Wb), -1, dtype=np.int64)
        n = int(nb.sum())
        index[nb] = np.arange(n)
        ys, xs = np.nonzero(nb)
        rows, cols, w = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            y2, x2 = ys + dy, xs + dx
            ok = (y2 < Hb) & (x2 >= 0) & (x2 < Wb)
            ok[ok] = nb[y2[ok], x2[ok]]
            rows.append(index[ys[ok], xs[ok]])
            cols.append(index[y2[ok], x2[ok]])
            w.append(np.full(int(ok.sum()), block * math.hypot(dy, dx)))
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        graph = csr_matrix(
            (np.concatenate([ww, ww]), (np.concatenate([r, c]), np.concatenate([c, r]))), (n, n)
        )
        return GeodesicGrid(block=block, index=index, graph=graph)

    def distances_from(self, xy: np.ndarray) -> np.ndarray:
        """Geodesic distance from a position to every block, px (inf where unreachable or not safe).

        Args:
            xy: (2,) px position (x, y); snapped to the nearest block with a safe cell.

        Returns:
            (Hb, Wb) float64 distances, px; read-only (shared between calls from the same block).
        """
        Hb, Wb = self.index.shape
        r = min(int(xy[1]) // self.block, Hb - 1)
        c = min(int(xy[0]) // self.block, Wb - 1)
        src = self.index[r, c]
        if src < 0:
            ys, xs = np.nonzero(self.index >= 0)
            k = np.argmin((ys - r) ** 2 + (xs - c) ** 2)
            src = self.index[ys[k], xs[k]]
        src = int(src)
        out = self._distances.get(src)
        if out is None:
            d = dijkstra(self.graph, indices=src)
            out = np.full((Hb, Wb), np.inf)
            valid = self.index >= 0
            out[valid] = d[self.index[valid]]
            out.flags.writeable = False
            # The graph never changes, so a source's distances are computed once per process: a robot
            # standing still or revisiting a block (the v1 world's deadlocks, every fallback) asks again.
            # First in, first out beyond the bound keeps memory fixed (~Hb * Wb * 8 bytes a source).
            if DISTANCE_CACHE_SIZE > 0:
                if len(self._distances) >= DISTANCE_CACHE_SIZE:
                    del self._distances[next(iter(self._distances))]
                self._distances[src] = out
        return out

    def lookup(self, dist: np.ndarray, xy: np.ndarray) -> float:
        """The distance of `distances_from` at a position, px."""
        Hb, Wb = dist.shape
        return float(dist[min(int(xy[1]) // self.block, Hb - 1), min(int(xy[0]) // self.block, Wb - 1)])


def _disc_sum(counts: np.ndarray, block: int, xy: np.ndarray, radius_px: float) -> float:
    """Sum of block counts whose block centre lies within radius_px of xy."""
    Hb, Wb = counts.shape
    rb = int(math.ceil(radius_px / block))
    cr, cc = int(xy[1]) // block, int(xy[0]) // block
    r0, r1 = max(cr - rb, 0), min(cr + rb + 1, Hb)
    c0, c1 = max(cc - rb, 0), min(cc + rb + 1, Wb)
    yy = (np.arange(r0, r1) + 0.5) * block - xy[1]
    xx = (np.arange(c0, c1) + 0.5) * block - xy[0]
    inside = yy[:, None] ** 2 + xx[None, :] ** 2 <= radius_px**2
    return float(counts[r0:r1, c0:c1][inside].sum())


def score_frontiers(
    frontiers: list[Frontier],
    dist: np.ndarray,
    geo: GeodesicGrid,
    unseen_blocks: np.ndarray,
    visit_blocks: np.ndarray,
    p: FrontierParams,
    sensor_radius_px: float,
) -> np.ndarray:
    """Score of each frontier: w_gain gain - w_distance distance - w_visits visits (normalized, see module).

    Args:
        frontiers: K candidate frontiers.
        dist: (Hb', Wb') geodesic distances from the robot (`GeodesicGrid.distances_from`), px.
        geo: the geodesic grid `dist` belongs to.
        unseen_blocks: (Hb, Wb) unseen free cells per frontier block (`block_sum`).
        visit_blocks: (Hb, Wb) visit counts per frontier block.
        p: frontier parameters (weights, block_px, visit_radius_px).
        sensor_radius_px: sensor range, px.

    Returns:
        (K,) float64 scores; -inf for unreachable frontiers.
    """
    b = p.block_px
    K = len(frontiers)
    d = np.array([geo.lookup(dist, f.goal) for f in frontiers])
    gain = np.array([_disc_sum(unseen_blocks, b, f.goal, sensor_radius_px) for f in frontiers])
    gain /= math.pi * sensor_radius_px**2
    vr = int(math.ceil(p.visit_radius_px / b))
    Hb, Wb = visit_blocks.shape
    vis = np.zeros(K)
    for k, f in enumerate(frontiers):
        r, c = int(f.goal[1]) // b, int(f.goal[0]) // b
        vis[k] = visit_blocks[
            max(r - vr, 0) : min(r + vr + 1, Hb), max(c - vr, 0) : min(c + vr + 1, Wb)
        ].sum()
    finite = np.isfinite(d)
    dmax = d[finite].max() if finite.any() else 1.0
    score = p.w_gain * gain - p.w_distance * d / max(dmax, 1.0) - p.w_visits * vis / max(vis.max(), 1.0)
    score[~finite] = -np.inf
    return score


@dataclass(frozen=True, eq=False)
class FrontierMap:
    """Per-plan data of the explorer, built once per plan."""

    free_blocks: np.ndarray
    """(Hb, Wb) float64 free cells per frontier block."""
    geo: GeodesicGrid
    """Coarse graph for geodesic distances."""
    safe_cells: np.ndarray
    """(N, 2) int64 (row, col) of every safe cell, for random recovery goals."""

    @staticmethod
    def build(free: np.ndarray, pmap: PlanningMap, p: FrontierParams) -> FrontierMap:
        """Per-plan explorer data.

        Args:
            free: (H, W) bool floor-plan free space.
            pmap: its planning map.
            p: frontier parameters (block_px, geodesic_block_px).

        Returns:
            The FrontierMap.
        """
        return FrontierMap(
            free_blocks=block_sum(free, p.block_px),
            geo=GeodesicGrid.build(pmap, p.geodesic_block_px),
            safe_cells=np.argwhere(pmap.safe),
        )


class FrontierExplorer:
    """Goal selection of pi1 with goal holding, stall recovery and the no-frontier fallback.

    State persists across steps (the held goal, the reached goals, recent positions), so this is a class.

    Args:
        p: frontier parameters.
        planner: planner parameters (goal_tolerance_px, goal_snap_px).
        sensor_radius_px: sensor range, px (the coverage gain radius).
        rng: source of random recovery goals.
    """

    def __init__(
        self, p: FrontierParams, planner: PlannerParams, sensor_radius_px: float, rng: np.random.Generator
    ) -> None:
        self.p = p
        self.planner = planner
        self.sensor_radius_px = float(sensor_radius_px)
        self.rng = rng
        self.reset()

    def reset(self) -> None:
        """Forget the held goal, the reached goals and the progress history (a new episode)."""
        self.goal: np.ndarray | None = None
        self.kind = "none"
        self._hold = 0
        self._done: list[np.ndarray] = []
        self._rejected: list[np.ndarray] = []
        self._positions: list[np.ndarray] = []

    def interrupt(self) -> None:
        """Drop the held goal and the progress history (another controller drove in between)."""
        self.goal = None
        self._hold = 0
        self._positions = []

    def reject(self, goal: np.ndarray) -> None:
        """Mark a goal the planner could not reach; it is not chosen again and a new goal is picked.

        Args:
            goal: (2,) px goal.
        """
        self._rejected.append(np.asarray(goal, dtype=np.float64).copy())
        self.goal = None
        self._hold = 0

    def observe(self, pose: np.ndarray) -> None:
        """Record the robot position of this step (once per step, before `select`).

        Args:
            pose: (3,) (x px, y px, theta rad).
        """
        self._positions.append(np.asarray(pose[:2], dtype=np.float64).copy())
        del self._positions[: -(self.p.stall_steps + 1)]

    def reached(self, goal: np.ndarray) -> None:
        """Mark a goal as reached: it is not chosen again, and the next `select` picks a new one.

        Args:
            goal: (2,) px goal.
        """
        self._done.append(np.asarray(goal, dtype=np.float64).copy())
        self.goal = None
        self._hold = 0

    def select(
        self,
        pose: np.ndarray,
        seen: np.ndarray,
        visits: np.ndarray,
        free: np.ndarray,
        pmap: PlanningMap,
        fmap: FrontierMap,
        seen_box: Box | None = None,
        visits_box: Box | None = None,
    ) -> np.ndarray:
        """The exploration goal for this step: the held one, or a newly scored one.

        Args:
            pose: (3,) (x px, y px, theta rad) robot pose.
            seen: (H, W) bool cells ever seen.
            visits: (H, W) visit counts.
            free: (H, W) bool floor-plan free space.
            pmap: planning map of the plan.
            fmap: explorer data of the plan.
            seen_box, visits_box: boxes holding every seen cell and every visited cell
                (`TrackingEnv.seen_box`, `visits_box`), which spare scanning the whole grid for them; None
                scans. The goal is the same either way.

        Returns:
            (2,) px goal (x, y) on the safe grid, reachable from the robot's component.
        """
        xy = np.asarray(pose[:2], dtype=np.float64)
        stalled = (
            len(self._positions) > self.p.stall_steps
            and float(np.hypot(*(self._positions[-1] - self._positions[0]))) < self.p.stall_dist_px
        )
        if self.goal is not None:
            if stalled:
                self._rejected.append(self.goal.copy())
            elif self._hold > 0:
                self._hold -= 1
                return self.goal
        if stalled:
            self._positions = []
            self.goal, self.kind = self._random_goal(xy, pmap, fmap), "recovery"
        else:
            self.goal, self.kind = self._best_goal(xy, seen, visits, free, pmap, fmap, (seen_box, visits_box))
        self._hold = self.p.goal_hold_steps - 1
        return self.goal

    def _excluded(self, g: np.ndarray) -> bool:
        tol = 2.0 * self.planner.goal_tolerance_px
        return any(float(np.hypot(*(g - h))) < tol for h in self._done + self._rejected)

    def _best_goal(self, xy, seen, visits, free, pmap, fmap, boxes, window=None) -> tuple[np.ndarray, str]:
        """The scored goal; `boxes` = (seen_box, visits_box) of `select`; `window` is
        `frontier_window(seen, free, align=block_px)` if the caller has it."""
        p = self.p
        seen_box, visits_box = boxes
        start, _ = snap_to_safe(pmap, xy)
        if window is None:
            window = frontier_window(seen, free, align=p.block_px, box=seen_box)
        mask, r0, c0 = window
        cands = [
            f
            for f in frontier_components(mask, pmap, p, 0.5 * self.sensor_radius_px, origin=(r0, c0))
            if reachable(pmap, start, f.goal) and not self._excluded(f.goal)
        ]
        dist = fmap.geo.distances_from(start)
        if cands:
            unseen = fmap.free_blocks - block_sum_sparse(seen & free, p.block_px, seen_box)
            visit_blocks = block_sum_sparse(visits, p.block_px, visits_box)
            score = score_frontiers(cands, dist, fmap.geo, unseen, visit_blocks, p, self.sensor_radius_px)
            k = int(np.argmax(score))
            if np.isfinite(score[k]):
                return cands[k].goal, "frontier"
        return self._least_visited_goal(start, visits, dist, pmap, fmap, visits_box), "least_visited"

    def _least_visited_goal(self, start, visits, dist, pmap, fmap, visits_box=None) -> np.ndarray:
        """Centre of the least visited reachable geodesic block (ties: nearest), not a reached goal."""
        geo = fmap.geo
        b = geo.block
        vb = block_sum_sparse(visits, b, visits_box)
        vb = ndimage.uniform_filter(vb, size=5, mode="nearest")
        Hb, Wb = dist.shape
        ok = np.isfinite(dist)
        ok[cell_of(pmap, start)[0] // b, cell_of(pmap, start)[1] // b] = False
        rows, cols = np.nonzero(ok)
        order = np.lexsort((dist[rows, cols], vb[rows, cols]))
        for i in order[:64]:
            g, moved = snap_to_safe(pmap, np.array([(cols[i] + 0.5) * b, (rows[i] + 0.5) * b]))
            if moved <= b and reachable(pmap, start, g) and not self._excluded(g):
                return g
        return self._random_goal(start, pmap, fmap)

    def _random_goal(self, xy, pmap, fmap) -> np.ndarray:
        """A uniformly random safe cell in the robot's component (at most 64 draws, else the start)."""
        start, _ = snap_to_safe(pmap, xy)
        cells = fmap.safe_cells
        for _ in range(64):
            r, c = cells[self.rng.integers(len(cells))]
            g = np.array([c + 0.5, r + 0.5])
            if reachable(pmap, start, g):
                return g
        return start
