"""Refuse a run before it starts when a stage it selects would be refused part-way on this machine.

    python -m pipeline.preflight [SELECT]   # SELECT as `dagster asset materialize --select`, default "*"

Exit 2 with the reason on stderr, else 0 silently. One case today: a checkpoint asset in the selection whose
`models.train.precision` is bf16 on a CPU without bf16 instructions (`emulated_bf16_refusal`): its training
refuses to start, but only after the demonstrations it reads have run (minutes on the paper profile).
`./dev materialize` and `./dev rerun` call it first.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import dagster as dg

from components.models.train import emulated_bf16_refusal
from params import Profile
from pipeline.assets.models import device

CHECKPOINT_ASSETS = ("diffusion_checkpoint", "mattdiff_checkpoint")
"""The assets that train (pipeline/assets/models.py)."""


def refusal(select: str, profile: Profile, definitions: dg.Definitions, on: str | None = None) -> str | None:
    """Why the run of `select` would be refused on this machine (`on`: the training device, default the
    pipeline's), or None. The selection is resolved as Dagster's CLI resolves it (comma-separated)."""
    graph = definitions.get_repository_def().asset_graph
    with warnings.catch_warnings():  # Dagster's own selection parser warns of its beta parameters
        warnings.simplefilter("ignore")
        keys = dg.AssetSelection.from_coercible(select.split(",")).resolve(graph)
    training = sorted(name for name in (k.to_user_string() for k in keys) if name in CHECKPOINT_ASSETS)
    if not training:
        return None
    why = emulated_bf16_refusal(profile.models.train.precision, on or device())
    return None if why is None else f"profile {profile.name!r}: {', '.join(training)} would not train. {why}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("select", nargs="?", default="*")
    args = parser.parse_args(argv)
    from pipeline.definitions import PROFILE, defs

    why = refusal(args.select, PROFILE, defs)
    if why is not None:
        print(f"pipeline.preflight: {why}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
