"""Selector registry: the one table of selector kinds, fit / save / load, and ``choose_expert``.

``SELECTORS`` says everything about a kind once: its name, the ``SelectorParams`` section its fit reads,
the part of the shared standardization it reads, a description, and the asset that holds the fitted
selector. The pipeline's selector assets, the method
registry's chooser -> asset map (components/evaluation/registry.py) and the params each selector asset
hashes all derive from it.

| name       | fit                   | params section          | asset                    | typical rule |
|------------|-----------------------|-------------------------|--------------------------|--------------|
| vbll       | ``fit_vbll_heads``    | ``SelectorParams.vbll`` | ``vbll_heads``           | lcb          |
| moe        | ``fit_moe_gate``      | ``SelectorParams.mlp``  | ``moe_gate``             | greedy       |
| mlp        | ``fit_mlp_regressor`` | ``SelectorParams.mlp``  | ``mlp_regressor``        | greedy       |
| mc_dropout | ``fit_mc_dropout``    | ``SelectorParams.mlp``  | ``mc_dropout_regressor`` | lcb          |
| neuralcb   | ``fit_neuralcb``      | ``SelectorParams.mlp``  | ``neuralcb_regressor``   | lcb          |

Every fit also reads ``SelectorParams.standardization``, the one reward and feature standardization all
reward heads share (``base.py``; the MoE gate uses only its ``features``).

A saved selector is a folder with ``config.json`` (its ``config()``, which names it) and
``state_dict.pt`` (a flat dict of tensors, read back with ``weights_only=True``; no pickled objects).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from components.experts.experts import K
from components.selectors import rules
from components.selectors.base import Selector
from components.selectors.mc_dropout import MCDropoutRegressor, fit_mc_dropout
from components.selectors.mlp import MLPRegressor, fit_mlp_regressor
from components.selectors.moe import MoEGate, fit_moe_gate
from components.selectors.neuralcb import NeuraLCB, fit_neuralcb
from components.selectors.vbll import VBLLHeads, fit_vbll_heads
from params.selectors import SelectorParams

CONFIG_FILE = "config.json"
STATE_FILE = "state_dict.pt"


@dataclass(frozen=True)
class SelectorSpec:
    """How to fit and rebuild one selector kind."""

    name: str
    """Registry key, also the method registry's chooser name."""
    section: Literal["vbll", "mlp"]
    """The ``SelectorParams`` field ``fit`` reads (with ``SelectorParams.seed``); the asset hashes both."""
    standardization: Literal["standardization", "standardization.features"]
    """The part of ``SelectorParams.standardization`` the fit reads: all of it for a reward model, only the
    features for the MoE gate (it predicts no reward)."""
    description: str
    """What the fitted selector is, shown on its asset."""
    asset: str
    """The Dagster asset that holds the fitted selector."""
    fit: Callable[..., Selector]
    """``fit(phi (N, D), r (N,), k (N,), section, seed, *, standardization, n_experts=K) -> Selector``."""
    from_state: Callable[[dict[str, Any], dict[str, torch.Tensor]], Selector]
    """Rebuild from ``(config, state_dict)``."""

    def params(self, p: SelectorParams) -> Any:
        """The params section ``fit`` reads."""
        return getattr(p, self.section)


_TABLE = (
    SelectorSpec(
        "vbll",
        "vbll",
        "standardization",
        "Multi-head VBLL: one Bayesian last-layer head per expert, eq. (9)-(15).",
        "vbll_heads",
        fit_vbll_heads,
        VBLLHeads.from_state,
    ),
    SelectorSpec(
        "moe",
        "mlp",
        "standardization.features",
        "MoE softmax gate predicting the generating expert.",
        "moe_gate",
        fit_moe_gate,
        MoEGate.from_state,
    ),
    SelectorSpec(
        "mlp",
        "mlp",
        "standardization",
        "Deterministic multi-head MLP regression of each expert's reward.",
        "mlp_regressor",
        fit_mlp_regressor,
        MLPRegressor.from_state,
    ),
    SelectorSpec(
        "mc_dropout",
        "mlp",
        "standardization",
        "MLP regressor with dropout, scored by MC dropout passes.",
        "mc_dropout_regressor",
        fit_mc_dropout,
        MCDropoutRegressor.from_state,
    ),
    SelectorSpec(
        "neuralcb",
        "mlp",
        "standardization",
        "NeuraLCB: neural reward model with a network-gradient (NTK) confidence width.",
        "neuralcb_regressor",
        fit_neuralcb,
        NeuraLCB.from_state,
    ),
)
SELECTORS: dict[str, SelectorSpec] = {s.name: s for s in _TABLE}
"""Every selector kind by name, in the table's order."""


def _spec(name: str) -> SelectorSpec:
    if name not in SELECTORS:
        raise ValueError(f"unknown selector {name!r}; known: {sorted(SELECTORS)}")
    return SELECTORS[name]


def fit_selector(
    name: str, phi: np.ndarray, r: np.ndarray, k: np.ndarray, p: SelectorParams, *, n_experts: int = K
) -> Selector:
    """Fit ``name`` on ``phi (N, D)``, ``r (N,)`` nats, ``k (N,)`` with its params section, ``p.seed`` and the
    standardization ``p.standardization`` that every selector shares."""
    spec = _spec(name)
    return spec.fit(phi, r, k, spec.params(p), p.seed, standardization=p.standardization, n_experts=n_experts)


def selector_from_state(config: dict[str, Any], state: dict[str, torch.Tensor]) -> Selector:
    """Rebuild a selector from its ``config()`` (which carries 'name') and ``state_dict()``."""
    return _spec(config["name"]).from_state(config, state)


def save_selector(selector: Selector, folder: Path) -> None:
    """Write ``config.json`` and ``state_dict.pt`` into ``folder`` (created if missing)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / CONFIG_FILE).write_text(json.dumps(selector.config(), indent=2, sort_keys=True))
    torch.save(selector.state_dict(), folder / STATE_FILE)


def load_selector(folder: Path) -> Selector:
    """Inverse of ``save_selector``."""
    folder = Path(folder)
    config = json.loads((folder / CONFIG_FILE).read_text())
    state = torch.load(folder / STATE_FILE, weights_only=True, map_location="cpu")
    return selector_from_state(config, state)


def choose_expert_and_change(
    selector: Selector, rule: rules.Rule, lam: float, phi: np.ndarray, rng: np.random.Generator | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``choose_expert`` plus, per context, whether the rule changed Greedy's choice (``greedy_changed``).

    Returns:
        ``k (B,) int64`` and ``changed (B,) bool``; one set of scores and one draw serve both.
    """
    mean, std = selector.scores(phi)
    k = rules.select(rule, mean, std, lam, rng)
    return k, rules.greedy_changed(mean, k)


def choose_expert(
    selector: Selector, rule: rules.Rule, lam: float, phi: np.ndarray, rng: np.random.Generator | None = None
) -> np.ndarray:
    """One expert per context: the selector's scores, then the rule's argmax (eq. (16)-(17) for 'lcb').

    Args:
        selector: a fitted selector (MoE supports only rule 'greedy': its scores are probabilities).
        rule: 'greedy', 'lcb', 'ucb' or 'ts'.
        lam: lambda of 'lcb' / 'ucb'.
        phi: (B, D) features.
        rng: generator for 'ts'.

    Returns:
        k (B,) int64.
    """
    return choose_expert_and_change(selector, rule, lam, phi, rng)[0]
