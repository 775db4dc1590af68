"""`components.seeding.children`: the same children on every call, equal to a fresh sequence's first spawn.

`SeedSequence.spawn` advances a counter on the sequence it is called on; these tests pin down that
`children` is free of that state (the cause of issue 13: a second method on the same paired episode in one
process drew other expert streams).
"""

import numpy as np
import pytest

from components.seeding import as_seed_sequence, children


def _states(seqs) -> list[list[int]]:
    return [s.generate_state(4).tolist() for s in seqs]


@pytest.mark.parametrize("entropy", [0, 7, 2**63 + 11])
@pytest.mark.parametrize("spawn_key", [(), (3,), (1, 4)])
def test_children_equal_the_first_spawn_of_a_fresh_copy(entropy, spawn_key):
    parent = np.random.SeedSequence(entropy, spawn_key=spawn_key)
    fresh = np.random.SeedSequence(entropy, spawn_key=spawn_key)
    assert _states(children(parent, 3)) == _states(fresh.spawn(3))


def test_children_do_not_advance_the_parent_and_repeat_exactly():
    parent = np.random.SeedSequence(5)
    first = _states(children(parent, 2))
    assert parent.n_children_spawned == 0
    assert _states(children(parent, 2)) == first
    # The stateful call that children replaces gives other streams the second time.
    parent.spawn(2)
    assert _states(parent.spawn(2)) != first
    assert _states(children(parent, 2)) == first


def test_children_are_distinct_streams():
    kids = _states(children(np.random.SeedSequence(1), 4))
    assert len({tuple(k) for k in kids}) == 4


def test_children_reject_bad_input():
    with pytest.raises(TypeError, match="SeedSequence"):
        children(3, 2)
    with pytest.raises(ValueError, match="n must be >= 1"):
        children(np.random.SeedSequence(0), 0)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3", None])
def test_as_seed_sequence_names_the_argument(bad):
    with pytest.raises(TypeError, match="episode_seed must be an int >= 0"):
        as_seed_sequence(bad, "episode_seed")


def test_as_seed_sequence_of_an_int_is_the_int_seed():
    assert _states([as_seed_sequence(9)]) == _states([np.random.SeedSequence(9)])
