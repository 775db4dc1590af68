"""Floor plans from HouseExpo JSON, PNG maps or the procedural generator, as one `FloorPlan` each.

HouseExpo [HE] (Li et al., arXiv:1903.09845): `verts` is one polygon of walkable space in metres,
y-up, an open list; everything outside it is obstacle, and interior walls are 0.11-0.13 m notches the
outline goes around. A cell is free iff its centre lies inside the polygon (even-odd rule), which keeps
those notches as obstacle cells at 100 px/m. The y-up metres are flipped into the image frame
(row 0 = top, see `components/world/grid.py`).

PNG maps [MD] (MATT-Diff): a pixel is free iff its grey value is >= 127.

Every loader returns a plan with exactly one 4-connected free region: disconnected specks are dropped,
and a plan whose largest region holds less than half of the free cells is an error (it is split).
"""

from __future__ import annotations

import json
import math
import numbers
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage

from components.world.grid import FloorPlan
from components.world.procgen import generate_plan
from params import resolve_path
from params.world import FloorplanParams

_FOUR_CONNECTED = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)
"""Structuring element for 4-connectivity: cells touching only at a corner are not neighbours."""

PNG_FREE_GREY = 127
"""A PNG pixel is free iff its grey value is >= this [MD]."""


class FloorPlanError(ValueError):
    """A floor plan that cannot be read or is unusable; the message names the file (or plan) and why."""


def free_components(free: np.ndarray) -> int:
    """Number of 4-connected free regions of a grid.

    Args:
        free: (H, W) bool, True where walkable.

    Returns:
        The number of connected free regions (0 for a grid with no free cell).
    """
    _check_grid(free)
    _, n = ndimage.label(free, structure=_FOUR_CONNECTED)
    return int(n)


def largest_free_component(free: np.ndarray, min_fraction: float = 0.95, where: str = "<grid>") -> np.ndarray:
    """Keep only the largest 4-connected free region of a grid.

    Args:
        free: (H, W) bool, True where walkable; not modified.
        min_fraction: the largest region must hold at least this fraction of all free cells, else the plan
            counts as split in two and is rejected.
        where: file or plan name used in error messages.

    Returns:
        (H, W) bool, a new array that is True only on the largest free region.

    Raises:
        FloorPlanError: if the grid has no free cell or its largest region is below `min_fraction`.
    """
    _check_grid(free)
    if not 0.0 < min_fraction <= 1.0:
        raise ValueError(f"min_fraction must lie in (0, 1], got {min_fraction}")
    labels, n = ndimage.label(free, structure=_FOUR_CONNECTED)
    if n == 0:
        raise FloorPlanError(f"{where}: the plan has no free cell")
    sizes = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    biggest = int(np.argmax(sizes))
    total = int(sizes.sum())
    if sizes[biggest] < min_fraction * total:
        raise FloorPlanError(
            f"{where}: free space is split; the largest of {n} connected regions holds "
            f"{sizes[biggest]} of {total} free cells ({sizes[biggest] / total:.1%} < {min_fraction:.0%})"
        )
    return labels == biggest + 1


def rasterize_houseexpo(
    plan: dict,
    px_per_m: float,
    name: str,
    margin_px: int = 2,
    source: str = "houseexpo",
) -> FloorPlan:
    """Rasterize a HouseExpo plan: a cell is free iff its centre is inside the `verts` polygon [HE].

    The grid covers the polygon's bounding box, snapped outwards to whole cells, plus `margin_px` obstacle
    cells on every side. Column 0 is at the smallest x, row 0 at the largest y (image frame).

    Args:
        plan: HouseExpo JSON as a dict; only `verts` (list of [x, y] in m, y-up, open polygon) is read.
        px_per_m: grid resolution, px per m.
        name: plan name, stored in the FloorPlan and used in error messages.
        margin_px: obstacle cells added around the bounding box on every side, px.
        source: the FloorPlan's `source` tag ('houseexpo' or 'procedural').

    Returns:
        FloorPlan with `free` (H, W) bool holding one 4-connected free region.

    Raises:
        FloorPlanError: if `verts` is missing, ill-typed, has fewer than 3 vertices, holds a non-finite
            value, crosses itself, or the rasterized free space is empty or split.
    """
    return _rasterize(plan, px_per_m, name, margin_px, source, where=f"plan {name!r}")


def load_houseexpo(path: str | Path, px_per_m: float, margin_px: int = 2) -> FloorPlan:
    """Read one HouseExpo JSON file and rasterize it (see `rasterize_houseexpo`).

    Args:
        path: the `<id>.json` file.
        px_per_m: grid resolution, px per m.
        margin_px: obstacle cells added around the bounding box on every side, px.

    Returns:
        FloorPlan named by the plan's `id` (the file stem when `id` is absent), source 'houseexpo'.

    Raises:
        FloorPlanError: naming the file, if it is missing, not JSON, or not a valid plan.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise FloorPlanError(f"{path}: cannot read HouseExpo plan: {exc}") from exc
    try:
        plan = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FloorPlanError(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(plan, dict):
        raise FloorPlanError(f"{path}: expected a JSON object with 'verts', got {type(plan).__name__}")
    plan_id = plan.get("id")
    name = plan_id if isinstance(plan_id, str) and plan_id else path.stem
    return _rasterize(plan, px_per_m, name, margin_px, "houseexpo", where=str(path))


def load_png(path: str | Path, px_per_m: float = 100.0) -> FloorPlan:
    """Read a PNG occupancy map: a pixel is free iff its grey value is >= 127 [MD].

    Colour images are converted to grey (ITU-R 601 luma, as PIL does); a pixel whose alpha is below 127
    counts as obstacle.

    Args:
        path: the PNG file.
        px_per_m: resolution the map was drawn at, px per m (MATT-Diff maps: 100).

    Returns:
        FloorPlan named by the file stem, source 'png', with `free` (H, W) bool for a W x H image,
        holding one 4-connected free region.

    Raises:
        FloorPlanError: naming the file, if it is missing, not an image, of an unsupported mode, or has no
            (or split) free space.
    """
    path = Path(path)
    if not path.is_file():
        raise FloorPlanError(f"{path}: PNG map not found")
    if not px_per_m > 0:
        raise ValueError(f"px_per_m must be positive, got {px_per_m}")
    try:
        with Image.open(path) as img:
            img.load()
            mode = img.mode
            if mode == "P":
                img = img.convert("RGBA" if "transparency" in img.info else "RGB")
                mode = img.mode
            if mode not in {"1", "L", "LA", "RGB", "RGBA"}:
                raise FloorPlanError(
                    f"{path}: unsupported image mode {mode!r} (use 1, L, LA, P, RGB or RGBA)"
                )
            grey = np.asarray(img.convert("L"))
            alpha = np.asarray(img.getchannel("A")) if mode in {"LA", "RGBA"} else None
    except OSError as exc:
        raise FloorPlanError(f"{path}: cannot read image: {exc}") from exc
    free = grey >= PNG_FREE_GREY
    if alpha is not None:
        free &= alpha >= PNG_FREE_GREY
    if not free.any():
        raise FloorPlanError(f"{path}: the map has no free pixel (none with grey >= {PNG_FREE_GREY})")
    free = largest_free_component(free, where=str(path))
    return FloorPlan(name=path.stem, free=free, px_per_m=float(px_per_m), source="png")


def load_floorplans(p: FloorplanParams) -> list[FloorPlan]:
    """All floor plans of a profile, from the source that `p.source` names.

    - 'procedural': one plan per seed in `p.procedural.seeds`, named `procedural-<seed>`, rasterized at
      `p.px_per_m`.
    - 'houseexpo': `<id>.json` for each id in `p.houseexpo_ids`, or every JSON file in `p.houseexpo_dir`
      sorted by name when the list is empty, rasterized at `p.px_per_m`.
    - 'png': each file in `p.png_paths`, drawn at `p.png_px_per_m`.

    Relative paths are resolved from the project root (`params.resolve_path`).

    Args:
        p: the floor-plan params slice.

    Returns:
        The plans in the order above, each with one connected free region.

    Raises:
        FloorPlanError: if a file is missing or invalid, a directory holds no plan, two plans share a
            name, or a held-out id names no loaded plan.
    """
    if p.source == "procedural":
        plans = [
            rasterize_houseexpo(
                generate_plan(seed, p.procedural),
                p.px_per_m,
                f"procedural-{seed}",
                margin_px=p.margin_px,
                source="procedural",
            )
            for seed in p.procedural.seeds
        ]
    elif p.source == "houseexpo":
        assert p.houseexpo_dir is not None  # guaranteed by FloorplanParams validation
        folder = resolve_path(p.houseexpo_dir)
        if not folder.is_dir():
            raise FloorPlanError(
                f"{folder}: HouseExpo directory not found (floorplans.houseexpo_dir = {p.houseexpo_dir}; "
                f"the plans come from github.com/TeaganLi/HouseExpo)"
            )
        if p.houseexpo_ids:
            files = [folder / f"{plan_id}.json" for plan_id in p.houseexpo_ids]
        else:
            files = sorted(folder.glob("*.json"))
            if not files:
                raise FloorPlanError(f"{folder}: no HouseExpo *.json plan in this directory")
        plans = [load_houseexpo(f, p.px_per_m, margin_px=p.margin_px) for f in files]
    elif p.source == "png":
        for f in p.png_paths:
            if not resolve_path(f).is_file():
                raise FloorPlanError(
                    f"{resolve_path(f)}: PNG map not found (floorplans.png_paths names {f}; "
                    f"MATT-Diff's maps are in the map/ folder of github.com/CINAPSLab/MATT-Diff)"
                )
        plans = [load_png(resolve_path(f), p.png_px_per_m) for f in p.png_paths]
    else:
        raise ValueError(f"floorplans.source must be 'procedural', 'houseexpo' or 'png', got {p.source!r}")
    names = [plan.name for plan in plans]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise FloorPlanError(f"floor plans share names {duplicates}; every plan needs a distinct name")
    missing = [h for h in p.heldout_ids if h not in names]
    if missing:
        raise FloorPlanError(f"floorplans.heldout_ids {missing} name no loaded plan (loaded: {names})")
    return plans


def _check_grid(free: np.ndarray) -> None:
    if not isinstance(free, np.ndarray) or free.dtype != np.bool_ or free.ndim != 2:
        raise TypeError("free must be an (H, W) bool numpy array")


def _rasterize(plan: dict, px_per_m: float, name: str, margin_px: int, source: str, where: str) -> FloorPlan:
    if not (isinstance(px_per_m, numbers.Real) and math.isfinite(px_per_m) and px_per_m > 0):
        raise ValueError(f"px_per_m must be a positive finite number, got {px_per_m!r}")
    if not (isinstance(margin_px, int) and margin_px >= 0):
        raise ValueError(f"margin_px must be a non-negative int, got {margin_px!r}")
    verts = _validated_verts(plan, where)
    free = _fill_polygon(verts, px_per_m, margin_px)
    if not free.any():
        raise FloorPlanError(f"{where}: no cell centre lies inside the polygon at {px_per_m} px/m")
    free = largest_free_component(free, where=where)
    return FloorPlan(name=name, free=free, px_per_m=float(px_per_m), source=source)


def _validated_verts(plan: dict, where: str) -> np.ndarray:
    """`plan['verts']` as (N, 2) float64 m, checked: N >= 3, finite, no two edges properly crossing."""
    if not isinstance(plan, dict):
        raise FloorPlanError(f"{where}: expected a HouseExpo plan dict, got {type(plan).__name__}")
    if "verts" not in plan:
        raise FloorPlanError(f"{where}: missing key 'verts'")
    raw = plan["verts"]
    if not isinstance(raw, list):
        raise FloorPlanError(f"{where}: 'verts' must be a list of [x, y] pairs, got {type(raw).__name__}")
    for i, v in enumerate(raw):
        if not (
            isinstance(v, list | tuple)
            and len(v) == 2
            and all(isinstance(c, int | float) and not isinstance(c, bool) for c in v)
        ):
            raise FloorPlanError(f"{where}: 'verts'[{i}] must be an [x, y] pair of numbers, got {v!r}")
    if len(raw) < 3:
        raise FloorPlanError(f"{where}: 'verts' has {len(raw)} vertices; a polygon needs at least 3")
    verts = np.asarray(raw, dtype=np.float64)
    bad = ~np.isfinite(verts).all(axis=1)
    if bad.any():
        raise FloorPlanError(
            f"{where}: 'verts'[{int(np.argmax(bad))}] is not finite: {raw[int(np.argmax(bad))]!r}"
        )
    crossing = _first_proper_crossing(verts)
    if crossing is not None:
        i, j = crossing
        raise FloorPlanError(
            f"{where}: the polygon crosses itself: edge {i} {verts[i].tolist()}->"
            f"{verts[(i + 1) % len(verts)].tolist()} crosses edge {j} {verts[j].tolist()}->"
            f"{verts[(j + 1) % len(verts)].tolist()}"
        )
    return verts


def _first_proper_crossing(verts: np.ndarray, chunk: int = 256) -> tuple[int, int] | None:
    """First pair of polygon edges (i < j) whose interiors cross at a single point, or None.

    Touching (a shared or repeated vertex, a vertex on another edge, collinear overlap) is not a proper
    crossing: HouseExpo outlines may touch themselves at a zero-width pinch [HE]. Orientations within a
    relative tolerance of zero count as collinear, so 0.01 m coordinates stored as floats stay exact.

    Args:
        verts: (N, 2) polygon vertices, open list.
        chunk: edges tested against all others per vectorized block (bounds memory at chunk * N).

    Returns:
        (i, j) edge indices, edge i running from verts[i] to verts[(i + 1) % N].
    """
    a = verts
    b = np.roll(verts, -1, axis=0)
    n = len(verts)
    scale = float(np.abs(verts).max()) + 1.0
    eps = 1e-9 * scale * scale

    def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        o = (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (
            r[..., 0] - p[..., 0]
        )
        return np.where(np.abs(o) <= eps, 0.0, np.sign(o))

    for start in range(0, n, chunk):
        ai, bi = a[start : start + chunk, None, :], b[start : start + chunk, None, :]
        aj, bj = a[None, :, :], b[None, :, :]
        cross = (orient(ai, bi, aj) * orient(ai, bi, bj) < 0) & (orient(aj, bj, ai) * orient(aj, bj, bi) < 0)
        rows, cols = np.nonzero(cross)
        if rows.size:
            pairs = sorted((min(r + start, c), max(r + start, c)) for r, c in zip(rows, cols, strict=True))
            return pairs[0]
    return None


def _fill_polygon(verts: np.ndarray, px_per_m: float, margin_px: int) -> np.ndarray:
    """Even-odd scanline fill: True where a cell centre lies inside the polygon.

    Each row's centre line y_r is intersected with every edge that straddles it (half-open in y, so a
    vertex on the line is counted once); a cell is inside iff an odd number of crossings lie left of its
    centre, found by a cumulative sum of crossing counts along the row. Cost O(H * N + H * W).

    Args:
        verts: (N, 2) polygon vertices, m, y-up.
        px_per_m: grid resolution, px per m.
        margin_px: obstacle cells added on every side of the snapped bounding box.

    Returns:
        (H, W) bool in the image frame: column c has centre x = x0 + (c + 0.5) / px_per_m, row r has centre
        y = y_top - (r + 0.5) / px_per_m.
    """
    snap = 1e-9  # coordinates on the cell lattice must not round outwards by float noise
    c_lo = math.floor(verts[:, 0].min() * px_per_m + snap) - margin_px
    c_hi = math.ceil(verts[:, 0].max() * px_per_m - snap) + margin_px
    r_lo = math.floor(verts[:, 1].min() * px_per_m + snap) - margin_px
    r_hi = math.ceil(verts[:, 1].max() * px_per_m - snap) + margin_px
    W, H = c_hi - c_lo, r_hi - r_lo
    # Work in cell units: u = x * px_per_m - c_lo (column c spans [c, c + 1)), v = r_hi - y * px_per_m (row).
    u0 = verts[:, 0] * px_per_m - c_lo
    v0 = r_hi - verts[:, 1] * px_per_m
    u1, v1 = np.roll(u0, -1), np.roll(v0, -1)
    row_v = np.arange(H, dtype=np.float64) + 0.5  # (H,) row centres
    lo, hi = np.minimum(v0, v1), np.maximum(v0, v1)
    straddle = (lo[None, :] <= row_v[:, None]) & (row_v[:, None] < hi[None, :])  # (H, N)
    rows, edges = np.nonzero(straddle)
    t = (row_v[rows] - v0[edges]) / (v1[edges] - v0[edges])
    u_cross = u0[edges] + t * (u1[edges] - u0[edges])
    # The crossing lies left of centre c + 0.5 iff c >= ceil(u_cross - 0.5): toggle parity from that column.
    first_col = np.clip(np.ceil(u_cross - 0.5).astype(np.int64), 0, W)
    toggles = np.zeros((H, W + 1), dtype=np.int32)
    np.add.at(toggles, (rows, first_col), 1)
    return (np.cumsum(toggles[:, :W], axis=1, dtype=np.int32) & 1).astype(bool)
