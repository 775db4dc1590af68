"""The set of floor plans one profile uses, as a folder artifact."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from components.world.floorplan import FloorPlanError, load_floorplans, load_houseexpo
from components.world.grid import FloorPlan
from params import resolve_path
from params.world import FloorplanParams


@dataclass(frozen=True)
class FloorPlanSet:
    """Training plans and held-out plans of a profile."""

    KIND = "floorplans"

    plans: tuple[FloorPlan, ...]
    """Plans used for demonstrations and the paired evaluation."""
    heldout: tuple[FloorPlan, ...] = ()
    """Plans never seen in demonstrations, for the held-out evaluation."""

    def __post_init__(self) -> None:
        if not self.plans:
            raise ValueError("FloorPlanSet needs at least one training plan")
        names = [p.name for p in self.plans + self.heldout]
        if len(set(names)) != len(names):
            raise ValueError(f"FloorPlanSet: duplicate plan names {names}")

    def save(self, folder: Path) -> None:
        """Write one `.npy` grid per plan and an index."""
        index = []
        for role, group in (("train", self.plans), ("heldout", self.heldout)):
            for i, plan in enumerate(group):
                fname = f"{role}-{i:03d}.npy"
                np.save(folder / fname, plan.free)
                index.append(
                    {
                        "role": role,
                        "file": fname,
                        "name": plan.name,
                        "px_per_m": plan.px_per_m,
                        "source": plan.source,
                    }
                )
        (folder / "plans.json").write_text(json.dumps(index, indent=2))

    @classmethod
    def load(cls, folder: Path) -> FloorPlanSet:
        """Rebuild from a folder written by `save`."""
        index = json.loads((folder / "plans.json").read_text())
        groups: dict[str, list[FloorPlan]] = {"train": [], "heldout": []}
        for row in index:
            free = np.load(folder / row["file"], allow_pickle=False)
            groups[row["role"]].append(
                FloorPlan(row["name"], free.astype(bool), row["px_per_m"], row["source"])
            )
        return cls(tuple(groups["train"]), tuple(groups["heldout"]))

    def by_name(self, name: str) -> FloorPlan:
        """The plan called `name`, training or held-out."""
        for plan in self.plans + self.heldout:
            if plan.name == name:
                return plan
        raise KeyError(f"no plan named {name!r}; have {[p.name for p in self.plans + self.heldout]}")


def load_plan_set(p: FloorplanParams) -> FloorPlanSet:
    """A profile's training and held-out plans.

    Training plans are those `load_floorplans` gives minus `p.heldout_ids`; held-out plans are those named
    by `p.heldout_ids`, then every `p.heldout_houseexpo_ids` plan from `p.houseexpo_dir` (whatever the
    training source is), in that order.

    Args:
        p: the floor-plan params slice.

    Returns:
        The FloorPlanSet.

    Raises:
        FloorPlanError: for a missing or invalid file, a held-out id that names no plan, a held-out plan
            that is also a training plan, or when every loaded plan is held out.
    """
    plans = load_floorplans(p)
    held = set(p.heldout_ids)
    train = tuple(pl for pl in plans if pl.name not in held)
    heldout = [pl for pl in plans if pl.name in held]
    if p.heldout_houseexpo_ids:
        assert p.houseexpo_dir is not None  # guaranteed by FloorplanParams validation
        folder = resolve_path(p.houseexpo_dir)
        if not folder.is_dir():
            raise FloorPlanError(
                f"{folder}: HouseExpo directory of floorplans.heldout_houseexpo_ids not found"
            )
        clash = sorted(set(p.heldout_houseexpo_ids) & {pl.name for pl in train})
        if clash:
            raise FloorPlanError(f"floorplans.heldout_houseexpo_ids {clash} are also training plans")
        heldout += [
            load_houseexpo(folder / f"{plan_id}.json", p.px_per_m, margin_px=p.margin_px)
            for plan_id in p.heldout_houseexpo_ids
        ]
    if not train:
        raise FloorPlanError("floorplans: every loaded plan is held out; no training plan is left")
    return FloorPlanSet(train, tuple(heldout))
