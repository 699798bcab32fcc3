import dataclasses
import gc

import numpy as np
import pytest

from uav_agent import mpc
from uav_agent.costs import Problem, evaluate
from uav_agent.mpc import MpcPlanner, candidate_inputs, local_solver, project_feasible
from uav_agent.weighting import Balance, balance

pytestmark = pytest.mark.unit


def _random_problem(rng, p, remaining=None):
    grid = np.clip(rng.uniform(-0.8, 1.4, (32, 32)), 0.0, 1.0)
    state = np.array([*rng.uniform(10, 68, 2), rng.uniform(p.v_min, p.v_max), rng.uniform(-np.pi, np.pi),
                      rng.uniform(-p.omega_max, p.omega_max)])
    others = []
    for _ in range(rng.integers(0, 3)):
        start = state[:2] + rng.uniform(-12, 12, 2)
        vel = rng.uniform(-0.7, 0.7, 2)
        others.append(start + np.arange(1, 22)[:, None] * vel)
    others = np.array(others).reshape(-1, 21, 2)
    exit_xy = rng.uniform(5, 73, 2)
    remaining = rng.uniform(5, 300) if remaining is None else remaining
    dist = float(np.hypot(*(exit_xy - state[:2])))
    return Problem(state, exit_xy, others, grid, remaining, balance(dist, remaining, p))


def test_candidates_keep_speed_and_turn_rate_in_bounds(params):
    for state in ([0, 0, 0.3, 0, -0.5], [0, 0, 1.0, 0, 0.5], [0, 0, 0.65, 0, 0.0]):
        u = candidate_inputs(np.array(state, float), params)
        assert u.shape == (226 - 1, 2, 2)
        v = state[2] + np.cumsum(u[:, :, 0], axis=1)
        w = state[4] + np.cumsum(u[:, :, 1], axis=1)
        assert v.min() >= params.v_min - 1e-12 and v.max() <= params.v_max + 1e-12
        assert np.abs(w).max() <= params.omega_max + 1e-12
        assert np.abs(u[..., 0]).max() <= params.dv_max + 1e-12


def test_project_feasible(params):
    u = project_feasible(np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([0, 0, 0.95, 0, 0.45]), params)
    np.testing.assert_allclose(u, [[0.05, 0.05], [0.0, 0.0]])


def test_local_objective_equals_the_numpy_evaluator(params):
    """The CasADi graph is the same cost (near the seed, where its cell slots are exact)."""
    rng = np.random.default_rng(11)
    planner = MpcPlanner(params)
    for remaining in (300.0, 40.0, 7.0):
        prob = _random_problem(rng, params, remaining)
        cands = candidate_inputs(prob.state, params)
        costs, parts = evaluate(cands, prob, params, planner.w, with_parts=True)
        b = int(np.argmin(costs))
        par = planner._local_params(prob, parts["px"][b], parts["py"][b])
        assert float(planner.local_objective(cands[b].ravel(), par)) == pytest.approx(costs[b], abs=1e-6)


def test_refinement_is_never_worse_and_close_to_a_dense_search(params):
    """Measured optimiser quality: coarse lattice + SQP against a 9^4 brute force."""
    rng = np.random.default_rng(5)
    planner = MpcPlanner(params)
    lv = np.linspace(0.0, 1.0, 9)
    gaps = []
    for _ in range(12):
        prob = _random_problem(rng, params)
        planner._prev_u = None
        sol = planner.solve(prob)
        assert sol.cost <= sol.coarse_cost + 1e-12
        # dense lattice over the same feasible set
        s = prob.state
        dense = []
        for a in lv:
            for b in lv:
                for c in lv:
                    for d in lv:
                        u = np.array([[-0.1 + 0.2 * a, -0.1 + 0.2 * b], [-0.1 + 0.2 * c, -0.1 + 0.2 * d]])
                        dense.append(project_feasible(u, s, params))
        best = float(evaluate(np.array(dense), prob, params, planner.w).min())
        gaps.append(sol.cost - best)
    # the planner beats or matches the 6561-candidate search in most problems, never by much worse
    assert np.median(gaps) <= 1e-3
    assert max(gaps) < 0.05


def test_planner_steers_around_a_neighbour_on_its_line(params):
    p = params
    planner = MpcPlanner(p)
    state = np.array([20.0, 40.0, 0.7, 0.0, 0.0])
    # a neighbour predicted to hold station 12 m ahead on the straight line to our exit
    other = np.column_stack([np.full(21, 32.0), np.full(21, 40.0)])[None]
    prob = Problem(state, np.array([60.0, 40.0]), other, np.zeros((32, 32)), 300.0, Balance(0.0, 1.0, 1.0))
    sol = planner.solve(prob)
    traj = sol.states[1:, :2]
    sep = np.hypot(*(traj - other[0]).T)
    assert abs(sol.u[0, 1]) > 0.05                  # it turns now
    assert sep.min() > p.d_danger


def test_the_buffered_sqp_call_returns_what_the_keyword_call_returns(params):
    """SqpCall (CasADi's copy-free buffer) against the solver's documented keyword call, on problems
    with and without neighbours, and a second planner built from the same graph.  Equal to round-off, not
    bit for bit: each buffer has its own solver memory, whose history nudges the last bit (1.7e-18
    seen here).  The keyword calls go to a solver of the test's own: a lent one is never called."""
    rng = np.random.default_rng(3)
    planner = MpcPlanner(params)
    own = local_solver(params)[0]
    other = MpcPlanner(dataclasses.replace(params, seed=params.seed + 1, duration_s=120.0))
    assert other.local_objective is planner.local_objective         # the graph holds neither
    p = params
    lim = np.tile([p.dv_max, p.domega_max], p.hc_steps)
    moved = 0
    for _ in range(6):
        prob = _random_problem(rng, p)
        cands = candidate_inputs(prob.state, p)
        costs, parts = evaluate(cands, prob, p, planner.w, with_parts=True)
        b = int(np.argmin(costs))
        par = planner._local_params(prob, parts["px"][b], parts["py"][b])
        s = prob.state
        lbg = np.tile([p.v_min - s[2], -p.omega_max - s[4]], p.hc_steps)
        ubg = np.tile([p.v_max - s[2], p.omega_max - s[4]], p.hc_steps)
        ref = np.asarray(own(x0=cands[b].ravel(), p=par, lbx=-lim, ubx=lim, lbg=lbg, ubg=ubg)["x"]).ravel()
        moved += bool(np.abs(ref - cands[b].ravel()).max() > 1e-6)
        np.testing.assert_allclose(planner._sqp(cands[b], par, s), ref, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(other._sqp(cands[b], par, s), ref, rtol=0.0, atol=1e-12)
    assert moved >= 3                              # the solves did something to compare


def test_planners_of_different_graphs_do_not_share_one(params):
    base = MpcPlanner(params)
    for change in ({"config": "E"}, {"hp_steps": 15}, {"n_vehicles": 6, "k_coll_norm": "fleet"}):
        other = MpcPlanner(dataclasses.replace(params, **change))
        assert other.local_objective is not base.local_objective and other._solver is not base._solver


def _solve_all(planner, problems) -> list:
    out = []
    for prob in problems:
        sol = planner.solve(prob)
        out.append((sol.u, sol.cost, sol.refined))
    return out


def test_planners_sharing_a_solver_answer_as_planners_with_solvers_of_their_own(params, monkeypatch):
    """Each planner calls the process's solver of its graph through a memory of its own (LentSolver):
    the answers are bit for bit those of planners that built their own solvers, interleaved tick by
    tick, and also for a planner made after another was dropped (a released memory, handed out again
    as it was left, would carry that planner's history: none is released while the solver lends)."""
    rng = np.random.default_rng(11)
    runs = [[_random_problem(rng, params) for _ in range(12)] for _ in range(3)]
    monkeypatch.setattr(mpc, "SOLVER_LOANS", 1)                # a new solver for every planner
    alone = [MpcPlanner(params) for _ in runs]
    assert len({id(pl._solver) for pl in alone}) == 3
    want = [_solve_all(pl, run) for pl, run in zip(alone, runs)]
    assert sum(r for run in want for _, _, r in run) >= 12          # the SQP did the work compared
    monkeypatch.setattr(mpc, "SOLVER_LOANS", 64)
    mpc._LENDERS.clear()
    dropped = MpcPlanner(params)
    _solve_all(dropped, runs[2][::-1])
    del dropped
    gc.collect()
    shared = [MpcPlanner(params) for _ in runs]
    assert len({id(pl._solver) for pl in shared}) == 1
    got = [[], [], []]
    for t in range(len(runs[0])):
        for k, pl in enumerate(shared):
            got[k] += _solve_all(pl, [runs[k][t]])
    for w_run, g_run in zip(want, got):
        for (wu, wc, wr), (gu, gc_, gr) in zip(w_run, g_run):
            np.testing.assert_array_equal(gu, wu)
            assert (gc_, gr) == (wc, wr)


def test_a_spent_solver_gives_way_to_a_new_one(params, monkeypatch):
    monkeypatch.setattr(mpc, "SOLVER_LOANS", 2)
    mpc._LENDERS.clear()
    a, b, c = MpcPlanner(params), MpcPlanner(params), MpcPlanner(params)
    assert a._solver is b._solver and c._solver is not a._solver
    assert MpcPlanner(params)._solver is c._solver
