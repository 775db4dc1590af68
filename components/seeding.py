"""Seed streams that never change with use: the one way the project splits a `SeedSequence`.

`np.random.SeedSequence.spawn` is stateful: every call advances the sequence's spawn counter, so the same
`EpisodeSeeds` object spawned a second time in one process (a second method on the same paired episode, a
branch, a lockstep batch, an episode retried) yields different children, and the result would depend on
what ran before it in the process. `children` derives the i-th child from the sequence's identity alone
(entropy, spawn key, pool size), exactly as the first `spawn` call on a fresh copy would, and never
touches the sequence it is given [R].
"""

from __future__ import annotations

import numpy as np


def children(seed: np.random.SeedSequence, n: int) -> list[np.random.SeedSequence]:
    """The first `n` children of `seed`, the same on every call and in every process.

    Equal to `fresh_copy(seed).spawn(n)`; `seed` itself is not mutated.

    Args:
        seed: the parent stream.
        n: number of children, >= 1.

    Returns:
        n SeedSequences with spawn keys `seed.spawn_key + (i,)`, i = 0..n-1.

    Raises:
        TypeError: if `seed` is not a SeedSequence.
        ValueError: if n < 1.
    """
    if not isinstance(seed, np.random.SeedSequence):
        raise TypeError(f"seed must be a numpy SeedSequence, got {type(seed).__name__}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return [
        np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, i), pool_size=seed.pool_size)
        for i in range(n)
    ]


def as_seed_sequence(seed: int | np.random.SeedSequence, name: str = "seed") -> np.random.SeedSequence:
    """A SeedSequence for an int >= 0 or a SeedSequence (returned as is: `children` never mutates it).

    Raises:
        TypeError: naming `name`, for anything else.
    """
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool) and seed >= 0:
        return np.random.SeedSequence(int(seed))
    raise TypeError(f"{name} must be an int >= 0 or a numpy SeedSequence, got {seed!r}")
