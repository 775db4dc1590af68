"""Floor-plan loaders: HouseExpo JSON, PNG maps, the procedural source, and their error messages.

Why each group exists:
- real HouseExpo plans: every one of the 32 shared plans must give one connected free region that keeps
  its thin interior walls and the polygon's area; the two self-touching outlines must load.
- the scanline fill is checked cell for cell against matplotlib's point-in-polygon test (the oracle).
- PNG maps: the MATT-Diff maps load with the sizes their SOURCE.md lists, and the grey >= 127 rule
  holds for L, RGB and RGBA images.
- bad input: each malformed file raises FloorPlanError naming the file and the fault.
"""

from __future__ import annotations

import copy
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from PIL import Image

from components.world.floorplan import (
    FloorPlanError,
    free_components,
    largest_free_component,
    load_floorplans,
    load_houseexpo,
    load_png,
    rasterize_houseexpo,
)
from components.world.grid import FloorPlan
from params import load_profile, profile_path
from params.world import FloorplanParams, ProceduralPlanParams

HOUSEEXPO_IDS = (  # the 32 plans the shared houseexpo/ folder holds (its SOURCE.md lists them)
    "0004d52d1aeeb8ae6de39d6bd993e992",
    "0016652bf7b3ec278d54e0ef94476eb8",
    "0099c392987b98355e984f7d06837dbc",
    "01e53c5618fd8d4d78c916b9dcc4ff92",
    "02cdcbf3e2ba2e5f39835b55c590178a",
    "0a1b29dba355df2ab02630133187bfab",
    "0aeb502469942cef9a7503c2c5fb4b0d",
    "0b9a23c76b61b23527e41156b65a9db1",
    "0d212af746a7d73618f50f9ad5aa9119",
    "272ac1837764eed0f84711e047b909a2",
    "2a34224a3673c72ce00e5bbeed8a9327",
    "2deaa98e9acd1293d5224e25715c1393",
    "2e1a445f5e198c218063546d96314305",
    "2e33f6cbc0572efac33ff713a1eeebd4",
    "324c6aa597fb749ce5a1cafc2ef1228d",
    "524f0a38058d39c81d8c3a067cf43904",
    "658e5214673c7a4e25b458e56bdb6144",
    "65e9511caba9d45c807964ab8eef2f66",
    "6749dcd581c3589b31e6441f67bf4f93",
    "717c73fd00a2948be83ee7e054d2e7ba",
    "7e80c5f4c9905bc273560854d8abe916",
    "800f477a7740ecc6c3db20fab770b45a",
    "817cbdd664db15dcb9bce712280f9c01",
    "9d2c633e233dbbc6a039b35ce13cb752",
    "9ef377280b2218712304611bba2d732e",
    "ac5ac75376e2e43d9bb14460e41271d0",
    "c6d16f35e1ba1a1086b45df0a94edbe4",
    "c73a6772b4edd73b05462debd08e61fd",
    "d0aeed69cef4bb46a2cdbf7a7e13d6cc",
    "d686fe59991adf9cc096e72068c7fe45",
    "eb8fa38ac9142311df7cdb84766bf930",
    "f0e21f36ec5bda725e638e9c67f0d73e",
)
SELF_TOUCHING = ("324c6aa597fb749ce5a1cafc2ef1228d", "2e33f6cbc0572efac33ff713a1eeebd4")
LARGEST = "d686fe59991adf9cc096e72068c7fe45"  # 30.45 x 19.58 m, about 6e6 cells at 100 px/m

MATTDIFF_SIZES = {  # (W, H) px from ../shared/data/mattdiff_maps/SOURCE.md
    "0a1a5807d65749c1194ce1840354be39.png": (1909, 955),
    "train_map_0.png": (947, 1246),
    "train_map_1.png": (1021, 1031),
    "train_map_2.png": (549, 933),
    "train_map_3.png": (1077, 817),
    "evaluation_map.png": (1111, 545),
}


def shoelace_m2(verts: list) -> float:
    v = np.asarray(verts, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(x @ np.roll(y, -1) - y @ np.roll(x, -1))


def cell_centres_m(plan: FloorPlan, verts: np.ndarray, margin_px: int) -> np.ndarray:
    """(H * W, 2) cell centres in y-up metres, rebuilt from the documented grid convention."""
    H, W = plan.shape
    s = plan.px_per_m
    c_lo = np.floor(verts[:, 0].min() * s + 1e-9) - margin_px
    r_hi = np.ceil(verts[:, 1].max() * s - 1e-9) + margin_px
    rows, cols = np.mgrid[0:H, 0:W]
    x = (c_lo + cols + 0.5) / s
    y = (r_hi - rows - 0.5) / s
    return np.stack([x.ravel(), y.ravel()], axis=1)


def test_shared_houseexpo_folder_holds_the_32_plans(shared_data: Path) -> None:
    assert sorted(f.stem for f in (shared_data / "houseexpo").glob("*.json")) == list(HOUSEEXPO_IDS)


@pytest.mark.parametrize("plan_id", HOUSEEXPO_IDS, ids=lambda i: i[:8])
def test_real_plan_is_one_region_with_thin_walls_and_its_area(shared_data: Path, plan_id: str) -> None:
    path = shared_data / "houseexpo" / f"{plan_id}.json"
    plan_json = json.loads(path.read_text())
    plan = load_houseexpo(path, 100.0)
    assert plan.name == path.stem == plan_json["id"]
    assert plan.source == "houseexpo"
    assert free_components(plan.free) == 1
    # Walls 0.11-0.13 m thick survive: obstacle cells strictly inside the bounding box (margin excluded).
    inner = plan.free[3:-3, 3:-3]
    assert (~inner).sum() > 0
    # Free area matches the polygon's shoelace area, so no region was dropped and no wall was filled.
    area = abs(shoelace_m2(plan_json["verts"]))
    assert plan.free.sum() / 100.0**2 == pytest.approx(area, rel=0.02)
    # The bbox plus 2 margin cells on each side.
    (x0, y0), (x1, y1) = plan_json["bbox"]["min"], plan_json["bbox"]["max"]
    H, W = plan.shape
    assert abs(W - (x1 - x0) * 100 - 4) <= 2 and abs(H - (y1 - y0) * 100 - 4) <= 2
    assert not plan.free[[0, 1, -2, -1], :].any() and not plan.free[:, [0, 1, -2, -1]].any()


@pytest.mark.parametrize("plan_id", HOUSEEXPO_IDS, ids=lambda i: i[:8])
def test_real_plan_stays_connected_at_20_px_per_m(shared_data: Path, plan_id: str) -> None:
    path = shared_data / "houseexpo" / f"{plan_id}.json"
    plan = load_houseexpo(path, 20.0)
    area = abs(shoelace_m2(json.loads(path.read_text())["verts"]))
    assert free_components(plan.free) == 1
    assert plan.free.sum() / 20.0**2 == pytest.approx(area, rel=0.06)


@pytest.mark.parametrize("plan_id", SELF_TOUCHING)
def test_self_touching_outline_loads(shared_data: Path, plan_id: str) -> None:
    plan = load_houseexpo(shared_data / "houseexpo" / f"{plan_id}.json", 100.0)
    assert free_components(plan.free) == 1


def test_largest_plan_rasterizes_fast(shared_data: Path) -> None:
    t0 = time.perf_counter()
    plan = load_houseexpo(shared_data / "houseexpo" / f"{LARGEST}.json", 100.0)
    elapsed = time.perf_counter() - t0
    assert plan.free.size > 5.5e6
    assert elapsed < 3.0, f"rasterizing {LARGEST} took {elapsed:.2f} s"


@pytest.mark.parametrize(
    ("plan_id", "px_per_m", "margin_px"),
    [
        ("0a1b29dba355df2ab02630133187bfab", 100.0, 2),  # diagonal walls as 1 cm staircases
        ("324c6aa597fb749ce5a1cafc2ef1228d", 100.0, 0),  # self-touching outline
        ("524f0a38058d39c81d8c3a067cf43904", 20.0, 3),  # 1715 vertices
        ("0016652bf7b3ec278d54e0ef94476eb8", 33.0, 1),  # cell lattice not aligned with the 0.01 m grid
    ],
)
def test_scanline_fill_matches_matplotlib_point_in_polygon(
    shared_data: Path, plan_id: str, px_per_m: float, margin_px: int
) -> None:
    plan_json = json.loads((shared_data / "houseexpo" / f"{plan_id}.json").read_text())
    verts = np.asarray(plan_json["verts"], dtype=np.float64)
    plan = rasterize_houseexpo(plan_json, px_per_m, plan_id, margin_px=margin_px)
    centres = cell_centres_m(plan, verts, margin_px)
    inside = MplPath(verts, closed=False).contains_points(centres)
    differ = np.flatnonzero(plan.free.ravel() != inside)
    # Centres exactly on an edge (1 cm diagonal steps pass through centres) may go either way; none other.
    assert differ.size <= 0.01 * inside.sum()
    assert np.all(distance_to_outline(centres[differ], verts) < 1e-9)


def distance_to_outline(points: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """(M,) distance of each point to the nearest polygon edge, a plain loop over edges."""
    best = np.full(len(points), np.inf)
    for a, b in zip(verts, np.roll(verts, -1, axis=0), strict=True):
        t = np.clip(((points - a) @ (b - a)) / max(float((b - a) @ (b - a)), 1e-300), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1))
    return best


def test_y_up_is_flipped_to_image_rows() -> None:
    # L shape: a full-width band at the top (y in [1, 2]) and a left-half leg at the bottom.
    plan = {"verts": [[0, 0], [0, 2], [2, 2], [2, 1], [1, 1], [1, 0]]}
    fp = rasterize_houseexpo(plan, 10.0, "L", margin_px=0)
    assert fp.shape == (20, 20)
    assert fp.free[0, -1] and fp.free[5, 15]  # top right: free
    assert not fp.free[-1, -1] and not fp.free[15, 15]  # bottom right: obstacle
    assert fp.free[-1, 0]  # bottom left: free
    assert fp.free.sum() == 300


@pytest.mark.parametrize("px_per_m", [100.0, 20.0])
def test_thin_notch_survives_rasterization(px_per_m: float) -> None:
    # 4 x 3 m room with a 0.12 m wall hanging from the top edge down to y = 1 m, at x in [2.00, 2.12].
    plan = {"verts": [[0, 0], [0, 3], [2, 3], [2, 1], [2.12, 1], [2.12, 3], [4, 3], [4, 0]]}
    fp = rasterize_houseexpo(plan, px_per_m, "notch", margin_px=0)
    col = int(2.06 * px_per_m)
    row_above_wall_end = int((3 - 2.0) * px_per_m)  # y = 2 m
    assert not fp.free[: row_above_wall_end + 1, col].any()
    assert fp.free[-1, col]  # below the wall's end the column is free again
    assert free_components(fp.free) == 1
    assert fp.free.sum() / px_per_m**2 == pytest.approx(12 - 0.12 * 2, rel=0.02)


def test_rasterize_does_not_mutate_the_plan(shared_data: Path) -> None:
    plan_json = json.loads((shared_data / "houseexpo" / f"{SELF_TOUCHING[0]}.json").read_text())
    before = copy.deepcopy(plan_json)
    rasterize_houseexpo(plan_json, 20.0, "x")
    assert plan_json == before


BAD_JSON = [
    ("malformed.json", '{"verts": [[0, 0], [1, 0]', "not valid JSON"),
    ("bowtie.json", json.dumps({"verts": [[0, 0], [1, 1], [1, 0], [0, 1]]}), "crosses itself"),
    ("two_verts.json", json.dumps({"verts": [[0, 0], [1, 0]]}), "at least 3"),
    ("no_verts.json", json.dumps({"id": "abc"}), "missing key 'verts'"),
    ("verts_str.json", json.dumps({"verts": "0 0 1 0 1 1"}), "must be a list"),
    ("bad_pair.json", json.dumps({"verts": [[0, 0], [1, "a"], [1, 1]]}), r"'verts'\[1\] must be an \[x, y\]"),
    ("nan.json", '{"verts": [[0, 0], [NaN, 0], [1, 1]]}', "not finite"),
    ("not_object.json", "[[0, 0], [1, 0], [1, 1]]", "expected a JSON object"),
]


@pytest.mark.parametrize(("filename", "text", "reason"), BAD_JSON, ids=[b[0] for b in BAD_JSON])
def test_bad_houseexpo_file_raises_naming_the_file(
    tmp_path: Path, filename: str, text: str, reason: str
) -> None:
    path = tmp_path / filename
    path.write_text(text)
    with pytest.raises(FloorPlanError, match=reason) as info:
        load_houseexpo(path, 100.0)
    assert filename in str(info.value)


def test_bowtie_dict_raises_naming_the_plan() -> None:
    with pytest.raises(FloorPlanError, match="'bowtie'.*crosses itself"):
        rasterize_houseexpo({"verts": [[0, 0], [1, 1], [1, 0], [0, 1]]}, 10.0, "bowtie")


def test_missing_houseexpo_file_raises(tmp_path: Path) -> None:
    with pytest.raises(FloorPlanError, match="absent_plan.json"):
        load_houseexpo(tmp_path / "absent_plan.json", 100.0)


@pytest.mark.parametrize("filename", sorted(MATTDIFF_SIZES))
def test_mattdiff_png_loads_with_its_size(shared_data: Path, filename: str) -> None:
    plan = load_png(shared_data / "mattdiff_maps" / filename)
    W, H = MATTDIFF_SIZES[filename]
    assert plan.shape == (H, W)
    assert plan.name == Path(filename).stem and plan.source == "png" and plan.px_per_m == 100.0
    assert free_components(plan.free) == 1
    # The black border of the MATT-Diff maps (25 px top/left, 24 px bottom/right) is obstacle.
    assert not plan.free[:25].any() and not plan.free[:, :25].any()
    assert not plan.free[-24:].any() and not plan.free[:, -24:].any()
    grey = np.asarray(Image.open(shared_data / "mattdiff_maps" / filename).convert("L"))
    raw = grey >= 127
    assert plan.free.sum() >= raw.sum() - 10  # only single-pixel specks may be dropped
    assert not (plan.free & ~raw).any()


def test_mattdiff_first_map_drops_its_free_specks(shared_data: Path) -> None:
    path = shared_data / "mattdiff_maps" / "0a1a5807d65749c1194ce1840354be39.png"
    raw = np.asarray(Image.open(path).convert("L")) >= 127
    assert free_components(raw) > 1
    assert free_components(load_png(path).free) == 1


def _grey_pattern() -> np.ndarray:
    """(20, 30) uint8: obstacle 0 border, a free 200 block, and a column at the 126/127 threshold."""
    g = np.zeros((20, 30), dtype=np.uint8)
    g[2:18, 2:28] = 200
    g[2:18, 10] = 127  # free: exactly at the threshold
    g[2:10, 20] = 126  # obstacle: one below it
    return g


@pytest.mark.parametrize("mode", ["L", "RGB", "RGBA", "LA", "P"])
def test_png_grey_threshold_for_every_mode(tmp_path: Path, mode: str) -> None:
    g = _grey_pattern()
    path = tmp_path / f"map_{mode}.png"
    img = Image.fromarray(g, mode="L")
    # An adaptive palette keeps every grey exactly; PIL's default web palette would requantize 126/127.
    img = img.convert("P", palette=Image.Palette.ADAPTIVE) if mode == "P" else img.convert(mode)
    img.save(path)
    plan = load_png(path, px_per_m=50.0)
    assert plan.px_per_m == 50.0
    assert np.array_equal(plan.free, g >= 127)


def test_png_transparent_pixels_are_obstacle(tmp_path: Path) -> None:
    rgba = np.zeros((10, 10, 4), dtype=np.uint8)
    rgba[..., :3] = 255
    rgba[..., 3] = 255
    rgba[:, 5:, 3] = 0  # right half transparent white
    path = tmp_path / "alpha.png"
    Image.fromarray(rgba, mode="RGBA").save(path)
    free = load_png(path).free
    assert free[:, :5].all() and not free[:, 5:].any()


def test_png_with_no_free_space_raises_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "all_black.png"
    Image.fromarray(np.zeros((40, 60), dtype=np.uint8), mode="L").save(path)
    with pytest.raises(FloorPlanError, match="all_black.png.*no free pixel"):
        load_png(path)


def test_png_split_in_three_raises(tmp_path: Path) -> None:
    g = np.zeros((20, 62), dtype=np.uint8)
    g[:, :20] = 255
    g[:, 21:41] = 255
    g[:, 42:] = 255
    path = tmp_path / "thirds.png"
    Image.fromarray(g, mode="L").save(path)
    with pytest.raises(FloorPlanError, match="thirds.png.*split"):
        load_png(path)


@pytest.mark.parametrize(
    ("filename", "content", "reason"),
    [("missing_map.png", None, "not found"), ("not_an_image.png", b"hello", "cannot read image")],
)
def test_unreadable_png_raises_naming_the_file(
    tmp_path: Path, filename: str, content: bytes | None, reason: str
) -> None:
    path = tmp_path / filename
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(FloorPlanError, match=reason) as info:
        load_png(path)
    assert filename in str(info.value)


def test_largest_free_component_drops_specks_without_mutating() -> None:
    free = np.zeros((10, 10), dtype=bool)
    free[1:8, 1:8] = True
    free[9, 9] = True  # speck
    free[8, 8] = True  # touches the block only diagonally: separate under 4-connectivity
    before = free.copy()
    kept = largest_free_component(free)
    assert np.array_equal(free, before)
    assert free_components(free) == 3
    assert kept.sum() == 49 and not kept[8, 8] and not kept[9, 9]


@pytest.mark.parametrize(
    ("left", "right", "min_fraction", "kept"),
    [(50, 50, 0.5, 50), (30, 70, 0.5, 70), (30, 70, 0.75, None), (50, 50, 0.51, None)],
)
def test_largest_free_component_rejects_a_split_plan(
    left: int, right: int, min_fraction: float, kept: int | None
) -> None:
    free = np.zeros((1, left + right + 1), dtype=bool)
    free[0, :left] = True
    free[0, left + 1 :] = True
    if kept is None:
        with pytest.raises(FloorPlanError, match="my_grid: free space is split"):
            largest_free_component(free, min_fraction=min_fraction, where="my_grid")
    else:
        assert largest_free_component(free, min_fraction=min_fraction).sum() == kept


def test_load_floorplans_procedural() -> None:
    p = FloorplanParams(
        source="procedural",
        px_per_m=50.0,
        procedural=ProceduralPlanParams(seeds=(3, 7), width_m=6.0, height_m=5.0, rooms=3),
    )
    plans = load_floorplans(p)
    assert [fp.name for fp in plans] == ["procedural-3", "procedural-7"]
    assert all(fp.source == "procedural" and fp.px_per_m == 50.0 for fp in plans)
    assert all(free_components(fp.free) == 1 for fp in plans)
    assert not np.array_equal(plans[0].free, plans[1].free)
    assert plans[0].shape == (5 * 50 + 4, 6 * 50 + 4)


@pytest.mark.parametrize("relative", [True, False])
def test_load_floorplans_houseexpo_ids(shared_data: Path, repo_root: Path, relative: bool) -> None:
    folder = shared_data / "houseexpo"
    ids = ("f0e21f36ec5bda725e638e9c67f0d73e", "0016652bf7b3ec278d54e0ef94476eb8")
    p = FloorplanParams(
        source="houseexpo",
        px_per_m=20.0,
        houseexpo_dir=Path(os.path.relpath(folder, repo_root)) if relative else folder,
        houseexpo_ids=ids,
        heldout_ids=(ids[1],),
    )
    plans = load_floorplans(p)
    assert [fp.name for fp in plans] == list(ids)
    assert plans[1].shape == load_houseexpo(folder / f"{ids[1]}.json", 20.0).shape


def test_load_floorplans_houseexpo_whole_folder(shared_data: Path) -> None:
    p = FloorplanParams(source="houseexpo", px_per_m=10.0, houseexpo_dir=shared_data / "houseexpo")
    names = [fp.name for fp in load_floorplans(p)]
    assert names == list(HOUSEEXPO_IDS)


def test_load_floorplans_png(shared_data: Path, repo_root: Path) -> None:
    p = FloorplanParams(
        source="png",
        png_paths=(
            Path(os.path.relpath(shared_data / "mattdiff_maps/evaluation_map.png", repo_root)),
            shared_data / "mattdiff_maps/train_map_2.png",
        ),
    )
    plans = load_floorplans(p)
    assert [fp.name for fp in plans] == ["evaluation_map", "train_map_2"]
    assert [fp.shape for fp in plans] == [(545, 1111), (933, 549)]


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"houseexpo_ids": ("no_such_plan",)}, "no_such_plan.json"),
        ({"heldout_ids": ("not_loaded",)}, "heldout_ids.*not_loaded"),
    ],
)
def test_load_floorplans_rejects_unknown_ids(shared_data: Path, kwargs: dict, reason: str) -> None:
    ids = kwargs.pop("houseexpo_ids", ("f0e21f36ec5bda725e638e9c67f0d73e",))
    p = FloorplanParams(
        source="houseexpo",
        px_per_m=10.0,
        houseexpo_dir=shared_data / "houseexpo",
        houseexpo_ids=ids,
        **kwargs,
    )
    with pytest.raises(FloorPlanError, match=reason):
        load_floorplans(p)


def test_load_floorplans_missing_folder(tmp_path: Path) -> None:
    p = FloorplanParams(source="houseexpo", houseexpo_dir=tmp_path / "nowhere")
    with pytest.raises(FloorPlanError, match="nowhere.*not found"):
        load_floorplans(p)


def test_paper_profile_without_the_data_folder_names_the_map(tmp_path: Path) -> None:
    """A fresh clone has no shared data: the paper profile loads, and its floorplans fail naming the file."""
    text = profile_path("paper").read_text()
    assert "../shared/data/mattdiff_maps/" in text
    copy = tmp_path / "paper.yaml"
    copy.write_text(text.replace("../shared/data", str(tmp_path / "absent")))
    profile = load_profile(copy)
    with pytest.raises(FloorPlanError) as err:
        load_floorplans(profile.floorplans)
    message = str(err.value)
    assert str(tmp_path / "absent" / "mattdiff_maps" / "0a1a5807d65749c1194ce1840354be39.png") in message
    assert "floorplans.png_paths" in message and "github.com/CINAPSLab/MATT-Diff" in message


def test_missing_houseexpo_folder_names_the_param_and_the_source(tmp_path: Path) -> None:
    p = FloorplanParams(source="houseexpo", houseexpo_dir=tmp_path / "absent" / "houseexpo")
    with pytest.raises(FloorPlanError) as err:
        load_floorplans(p)
    assert f"{tmp_path / 'absent' / 'houseexpo'}: HouseExpo directory not found" in str(err.value)
    assert "floorplans.houseexpo_dir" in str(err.value) and "github.com/TeaganLi/HouseExpo" in str(err.value)
