"""Procedural HouseExpo-format plans.

Why each case exists: the JSON must rasterize back to the painted 1 cm lattice (so walls and doors are
where the generator put them), form one connected region only through its doors (closing them leaves
exactly `rooms` regions), keep its thin walls at coarse resolutions, be a simple clockwise polygon on the
0.01 m grid like HouseExpo, and be a pure function of the seed.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from components.world.floorplan import free_components, load_houseexpo, rasterize_houseexpo
from components.world.procgen import _layout, _paint, generate_plan
from params.world import ProceduralPlanParams

PARAMS = {
    "default": ProceduralPlanParams(),
    "smoke": ProceduralPlanParams(width_m=8.0, height_m=6.0, rooms=4),
    "two_rooms": ProceduralPlanParams(width_m=4.0, height_m=3.0, rooms=2),
    "many_rooms": ProceduralPlanParams(width_m=30.0, height_m=20.0, rooms=16),
    "thick_wide": ProceduralPlanParams(width_m=12.0, height_m=9.0, rooms=6, wall_m=0.3, door_m=1.5),
    "thin": ProceduralPlanParams(width_m=9.0, height_m=7.0, rooms=7, wall_m=0.05, door_m=0.6),
}
SEEDS = [0, 1, 2, 17]


def shoelace_m2(verts: list) -> float:
    v = np.asarray(verts, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(x @ np.roll(y, -1) - y @ np.roll(x, -1))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", sorted(PARAMS))
def test_plan_rasterizes_back_to_the_painted_lattice(name: str, seed: int) -> None:
    p = PARAMS[name]
    plan = generate_plan(seed, p)
    fp = rasterize_houseexpo(plan, 100.0, f"procedural-{seed}", margin_px=0, source="procedural")
    painted = _paint(*_layout(np.random.default_rng(seed), p), p)
    assert np.array_equal(fp.free, painted[::-1])  # lattice rows are y-up, image rows y-down
    assert free_components(fp.free) == 1
    assert fp.free.sum() / 1e4 == pytest.approx(-shoelace_m2(plan["verts"]), abs=1e-6)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", sorted(PARAMS))
def test_rooms_connect_only_through_doors(name: str, seed: int) -> None:
    p = PARAMS[name]
    rooms, walls = _layout(np.random.default_rng(seed), p)
    assert len(rooms) == len(walls) + 1 == p.rooms
    closed = [dataclasses.replace(w, door_hi=w.door_lo) for w in walls]
    _, n = ndimage.label(_paint(rooms, closed, p))
    assert n == p.rooms
    plan = generate_plan(seed, p)
    assert plan["room_num"] == p.rooms and len(plan["room_category"]["Room"]) == p.rooms


@pytest.mark.parametrize("px_per_m", [100.0, 20.0, 10.0])
@pytest.mark.parametrize("name", ["default", "smoke", "many_rooms"])
def test_thin_walls_survive_and_doors_stay_open(name: str, px_per_m: float) -> None:
    p = PARAMS[name]
    plan = generate_plan(0, p)
    fp = rasterize_houseexpo(plan, px_per_m, "procedural-0", margin_px=0)
    walls = (~fp.free[1:-1, 1:-1]).sum()  # obstacle strictly inside the house rectangle
    expected = (
        sum(
            (w.hi - w.lo - (w.door_hi - w.door_lo)) * round(p.wall_m * 100)
            for w in _layout(np.random.default_rng(0), p)[1]
        )
        * (px_per_m / 100.0) ** 2
    )
    assert walls > 0.5 * expected
    assert free_components(fp.free) == 1
    assert fp.free.sum() / px_per_m**2 == pytest.approx(-shoelace_m2(plan["verts"]), rel=0.03)


@pytest.mark.parametrize("name", sorted(PARAMS))
def test_polygon_is_simple_clockwise_and_on_the_cm_grid(name: str) -> None:
    plan = generate_plan(5, PARAMS[name])
    v = np.asarray(plan["verts"], dtype=np.float64)
    assert shoelace_m2(plan["verts"]) < 0  # clockwise in y-up, as HouseExpo
    assert all(round(c, 2) == c for xy in plan["verts"] for c in xy)
    cm = np.round(v * 100).astype(np.int64)
    edges = np.roll(cm, -1, axis=0) - cm
    assert np.all((edges[:, 0] == 0) ^ (edges[:, 1] == 0))  # axis-aligned, no zero-length edge
    assert len({tuple(x) for x in cm}) == len(cm)  # no repeated vertex
    n = len(cm)
    for i in range(n):  # plain loop: no vertex lies on a non-adjacent edge, no two edges cross
        a, b = cm[i], cm[(i + 1) % n]
        for j in range(i + 2, n):
            if (j + 1) % n == i:
                continue
            c, d = cm[j], cm[(j + 1) % n]
            assert not _segments_meet(a, b, c, d), f"edges {i} and {j} meet"
    assert plan["bbox"] == {"min": v.min(axis=0).tolist(), "max": v.max(axis=0).tolist()}


def _segments_meet(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    """Whether two axis-aligned integer segments share any point (boxes overlap)."""
    lo1, hi1 = np.minimum(a, b), np.maximum(a, b)
    lo2, hi2 = np.minimum(c, d), np.maximum(c, d)
    return bool(np.all(lo1 <= hi2) and np.all(lo2 <= hi1))


@pytest.mark.parametrize("name", sorted(PARAMS))
def test_same_seed_same_json_and_seeds_differ(name: str) -> None:
    p = PARAMS[name]
    first = json.dumps(generate_plan(3, p), sort_keys=True)
    assert first == json.dumps(generate_plan(3, p), sort_keys=True)
    others = {json.dumps(generate_plan(s, p)["verts"]) for s in range(4, 8)}
    assert json.dumps(generate_plan(3, p)["verts"]) not in others


def test_house_size_and_id() -> None:
    p = PARAMS["default"]
    plan = generate_plan(11, p)
    assert plan["id"] == "procedural-11"
    assert plan["bbox"] == {"min": [0.1, 0.1], "max": [0.1 + p.width_m, 0.1 + p.height_m]}


def test_written_file_loads_with_load_houseexpo(tmp_path: Path) -> None:
    p = PARAMS["smoke"]
    plan = generate_plan(4, p)
    path = tmp_path / "procedural-4.json"
    path.write_text(json.dumps(plan))
    fp = load_houseexpo(path, 50.0)
    assert fp.name == "procedural-4" and fp.source == "houseexpo"
    assert np.array_equal(fp.free, rasterize_houseexpo(plan, 50.0, "x").free)
    assert fp.shape == (round(p.height_m * 50) + 4, round(p.width_m * 50) + 4)


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"width_m": 3.0, "height_m": 3.0, "rooms": 16}, "cannot fit 16 rooms"),
        ({"width_m": 2.5, "height_m": 2.5, "door_m": 2.0}, "narrower than one room"),
        ({"wall_m": 0.004}, "rounds to 0 cm"),
    ],
)
def test_infeasible_params_raise(kwargs: dict, reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        generate_plan(0, ProceduralPlanParams(**kwargs))
