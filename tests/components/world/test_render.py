"""Plan pictures: PNG size limits, colours, thin walls kept when shrinking, and the title strip."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from components.world.grid import FloorPlan
from components.world.render import plan_png


def make_plan(H: int, W: int, wall_col: int | None = None) -> FloorPlan:
    free = np.zeros((H, W), dtype=bool)
    free[2:-2, 2:-2] = True
    if wall_col is not None:
        free[2 : H // 2, wall_col] = False  # a 1-cell wall from the top halfway down
    return FloorPlan(name="demo", free=free, px_per_m=100.0, source="procedural")


def decode(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("L"))


@pytest.mark.parametrize(("H", "W", "max_px"), [(100, 300, 800), (2000, 3000, 800), (3000, 1000, 400)])
def test_picture_fits_max_px(H: int, W: int, max_px: int) -> None:
    png = plan_png(make_plan(H, W), max_px=max_px)
    img = decode(png)
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    h, w = img.shape
    assert w <= max_px and h <= max_px + 30
    assert max(h - 30, w) >= max(H, W) / np.ceil(max(H, W) / max_px) - 2


def test_free_is_white_and_obstacle_black() -> None:
    plan = make_plan(200, 400)
    img = decode(plan_png(plan))
    h, w = img.shape
    map_top = h - 200  # the map fills the image below the title strip, 1 image px per cell
    assert img[map_top + 100, 200] > 250  # centre: free
    assert img[h - 1, 200] < 5 and img[map_top + 100, 0] < 5  # border cells: obstacle


def test_one_cell_wall_stays_visible_when_shrunk() -> None:
    plan = make_plan(2400, 2400, wall_col=1201)
    img = decode(plan_png(plan, max_px=600))  # shrink factor 4
    h, w = img.shape
    map_top = h - 600
    row = img[map_top + 150, :]  # a quarter down: crosses the wall
    assert row[290:310].min() < 5
    assert img[map_top + 450, 290:310].min() > 250  # below the wall's end: free


def test_title_is_drawn() -> None:
    img = decode(plan_png(make_plan(200, 400)))
    strip = img[: img.shape[0] - 200]
    assert strip.shape[0] >= 20 and strip.min() < 128  # dark text on the white title strip


def test_max_px_too_small_raises() -> None:
    with pytest.raises(ValueError, match="max_px"):
        plan_png(make_plan(50, 80), max_px=4)
