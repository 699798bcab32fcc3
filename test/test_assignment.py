import itertools

import numpy as np
import pytest

from exit_allocator.assignment import assign, total_cost


def test_hand_made_3x3():
    r = np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]])
    # the greedy choice (vehicle 1 -> exit 1) is not optimal: 1 + 2 + 2 = 5 beats 0 + 3 + ... 
    exit_of = assign(r)
    assert exit_of.tolist() == [1, 0, 2]
    assert total_cost(r, exit_of) == 5.0


def test_matches_brute_force_on_random_square_matrices():
    rng = np.random.default_rng(0)
    for _ in range(30):
        r = rng.uniform(0, 10, (5, 5))
        best = min(sum(r[i, perm[i]] for i in range(5)) for perm in itertools.permutations(range(5)))
        assert total_cost(r, assign(r)) == pytest.approx(best)


def test_capacities_by_repeated_columns():
    r = np.array([[1.0, 9.0], [1.0, 9.0], [1.0, 9.0]])
    exit_of = assign(r, np.array([2, 2]))
    assert np.bincount(exit_of, minlength=2).tolist() == [2, 1]


def test_errors():
    with pytest.raises(ValueError, match="cannot take 3 vehicles"):
        assign(np.ones((3, 2)), np.array([1, 1]))
    with pytest.raises(ValueError, match="finite"):
        assign(np.array([[np.nan, 1.0], [1.0, 1.0]]))
