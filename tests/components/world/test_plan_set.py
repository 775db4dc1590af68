"""Training and held-out plans of a profile (`load_plan_set`), and the FloorPlanSet folder round trip."""

from pathlib import Path

import numpy as np
import pytest

from components.world.floorplan import FloorPlanError
from components.world.plan_set import FloorPlanSet, load_plan_set
from params.world import FloorplanParams, ProceduralPlanParams

HELD = ("0016652bf7b3ec278d54e0ef94476eb8", "f0e21f36ec5bda725e638e9c67f0d73e")


def _procedural(**kw) -> FloorplanParams:
    return FloorplanParams(
        source="procedural", px_per_m=20.0, procedural=ProceduralPlanParams(seeds=(0, 1, 2)), **kw
    )


def test_heldout_ids_move_loaded_plans_out_of_training():
    s = load_plan_set(_procedural(heldout_ids=("procedural-1",)))
    assert [p.name for p in s.plans] == ["procedural-0", "procedural-2"]
    assert [p.name for p in s.heldout] == ["procedural-1"]


def test_heldout_houseexpo_plans_join_any_training_source(shared_data: Path):
    s = load_plan_set(
        _procedural(
            houseexpo_dir=shared_data / "houseexpo", heldout_houseexpo_ids=HELD, heldout_ids=("procedural-2",)
        )
    )
    assert [p.name for p in s.plans] == ["procedural-0", "procedural-1"]
    assert [p.name for p in s.heldout] == ["procedural-2", *HELD]
    assert all(p.source == "houseexpo" for p in s.heldout[1:])


def test_round_trip_keeps_roles(tmp_path: Path, shared_data: Path):
    s = load_plan_set(_procedural(houseexpo_dir=shared_data / "houseexpo", heldout_houseexpo_ids=HELD[:1]))
    s.save(tmp_path)
    back = FloorPlanSet.load(tmp_path)
    assert [p.name for p in back.plans] == [p.name for p in s.plans]
    assert [p.name for p in back.heldout] == [p.name for p in s.heldout]
    np.testing.assert_array_equal(back.heldout[0].free, s.heldout[0].free)


def test_errors_name_the_parameter(tmp_path: Path, shared_data: Path):
    with pytest.raises(ValueError, match="houseexpo_dir is required when floorplans.heldout_houseexpo_ids"):
        _procedural(heldout_houseexpo_ids=HELD)
    with pytest.raises(ValueError, match="repeats an id"):
        _procedural(houseexpo_dir=tmp_path, heldout_houseexpo_ids=(HELD[0], HELD[0]))
    with pytest.raises(FloorPlanError, match="heldout_houseexpo_ids not found"):
        load_plan_set(_procedural(houseexpo_dir=tmp_path / "nowhere", heldout_houseexpo_ids=HELD))
    with pytest.raises(FloorPlanError, match="every loaded plan is held out"):
        load_plan_set(_procedural(heldout_ids=("procedural-0", "procedural-1", "procedural-2")))
    with pytest.raises(FloorPlanError, match="also training plans"):
        load_plan_set(
            FloorplanParams(
                source="houseexpo",
                px_per_m=10.0,
                houseexpo_dir=shared_data / "houseexpo",
                houseexpo_ids=HELD,
                heldout_houseexpo_ids=HELD[:1],
            )
        )
