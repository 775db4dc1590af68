"""The fitted-selector artifact: its kind in the store and an exact round trip through the store."""

from __future__ import annotations

import numpy as np

from components.artifacts import ARTIFACT_KINDS, load_artifact, save_artifact
from components.selectors.artifact import FittedSelector
from components.selectors.registry import fit_selector
from params.selectors import MLPSelectorParams, SelectorParams, VBLLParams

TINY = SelectorParams(
    vbll=VBLLParams(epochs=2, batch_size=64), mlp=MLPSelectorParams(hidden=8, epochs=2, mc_passes=3)
)


def test_the_store_knows_the_kind_selector() -> None:
    assert FittedSelector.KIND == "selector" and ARTIFACT_KINDS["selector"] is FittedSelector


def test_every_selector_round_trips_through_the_store(tmp_path) -> None:
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(90, 4)).astype(np.float32)
    r, k = rng.normal(size=90) - 10.0, np.arange(90) % 3
    for name in ("vbll", "mlp", "mc_dropout", "neuralcb", "moe"):
        fitted = FittedSelector(fit_selector(name, phi, r, k, TINY))
        save_artifact(fitted, tmp_path / name, {"params": {"seed": TINY.seed}})
        back = load_artifact(tmp_path / name, "selector")
        assert type(back) is FittedSelector and type(back.selector) is type(fitted.selector)
        for ours, theirs in zip(back.selector.scores(phi[:5]), fitted.selector.scores(phi[:5]), strict=True):
            if theirs is None:
                assert ours is None
            else:
                np.testing.assert_array_equal(ours, theirs)
