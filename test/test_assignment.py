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


# --- capacities (n_t < n_v) and reallocation (§5.2-5.3) ----------------------------------
from exit_allocator.assignment import (  # noqa: E402
    UNREACHABLE,
    reachability_penalty,
    reallocate,
    wishlist_assign,
)

pytestmark = pytest.mark.unit


def _brute_capacitated(r, caps):
    n_v, n_t = r.shape
    best = np.inf
    for choice in itertools.product(range(n_t), repeat=n_v):
        if np.all(np.bincount(choice, minlength=n_t) <= caps):
            best = min(best, sum(r[i, choice[i]] for i in range(n_v)))
    return best


def test_exact_matches_brute_force_and_is_never_worse_than_the_wishlist():
    rng = np.random.default_rng(1)
    worse = 0
    for _ in range(40):
        n_v, n_t = rng.integers(3, 7), rng.integers(2, 4)
        caps = rng.integers(1, 4, n_t)
        while caps.sum() < n_v:
            caps[rng.integers(n_t)] += 1
        r = rng.uniform(0, 10, (n_v, n_t))
        exact, heur = assign(r, caps), wishlist_assign(r, caps)
        for a in (exact, heur):
            assert np.all(np.bincount(a, minlength=n_t) <= caps)
        assert total_cost(r, exact) == pytest.approx(_brute_capacitated(r, caps))
        assert total_cost(r, exact) <= total_cost(r, heur) + 1e-12
        worse += total_cost(r, heur) > total_cost(r, exact) + 1e-9
    assert worse > 0          # the heuristic is not optimal in general (here: some of 40 cases)


def test_wishlist_by_hand():
    r = np.array([[1.0, 2, 3], [1.1, 2, 3], [1.2, 1.3, 3], [5, 5, 1]])
    # all three first wish for exit 0 (capacity 1): vehicle 0 keeps it, vehicle 1 moves to its
    # next admissible exit (1), vehicle 2 finds exit 1 full and takes 2
    assert wishlist_assign(r, np.array([1, 1, 2])).tolist() == [0, 1, 2, 2]
    assert assign(r, np.array([1, 1, 2])).tolist() == [0, 2, 1, 2]


def test_reachability_penalty_eq11():
    # d = 35 m: T_danger = 50 s, T_safe = 70 s
    s = reachability_penalty(np.array([35.0, 35.0, 35.0, 35.0]), np.array([80.0, 70.0, 60.0, 40.0]), 0.7, 1.1, 15.0)
    np.testing.assert_allclose(s, [0.0, 0.0, 0.25, 2.25])


KW = dict(v_opt=0.7, v_max=1.0, f_safe=1.1, t_margin=15.0, method="exact")


def test_reallocation_lowers_the_total_cost():
    # two vehicles have swapped sides since the first round: swapping exits is better
    rows = np.array([[4.0, 1.0], [1.0, 4.0]])
    dist = np.array([[40.0, 10.0], [10.0, 40.0]])
    new, info = reallocate(rows, dist, 250.0, np.array([0, 1]), np.array([1, 1]), hysteresis=0.05, **KW)
    assert new.tolist() == [1, 0]
    assert info["best_total"] < info["current_total"]


def test_hysteresis_keeps_a_near_equal_assignment():
    rows = np.array([[1.00, 1.02], [1.02, 1.00]])
    dist = np.full((2, 2), 10.0)
    cur = np.array([1, 0])                          # 2.04 against the optimum 2.00: within 5 %
    kept, _ = reallocate(rows, dist, 250.0, cur, np.array([1, 1]), hysteresis=0.05, **KW)
    assert kept.tolist() == [1, 0]
    moved, _ = reallocate(rows, dist, 250.0, cur, np.array([1, 1]), hysteresis=0.0, **KW)
    assert moved.tolist() == [0, 1]


def test_unreachable_nearest_exit_is_avoided():
    # exit 0 is cheaper by eq. 10 but 60 m away with 50 s left: out of reach even at v_max;
    # exit 1 is 20 m away (T_danger 29 s, T_safe 47 s < 50 s: no penalty)
    rows = np.array([[0.5, 2.0]])
    dist = np.array([[60.0, 20.0]])
    new, _ = reallocate(rows, dist, 50.0, np.array([1]), np.array([1, 1]), hysteresis=0.05, **KW)
    assert new.tolist() == [1]
    # with time to spare it would take the cheaper one
    new, _ = reallocate(rows, dist, 250.0, np.array([1]), np.array([1, 1]), hysteresis=0.05, **KW)
    assert new.tolist() == [0]


def test_time_penalty_alone_steers_to_the_reachable_exit():
    # both reachable at v_max, but exit 0 is tight at v_opt: s_ij outweighs its lower row cost
    rows = np.array([[1.0, 1.3], [5.0, 5.0]])
    dist = np.array([[45.0, 10.0], [30.0, 30.0]])
    s = reachability_penalty(dist, 60.0, 0.7, 1.1, 15.0)
    assert s[0, 0] > 1.0 and s[0, 1] == 0.0
    new, _ = reallocate(rows, dist, 60.0, None, np.array([1, 1]), hysteresis=0.05, **KW)
    assert new.tolist() == [1, 0]
    assert UNREACHABLE > 1e5


def test_comfortable_only_keeps_a_late_swap_from_happening():
    # 30 s left; vehicle 0 would gain by moving to exit 1, 12 m away: T_danger 17.1 s,
    # T_safe 33.9 s > 30 s, so eq. 11 only adds s = 0.06 and the paper's rule swaps
    rows = np.array([[3.0, 1.0], [1.0, 3.0]])
    dist = np.array([[5.0, 12.0], [12.0, 5.0]])
    swapped, _ = reallocate(rows, dist, 30.0, np.array([0, 1]), np.array([1, 1]), hysteresis=0.05, **KW)
    assert swapped.tolist() == [1, 0]
    kept, _ = reallocate(rows, dist, 30.0, np.array([0, 1]), np.array([1, 1]), hysteresis=0.05,
                         comfortable_only=True, **KW)
    assert kept.tolist() == [0, 1]
    # with T_safe to spare (60 s) the same swap goes ahead
    swapped, _ = reallocate(rows, dist, 60.0, np.array([0, 1]), np.array([1, 1]), hysteresis=0.05,
                            comfortable_only=True, **KW)
    assert swapped.tolist() == [1, 0]
