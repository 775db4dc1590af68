"""A fitted selector as a folder artifact (config.json + state_dict.pt, see selectors/registry.py)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from components.selectors.base import Selector
from components.selectors.registry import load_selector, save_selector


@dataclass(frozen=True)
class FittedSelector:
    """One trained selector (VBLL heads, MoE gate, MLP regressor, MC dropout or NeuraLCB)."""

    KIND = "selector"

    selector: Selector
    """The fitted model; `selector.name` says which."""

    def save(self, folder: Path) -> None:
        """config.json and state_dict.pt."""
        save_selector(self.selector, folder)

    @classmethod
    def load(cls, folder: Path) -> FittedSelector:
        """Rebuild from the folder alone."""
        return cls(load_selector(folder))
