import math

import numpy as np
import pytest

from fleet_core.dynamics import rollout
from fleet_core.grid import ExplorationGrid
from uav_agent.costs import (
    Problem,
    Weights,
    allocation_row,
    ball_distance,
    collision_penalty,
    evaluate,
    exploration_gain,
    footprint_offsets,
    k_d,
    mean_distance,
    neighbours_in_reach,
    reference_path,
    reference_speed,
    step_mask,
    terminal_step,
)
from uav_agent.mpc import candidate_inputs
from uav_agent.weighting import Balance

pytestmark = pytest.mark.unit


def test_collision_penalty_reading_notes_items_1_2(params):
    d = np.array([0.0, 4.0, 6.0, 8.0, 8.0001, 20.0])
    pen = collision_penalty(d, params)
    assert pen[0] == pytest.approx((1 - math.tanh(-9)) / 2)
    assert pen[1] == pytest.approx((1 - math.tanh(-3)) / 2)       # 0.99753
    assert pen[2] == pytest.approx(0.5)                            # inflexion at beta = 6 m
    assert pen[3] == pytest.approx(0.0024726, abs=1e-7)            # < 5 % of the maximum
    assert pen[4] == 0.0 and pen[5] == 0.0                         # cut off beyond d_safe


def test_normalisation_coefficients(params):
    w = Weights.from_params(params)
    swath = 1.0 * 21 * 5 + 25 * (math.pi / 2 - 2 / math.pi)        # 128.36 m^2
    assert w.expl == pytest.approx(2 * 6.25 / swath)
    assert w.coll == pytest.approx(5 / 21)
    assert w.mv == pytest.approx(0.3 / (21 * 0.16))
    assert w.momega == pytest.approx(0.2 / (21 * 0.25))
    assert w.mt == pytest.approx(2 / (21 * 1.7))
    assert w.mf == pytest.approx(1 / 21)
    assert w.u == pytest.approx(0.5 / (2 * 0.02))
    assert k_d(40.0, params) == pytest.approx(1 / (21 * 1600))


def test_straight_pass_gain_matches_the_normalisation(params):
    # a pass at v_max through fresh ground, far from the border, gains about 1 / k_expl cells
    n = 200
    grid = np.zeros((n, n))
    p = params.replace(field_size_m=500.0)
    px = 100.0 + np.arange(1, 22)[None, :] * 1.0
    py = np.full_like(px, 101.3)
    gain = exploration_gain(px, py, grid, p)[0]
    w = Weights.from_params(p)
    assert gain * w.expl / p.w_expl == pytest.approx(1.0, rel=0.08)


def test_exploration_gain_equals_a_real_map_update(params):
    rng = np.random.default_rng(7)
    grid = np.clip(rng.uniform(-0.5, 1.3, (32, 32)), 0, 1)
    state = np.array([3.0, 70.0, 0.8, 2.0, 0.3])                   # near a corner: window clipping
    u = candidate_inputs(state, params)
    px, py, *_ = rollout(state, u, params.hp_steps, params.dt_s)
    gains = exploration_gain(px, py, grid, params)
    for k in range(0, u.shape[0], 23):
        g = ExplorationGrid(78, 2.5, 5)
        g.G = grid.copy()
        g.observe(np.column_stack([px[k], py[k]]))
        assert gains[k] == pytest.approx(g.G.sum() - grid.sum(), abs=1e-9)


def test_footprint_offsets_drop_unreachable_corners():
    orow, ocol = footprint_offsets(5.0, 2.5)
    assert len(orow) == 21 and (2, 2) not in set(zip(orow.tolist(), ocol.tolist()))


def test_reference_speed_reaches_the_exit_at_the_end(params):
    assert reference_speed(35.0, 70.0, params) == pytest.approx(0.5)
    assert reference_speed(35.0, 300.0, params) == params.v_min
    assert reference_speed(35.0, 20.0, params) == params.v_max


def test_reference_path_stops_at_the_exit(params):
    ref = reference_path(np.array([0.0, 0.0, 0.7, 0, 0]), np.array([3.0, 4.0]), params, remaining=10.0)
    np.testing.assert_allclose(ref[0], [0.3, 0.4])        # 5 m in 10 s: 0.5 m/s
    np.testing.assert_allclose(ref[-1], [3.0, 4.0])


def test_ball_distance_and_terminal_step(params):
    assert ball_distance(3.0, 4.0, 1.0) == pytest.approx(4.0)
    assert ball_distance(0.3, 0.0, 1.0) == 0.0
    assert terminal_step(300.0, params) == 21
    assert terminal_step(5.0, params) == 5 and terminal_step(4.5, params) == 5
    np.testing.assert_array_equal(step_mask(3.0, params)[:4], [1, 1, 1, 0])


def _problem(params, balance, others=None, remaining=300.0):
    grid = np.zeros((32, 32))
    state = np.array([20.0, 20.0, 0.7, 0.0, 0.0])
    others = np.zeros((0, params.hp_steps, 2)) if others is None else others
    return Problem(state, np.array([40.0, 20.0]), others, grid, remaining, balance)


# 20 m to go in 20 / 0.7 s: the reference flies at exactly v_opt
_ON_TIME = 20.0 / 0.7 + 21.0


def test_exit_terms_by_hand(params):
    """Straight flight at v_opt towards the exit: only phi_mf and the rounding of mt remain."""
    w = Weights.from_params(params)
    prob = _problem(params, Balance(0.0, 1.0, 1.0), remaining=_ON_TIME)
    prob.remaining = 20.0 / 0.7                  # reference speed d / T = v_opt
    total, parts = evaluate(np.zeros((1, 2, 2)), prob, params, w, with_parts=True)
    assert parts["mv"][0] == pytest.approx(0.0, abs=1e-12)
    assert parts["momega"][0] == 0.0
    # on the reference exactly: only the 1 mm floor of the smooth norm is left
    assert parts["mt"][0] == pytest.approx(w.mt * 1e-3 * sum(1 / t for t in range(1, 22)), rel=1e-6)
    # after 21 s at 0.7 m/s the vehicle is 20 - 14.7 = 5.3 m from the exit, 4.3 m from the ball
    assert parts["mf"][0] == pytest.approx(w.mf * 4.3, rel=1e-6)     # smooth norm: +1e-7 m
    assert total[0] == pytest.approx(sum(parts[k][0] for k in ("coll", "expl", "mv", "momega", "mt", "mf")))


def test_speed_error_term_by_hand(params):
    w = Weights.from_params(params)
    prob = _problem(params, Balance(0.0, 0.0, 0.0))
    u = np.array([[[0.1, 0.0], [0.1, 0.0]]])                      # v: 0.8 then 0.9 for 20 steps
    _, parts = evaluate(u, prob, params, w, with_parts=True)
    assert parts["mv"][0] == pytest.approx(w.mv * (0.1**2 + 20 * 0.2**2))


def test_collision_term_by_hand(params):
    w = Weights.from_params(params)
    # a neighbour parked 6 m ahead on the path's line for the whole horizon
    state_path = 20.0 + 0.7 * np.arange(1, 22)
    others = np.column_stack([state_path + 6.0, np.full(21, 20.0)])[None]
    prob = _problem(params, Balance(0.0, 0.0, 0.0), others=others)
    _, parts = evaluate(np.zeros((1, 2, 2)), prob, params, w, with_parts=True)
    assert parts["coll"][0] == pytest.approx(w.coll * 21 * 0.5)
    # the same neighbour after the end of the mission is not counted
    prob = _problem(params, Balance(0.0, 0.0, 0.0), others=others, remaining=4.0)
    _, parts = evaluate(np.zeros((1, 2, 2)), prob, params, w, with_parts=True)
    assert parts["coll"][0] == pytest.approx(w.coll * 4 * 0.5)


def test_allocation_row_prefers_the_nearer_exit_and_is_near_the_true_minimum(params):
    state = np.array([10.0, 10.0, 0.7, 0.0, 0.0])
    exits = np.array([[30.0, 10.0], [10.0, 60.0]])
    kd = k_d(mean_distance(state[None, :2], exits), params)
    row = allocation_row(candidate_inputs(state, params), state, exits, kd, params)
    assert row[0] < row[1]
    # against a dense 9^4 search
    lv = np.linspace(-0.1, 0.1, 9)
    dense = np.array(np.meshgrid(lv, lv, lv, lv)).reshape(4, -1).T.reshape(-1, 2, 2)
    best = allocation_row(dense, state, exits, kd, params)
    np.testing.assert_array_less(best - 1e-12, row)
    np.testing.assert_allclose(row, best, rtol=0.03)


def test_mean_distance_eq13():
    assert mean_distance(np.array([[0.0, 0.0], [0.0, 2.0]]), np.array([[0.0, 1.0]])) == pytest.approx(1.0)


def test_neighbours_out_of_reach_are_dropped_and_change_nothing(params):
    p = params
    state = np.array([10.0, 10.0, 0.7, 0.0, 0.0])
    hp = p.hp_steps
    steps = np.arange(1, hp + 1)
    # at step t the vehicle can be v_max t dt = t m away; d_safe = 8 m
    near = np.stack([10.0 + 9.5 * np.ones(hp), np.full(hp, 10.0)], axis=1)    # 9.5 <= 1 + 8 at t = 2
    edge = np.stack([10.0 + steps + 8.0, np.full(hp, 10.0)], axis=1)         # exactly at the bound
    far = np.stack([10.0 + steps + 8.01, np.full(hp, 10.0)], axis=1)         # just beyond, every step
    kept = neighbours_in_reach(state, np.stack([near, edge, far]), p)
    assert kept.shape == (2, hp, 2)
    assert np.array_equal(kept[1], edge)
    # the dropped one contributes exactly nothing to any candidate's cost
    u = candidate_inputs(state, p)
    grid = np.zeros((32, 32))
    full = Problem(state, np.array([60.0, 60.0]), np.stack([near, edge, far]), grid, 200.0, Balance(1, 0.2, 0.2))
    cut = Problem(state, np.array([60.0, 60.0]), kept, grid, 200.0, Balance(1, 0.2, 0.2))
    w = Weights.from_params(p)
    assert np.array_equal(evaluate(u, full, p, w), evaluate(u, cut, p, w))
