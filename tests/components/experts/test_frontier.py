"""Frontier detection and goal selection (`components/experts/frontier.py`).

Cases: the frontier mask and block sums against plain loops; small components are dropped; with
everything seen the explorer falls back to the least visited region and terminates; a stalled robot gets a
recovery goal; a reached goal is not chosen again; the work windowed to the seen box (and to the visited
box) equals the full-grid work exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from components.experts.experts import plan_maps
from components.experts.frontier import (
    DISTANCE_CACHE_SIZE,
    FrontierExplorer,
    GeodesicGrid,
    block_sum,
    block_sum_sparse,
    frontier_components,
    frontier_mask,
    frontier_window,
    nonzero_window,
)
from components.experts.planner import reachable, snap_to_safe
from params.experts import ExpertParams, FrontierParams
from params.world import WorldParams


def _rooms() -> np.ndarray:
    free = np.zeros((120, 200), dtype=bool)
    free[5:115, 5:95] = True
    free[5:115, 105:195] = True
    free[50:70, 95:105] = True
    free.setflags(write=False)
    return free


def test_frontier_mask_matches_a_plain_loop() -> None:
    rng = np.random.default_rng(0)
    free = rng.random((25, 30)) > 0.2
    seen = rng.random((25, 30)) > 0.5
    got = frontier_mask(seen, free)
    H, W = free.shape
    for y in range(H):
        for x in range(W):
            nb = [(y + dy, x + dx) for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1))]
            want = (
                seen[y, x]
                and free[y, x]
                and any(0 <= a < H and 0 <= b < W and free[a, b] and not seen[a, b] for a, b in nb)
            )
            assert got[y, x] == want
    assert got.any()


@pytest.mark.parametrize("block", [1, 3, 4])
def test_block_sum_matches_a_plain_loop(block: int) -> None:
    a = np.random.default_rng(1).random((11, 14))
    got = block_sum(a, block)
    for i in range(got.shape[0]):
        for j in range(got.shape[1]):
            assert got[i, j] == pytest.approx(
                a[i * block : (i + 1) * block, j * block : (j + 1) * block].sum()
            )


def test_small_components_are_dropped() -> None:
    free = _rooms()
    maps = plan_maps(free, ExpertParams(), WorldParams())
    mask = np.zeros_like(free)
    mask[20, 20:80] = True
    mask[90, 30:36] = True
    comps = frontier_components(mask, maps.pmap, FrontierParams(min_component_cells=20), 100.0)
    assert len(comps) == 1
    assert comps[0].cells >= 60
    assert abs(comps[0].goal[1] - 20.5) < 8 and 40 < comps[0].goal[0] < 60


def _explorer(seed: int = 0) -> tuple[FrontierExplorer, object]:
    p = ExpertParams()
    maps = plan_maps(_rooms(), p, WorldParams())
    return FrontierExplorer(p.frontier, p.planner, 200.0, np.random.default_rng(seed)), maps


def test_frontier_goal_points_at_the_unseen_room() -> None:
    ex, maps = _explorer()
    seen = np.zeros_like(maps.free)
    seen[:, :100] = True
    pose = np.array([30.5, 60.5, 0.0])
    ex.observe(pose)
    g = ex.select(pose, seen, np.zeros(seen.shape, np.float32), maps.free, maps.pmap, maps.fmap)
    assert ex.kind == "frontier"
    assert 85 < g[0] < 105 and 45 < g[1] < 75


def test_all_seen_falls_back_to_least_visited_and_terminates() -> None:
    ex, maps = _explorer()
    seen = np.ones_like(maps.free)
    visits = np.zeros(seen.shape, np.float32)
    visits[:, :100] = 50.0
    pose = np.array([30.5, 60.5, 0.0])
    goals = []
    for _ in range(5):
        ex.observe(pose)
        g = ex.select(pose, seen, visits, maps.free, maps.pmap, maps.fmap)
        goals.append(g)
        ex.reached(g)
    assert ex.kind == "least_visited"
    assert all(g[0] > 100 for g in goals)
    assert all(reachable(maps.pmap, snap_to_safe(maps.pmap, pose[:2])[0], g) for g in goals)
    assert len({tuple(g) for g in goals}) == 5


def test_stall_gives_a_recovery_goal() -> None:
    ex, maps = _explorer(seed=3)
    seen = np.zeros_like(maps.free)
    seen[:, :100] = True
    pose = np.array([30.5, 60.5, 0.0])
    kinds = []
    for _ in range(ex.p.stall_steps + 2):
        ex.observe(pose)
        ex.select(pose, seen, np.zeros(seen.shape, np.float32), maps.free, maps.pmap, maps.fmap)
        kinds.append(ex.kind)
    assert kinds[0] == "frontier"
    assert "recovery" in kinds


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    shape=st.tuples(st.integers(1, 40), st.integers(1, 40)),
    box=st.tuples(st.floats(0, 1), st.floats(0, 1), st.floats(0, 1), st.floats(0, 1)),
    align=st.sampled_from([1, 3, 4, 8]),
)
def test_windowed_frontier_work_equals_the_full_grid(seed, shape, box, align) -> None:
    rng = np.random.default_rng(seed)
    H, W = shape
    free = rng.random(shape) > 0.3
    seen = np.zeros(shape, dtype=bool)
    r0, r1 = sorted((int(box[0] * H), int(box[1] * H)))
    c0, c1 = sorted((int(box[2] * W), int(box[3] * W)))
    seen[r0 : r1 + 1, c0 : c1 + 1] = rng.random((min(r1 + 1, H) - r0, min(c1 + 1, W) - c0)) > 0.4
    full = frontier_mask(seen, free)
    mask, y0, x0 = frontier_window(seen, free, align=align)
    assert y0 % align == 0 and x0 % align == 0
    placed = np.zeros(shape, dtype=bool)
    placed[y0 : y0 + mask.shape[0], x0 : x0 + mask.shape[1]] = mask
    np.testing.assert_array_equal(placed, full)
    # The v1 explorer labels the aligned window and hands it to the fallback: labels are numbered in raster
    # order, and the rows and columns alignment adds above and to the left hold no frontier cell, so every
    # frontier cell gets the label it gets in the unaligned window (mattdiff_v1.V1NearestFrontierExplorer).
    plain, p0, q0 = frontier_window(seen, free)
    eight = np.ones((3, 3), dtype=bool)
    la, na = ndimage.label(mask, structure=eight)
    lp, npl = ndimage.label(plain, structure=eight)
    assert na == npl
    placed_a = np.zeros(shape, dtype=np.int64)
    placed_a[y0 : y0 + la.shape[0], x0 : x0 + la.shape[1]] = la
    placed_p = np.zeros(shape, dtype=np.int64)
    placed_p[p0 : p0 + lp.shape[0], q0 : q0 + lp.shape[1]] = lp
    np.testing.assert_array_equal(placed_a, placed_p)
    visits = np.where(seen, rng.integers(0, 5, shape), 0).astype(np.float32)
    # Any box that holds every nonzero cell (the environment's seen_box / visits_box, which may be larger
    # and reach past the grid) gives the same frontier cells, labels and block sums as the scan.
    tight = nonzero_window(seen)
    big = None if tight is None else (tight[0] - 2, tight[1] + 3, tight[2] - 1, tight[3] + 5)
    boxed, b0, d0 = frontier_window(seen, free, align=align, box=big if big else (0, 0, 0, 0))
    placed_b = np.zeros(shape, dtype=bool)
    placed_b[b0 : b0 + boxed.shape[0], d0 : d0 + boxed.shape[1]] = boxed
    np.testing.assert_array_equal(placed_b, full)
    lb, nb = ndimage.label(boxed, structure=eight)
    assert nb == na
    placed_l = np.zeros(shape, dtype=np.int64)
    placed_l[b0 : b0 + lb.shape[0], d0 : d0 + lb.shape[1]] = lb
    np.testing.assert_array_equal(placed_l, placed_p)
    for block in (1, 3, align):
        np.testing.assert_array_equal(block_sum_sparse(visits, block), block_sum(visits, block))
        np.testing.assert_array_equal(block_sum_sparse(seen & free, block), block_sum(seen & free, block))
        if big is not None:
            np.testing.assert_array_equal(block_sum_sparse(visits, block, big), block_sum(visits, block))


def test_nonzero_window_grows_aligns_and_sees_nothing_in_an_empty_grid() -> None:
    a = np.zeros((20, 30), dtype=bool)
    assert nonzero_window(a) is None
    a[5:7, 9] = True
    assert nonzero_window(a) == (5, 7, 9, 10)
    assert nonzero_window(a, grow=1) == (4, 8, 8, 11)
    assert nonzero_window(a, grow=1, align=4) == (4, 8, 8, 11)
    assert nonzero_window(a, grow=2, align=4) == (0, 9, 4, 12)
    a[19, 29] = True
    assert nonzero_window(a, grow=3) == (2, 20, 6, 30)
    # a given box replaces the scan, clipped to the grid; an empty one means nothing is nonzero
    assert nonzero_window(a, grow=1, box=(-3, 40, 2, 12)) == (0, 20, 1, 13)
    assert nonzero_window(a, box=(5, 5, 0, 30)) is None


def test_frontier_components_of_a_window_equal_the_full_grid() -> None:
    free = _rooms()
    maps = plan_maps(free, ExpertParams(), WorldParams())
    p = FrontierParams(min_component_cells=20)
    seen = np.zeros_like(free)
    seen[30:80, 20:90] = True
    full = frontier_components(frontier_mask(seen, free), maps.pmap, p, 100.0)
    mask, r0, c0 = frontier_window(seen, free, align=p.block_px)
    part = frontier_components(mask, maps.pmap, p, 100.0, origin=(r0, c0))
    assert len(full) == len(part) > 0
    for f, g in zip(full, part, strict=True):
        np.testing.assert_array_equal(f.goal, g.goal)
        assert f.cells == g.cells
    with pytest.raises(ValueError, match="multiples of block_px"):
        frontier_components(mask, maps.pmap, p, 100.0, origin=(r0 + 1, c0))


def test_geodesic_distances_are_computed_once_per_source_and_stay_exact() -> None:
    maps = plan_maps(_rooms(), ExpertParams(), WorldParams())
    geo = GeodesicGrid.build(maps.pmap, 4)
    fresh = GeodesicGrid(block=geo.block, index=geo.index, graph=geo.graph)
    a = geo.distances_from(np.array([30.5, 60.5]))
    same_block = geo.distances_from(np.array([29.5, 61.5]))
    assert same_block is a  # the second call in the block is the cached array
    assert not a.flags.writeable  # callers cannot spoil later calls
    np.testing.assert_array_equal(a, fresh.distances_from(np.array([30.5, 60.5])))
    src = geo.index[60 // 4, 30 // 4]
    d = dijkstra(geo.graph, indices=int(src))
    np.testing.assert_array_equal(a[geo.index >= 0], d[geo.index[geo.index >= 0]])
    other = geo.distances_from(np.array([150.5, 60.5]))
    assert not np.array_equal(other, a)
    rows, cols = np.nonzero(geo.index >= 0)
    for r, c in zip(rows[: DISTANCE_CACHE_SIZE + 10], cols[: DISTANCE_CACHE_SIZE + 10], strict=True):
        geo.distances_from(np.array([(c + 0.5) * 4, (r + 0.5) * 4]))
    assert len(geo._distances) == DISTANCE_CACHE_SIZE  # bounded: the oldest sources are dropped
