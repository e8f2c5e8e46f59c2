"""Per-flight seeds (bee_experiments.seeds): a keyed SeedSequence derivation, no overlapping ranges."""
import numpy as np
import pytest

from bee_experiments.seeds import PURPOSES, flight_seed


def test_seeds_are_distinct_over_purposes_flights_and_neighbouring_experiment_seeds():
    """The arithmetic it replaces gave seed 1's attempt 900 the seed of seed 2's flight 0."""
    seen = {}
    for seed in range(4):
        for purpose in PURPOSES:
            for n in range(1000):
                v = flight_seed(seed, purpose, n)
                assert 1 <= v < 2 ** 63
                assert v not in seen, (seed, purpose, n, seen.get(v))
                seen[v] = (seed, purpose, n)


def test_a_seed_is_the_spawned_child_of_the_experiments_seed_sequence():
    """Keyed derivation == SeedSequence(seed).spawn: child `purpose`, its child `n` (documented equivalence)."""
    for purpose, key in PURPOSES.items():
        child = np.random.SeedSequence(7).spawn(key + 1)[key].spawn(4)[3]
        assert flight_seed(7, purpose, 3) == max(1, int(child.generate_state(1, np.uint64)[0] >> np.uint64(1)))
    assert flight_seed(7, "attempt", 3) == flight_seed(7, "attempt", 3)     # a function of its arguments


@pytest.mark.parametrize("args", [(1, "attempts", 0), (-1, "trim", 0), (1, "trim", -2), (1.5, "trim", 0)])
def test_bad_arguments_are_refused(args):
    with pytest.raises(ValueError):
        flight_seed(*args)
