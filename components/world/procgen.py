"""Procedural floor plans in HouseExpo format, so a fresh clone runs with no download.

A house rectangle is split recursively (binary space partition) into `p.rooms` rooms. Each split adds
one interior wall `p.wall_m` thick across the room being split, with one door gap `p.door_m` wide, so
the rooms stay one connected free region. As in HouseExpo [HE], walls are not drawn: the plan is a
single polygon of free space (`verts`, metres, y-up, 0.01 m grid, clockwise, open list), and walls are
the notches its outline goes around.

The outline is built exactly: free space is painted on a 1 cm lattice and its boundary is traced along
cell edges, so every vertex lies on the 0.01 m grid and rasterizing the JSON at 100 px/m gives back the
painted lattice cell for cell.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from params.world import ProceduralPlanParams

_ORIGIN_M = 0.1
"""Offset of the house's lower-left corner, m: HouseExpo frames put `bbox.min` near (0.1, 0.1) [HE]."""

_CM_PER_M = 100

_ATTEMPTS = 50
"""Split sequences tried (drawing on, from the same generator) before a room count counts as infeasible."""


@dataclass(frozen=True)
class _Room:
    """An axis-aligned room between split lines (or house edges), integer cm, y-up."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def area(self) -> int:
        return (self.x1 - self.x0) * (self.y1 - self.y0)


@dataclass(frozen=True)
class _Wall:
    """An interior wall centred on a split line, with one door gap; integer cm, y-up."""

    axis: Literal["x", "y"]
    """'x': the wall lies on the line x = `at` and runs along y; 'y': on y = `at`, running along x."""
    at: int
    """Coordinate of the split line, cm."""
    lo: int
    """Start of the wall along its run, cm (a split line or a house edge)."""
    hi: int
    """End of the wall along its run, cm."""
    door_lo: int
    """Start of the door gap along the run, cm."""
    door_hi: int
    """End of the door gap along the run, cm."""


def generate_plan(seed: int, p: ProceduralPlanParams) -> dict:
    """One procedural house as HouseExpo JSON; deterministic for a seed.

    Args:
        seed: seeds `np.random.default_rng`; the same seed and params give identical JSON.
        p: generator params (house size, room count, wall thickness, door width, clearance).

    Returns:
        Dict with `id` ('procedural-<seed>'), `verts` (list of [x, y] m, 2 decimals, one simple clockwise
        polygon of free space), `bbox` ({'min': [x, y], 'max': [x, y]} of verts), `room_num` (= p.rooms)
        and `room_category` ({'Room': [[x0, y0, x1, y1], ...]} room boxes between wall centre lines, m).

    Raises:
        ValueError: if the walls or doors round to zero cm, or `p.rooms` rooms wide enough for a door
            cannot be fitted into the house.
    """
    rng = np.random.default_rng(seed)
    rooms, walls = _layout(rng, p)
    free = _paint(rooms, walls, p)
    corners = _trace_outline(free)
    origin = round(_ORIGIN_M * _CM_PER_M)
    verts = [[round((origin + x) / _CM_PER_M, 2), round((origin + y) / _CM_PER_M, 2)] for x, y in corners]
    xs = [v[0] for v in verts]
    ys = [v[1] for v in verts]
    boxes = [
        [round((origin + r.x0) / _CM_PER_M, 2), round((origin + r.y0) / _CM_PER_M, 2)]
        + [round((origin + r.x1) / _CM_PER_M, 2), round((origin + r.y1) / _CM_PER_M, 2)]
        for r in rooms
    ]
    return {
        "id": f"procedural-{seed}",
        "room_num": len(rooms),
        "bbox": {"min": [min(xs), min(ys)], "max": [max(xs), max(ys)]},
        "verts": verts,
        "room_category": {"Room": boxes},
    }


def _layout(rng: np.random.Generator, p: ProceduralPlanParams) -> tuple[list[_Room], list[_Wall]]:
    """Split the house into `p.rooms` rooms; every split wall gets one door.

    A room is split across its longer side when it can be (else its shorter side), at a position drawn
    uniformly from the middle 40% of that side where allowed. Every room keeps both sides >= door + 2 *
    (wall + clearance), so a later wall always has room for its door, and a new wall never ends within
    `clearance` of a door in the wall it meets (that door would be narrowed). The room to split is drawn
    with probability proportional to its area. A sequence that runs out of splittable rooms early is
    discarded and a new one drawn from the same generator, so the result stays a function of the seed.
    """
    W = round(p.width_m * _CM_PER_M)
    H = round(p.height_m * _CM_PER_M)
    t = round(p.wall_m * _CM_PER_M)
    d = round(p.door_m * _CM_PER_M)
    c = round(p.clearance_m * _CM_PER_M)
    if t < 1:
        raise ValueError(f"procedural.wall_m = {p.wall_m} m rounds to 0 cm; walls live on a 1 cm lattice")
    min_side = d + 2 * (t + c)
    if min(W, H) < min_side:
        raise ValueError(
            f"procedural house {p.width_m} x {p.height_m} m is narrower than one room with a door "
            f"({min_side / _CM_PER_M} m = door_m + 2 * (wall_m + clearance_m))"
        )
    most = 0
    for _ in range(_ATTEMPTS):
        rooms, walls = _try_layout(rng, _Room(0, 0, W, H), p.rooms, min_side, t, d, c)
        if len(rooms) == p.rooms:
            return rooms, walls
        most = max(most, len(rooms))
    raise ValueError(
        f"cannot fit {p.rooms} rooms with sides >= {min_side / _CM_PER_M} m into a {p.width_m} x "
        f"{p.height_m} m house (at best {most} in {_ATTEMPTS} tries); "
        "lower procedural.rooms or enlarge the house"
    )


def _try_layout(
    rng: np.random.Generator, house: _Room, n_rooms: int, min_side: int, t: int, d: int, c: int
) -> tuple[list[_Room], list[_Wall]]:
    """One random split sequence; stops early (fewer than `n_rooms` rooms) when no room can split."""
    rooms = [house]
    walls: list[_Wall] = []
    while len(rooms) < n_rooms:
        options = [(i, *_split_options(room, walls, min_side, t, c)) for i, room in enumerate(rooms)]
        options = [o for o in options if o[2].size]
        if not options:
            break
        areas = np.array([rooms[o[0]].area for o in options], dtype=np.float64)
        i, axis, positions = options[int(rng.choice(len(options), p=areas / areas.sum()))]
        room = rooms[i]
        at = int(rng.choice(positions))
        lo, hi = (room.y0, room.y1) if axis == "x" else (room.x0, room.x1)
        door_lo = int(rng.integers(lo + t + c, hi - t - c - d + 1))
        walls.append(_Wall(axis, at, lo, hi, door_lo, door_lo + d))
        if axis == "x":
            halves = [_Room(room.x0, room.y0, at, room.y1), _Room(at, room.y0, room.x1, room.y1)]
        else:
            halves = [_Room(room.x0, room.y0, room.x1, at), _Room(room.x0, at, room.x1, room.y1)]
        rooms[i : i + 1] = halves
    return rooms, walls


def _split_options(
    room: _Room, walls: list[_Wall], min_side: int, t: int, c: int
) -> tuple[Literal["x", "y"], np.ndarray]:
    """Axis and allowed split-line positions (cm) for one room; an empty array when it cannot split."""
    width, height = room.x1 - room.x0, room.y1 - room.y0
    axes: list[Literal["x", "y"]] = ["x", "y"] if width >= height else ["y", "x"]
    for axis in axes:
        a0, a1 = (room.x0, room.x1) if axis == "x" else (room.y0, room.y1)
        ends = (room.y0, room.y1) if axis == "x" else (room.x0, room.x1)
        length = a1 - a0
        inset = max(min_side, round(0.3 * length))
        if a0 + inset > a1 - inset:
            inset = min_side
        positions = np.arange(a0 + inset, a1 - inset + 1)
        keep = np.ones(positions.size, dtype=bool)
        # The new wall ends on the walls at its two ends (perpendicular to it): keep clear of their doors.
        for w in walls:
            if w.axis != axis and w.at in ends:
                keep &= (positions <= w.door_lo - t - c) | (positions >= w.door_hi + t + c)
        if keep.any():
            return axis, positions[keep]
    return axes[0], np.zeros(0, dtype=np.int64)


def _paint(rooms: list[_Room], walls: list[_Wall], p: ProceduralPlanParams) -> np.ndarray:
    """Free space on the 1 cm lattice: (H_cm, W_cm) bool, row i = y in [i, i+1) cm (y-up), col j = x."""
    W = max(r.x1 for r in rooms)
    H = max(r.y1 for r in rooms)
    t = round(p.wall_m * _CM_PER_M)
    free = np.ones((H, W), dtype=bool)
    for w in walls:
        band = slice(w.at - t // 2, w.at - t // 2 + t)
        run, door = slice(w.lo, w.hi), slice(w.door_lo, w.door_hi)
        if w.axis == "x":
            free[run, band] = False
            free[door, band] = True
        else:
            free[band, run] = False
            free[band, door] = True
    return free


def _trace_outline(free: np.ndarray) -> list[tuple[int, int]]:
    """Corners of the boundary of a simply connected set of lattice cells, clockwise (y-up), integer cm.

    Every cell side between a free cell and an obstacle cell (or the outside) becomes a unit edge directed
    with the free cell on its right. For one simply connected region with no two free cells touching only
    at a corner, these edges form a single cycle, followed here; collinear points are dropped. The cycle
    starts at the lowest, then leftmost corner.

    Args:
        free: (H, W) bool, row i = y in [i, i+1), column j = x in [j, j+1).

    Returns:
        (x, y) lattice corners of the outline, open list.
    """
    H, W = free.shape
    g = np.pad(free, 1)
    inner = g[1:-1, 1:-1]
    iy, ix = np.mgrid[0:H, 0:W]
    starts, ends = [], []
    # (neighbour is obstacle) -> unit edge from start to end corner, free cell on the right
    for blocked, (sx, sy), (ex, ey) in (
        (inner & ~g[:-2, 1:-1], (1, 0), (0, 0)),  # below: runs -x along y = i
        (inner & ~g[2:, 1:-1], (0, 1), (1, 1)),  # above: runs +x along y = i + 1
        (inner & ~g[1:-1, :-2], (0, 0), (0, 1)),  # left: runs +y along x = j
        (inner & ~g[1:-1, 2:], (1, 1), (1, 0)),  # right: runs -y along x = j + 1
    ):
        jy, jx = iy[blocked], ix[blocked]
        starts.append(np.stack([jx + sx, jy + sy], axis=1))
        ends.append(np.stack([jx + ex, jy + ey], axis=1))
    start = np.concatenate(starts)
    end = np.concatenate(ends)
    key_start = start[:, 1] * (W + 1) + start[:, 0]
    key_end = end[:, 1] * (W + 1) + end[:, 0]
    order = np.argsort(key_start, kind="stable")
    sorted_keys = key_start[order]
    if np.any(sorted_keys[1:] == sorted_keys[:-1]):
        raise AssertionError("free cells touch only at a corner; the outline would pinch there")
    nxt = order[np.searchsorted(sorted_keys, key_end)]
    assert np.array_equal(key_start[nxt], key_end), "the boundary edges do not close into cycles"
    first = int(order[0])  # lowest y, then lowest x: a corner of the outer boundary
    cycle = [first]
    e = int(nxt[first])
    while e != first:
        cycle.append(e)
        e = int(nxt[e])
    if len(cycle) != len(start):
        raise AssertionError("free space is not one simply connected region; its boundary has several loops")
    idx = np.array(cycle)
    direction = end[idx] - start[idx]
    turn = np.any(direction != np.roll(direction, 1, axis=0), axis=1)
    return [(int(x), int(y)) for x, y in start[idx][turn]]
