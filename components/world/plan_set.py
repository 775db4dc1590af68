"""The set of floor plans one profile uses, as a folder artifact."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from components.world.grid import FloorPlan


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
