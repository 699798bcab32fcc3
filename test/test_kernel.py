"""The compiled kernel (uav_agent.kernel) against the numpy reference it replaces."""
import numpy as np
import pytest

from fleet_core.params import MissionParams
from uav_agent import kernel
from uav_agent.core import AgentCore
from uav_agent.costs import Problem, Weights, evaluate, tick_terms
from uav_agent.mpc import MpcPlanner, candidate_inputs, candidates, project_feasible, select_cells
from uav_agent.weighting import Balance, balance

pytestmark = pytest.mark.unit


def _problems(p: MissionParams, count: int, seed: int):
    """Problems of every kind a mission poses: grids half explored, neighbours near enough for
    eq. 5 (and E's barrier, with a nominal path), the end inside the horizon, a loiter ball."""
    rng = np.random.default_rng(seed)
    n = 32
    for q in range(count):
        grid = np.clip(rng.uniform(-0.8, 1.4, (n, n)), 0.0, 1.0)
        state = np.array([*rng.uniform(-2, 80, 2), rng.uniform(p.v_min, p.v_max), rng.uniform(-np.pi, np.pi),
                          rng.uniform(-p.omega_max, p.omega_max)])
        others = [state[:2] + rng.uniform(-8, 8, 2) + np.arange(1, p.hp_steps + 1)[:, None] * rng.uniform(-1, 1, 2)
                  for _ in range(rng.integers(0, 4))]
        others = np.array(others).reshape(-1, p.hp_steps, 2)
        nominal = state[:2] + np.arange(1, p.hp_steps + 1)[:, None] * rng.uniform(-1, 1, 2)
        exit_xy = rng.uniform(5, 73, 2)
        remaining = float(rng.choice([rng.uniform(1, 20), rng.uniform(20, 300)]))
        dist = float(np.hypot(*(exit_xy - state[:2])))
        bal = balance(dist, remaining, p) if q % 3 else Balance(rng.uniform(0.1, 1), 0.3, 0.3)
        track = state[:2] + np.arange(1, p.hp_steps + 1)[:, None] * rng.uniform(-1, 1, 2) + rng.normal(0, 1, 2)
        yield Problem(state, exit_xy, others, grid, remaining, bal, arrive_in=remaining * 0.9 if q % 4 == 0 else None,
                      ball=0.5 if q % 5 == 0 else None, pull=2.0 if q % 5 == 0 else 1.0,
                      nominal=nominal if q % 2 else None, track=track if q % 3 != 2 else None)


@pytest.mark.parametrize("config", ["A", "B", "C", "E", "G"])
def test_kernel_scores_every_candidate_as_the_numpy_evaluator(config):
    p = MissionParams(config=config)
    w = Weights.from_params(p)
    checked = tracked = 0
    for prob in _problems(p, 40, seed=ord(config)):
        u = candidate_inputs(prob.state, p)
        ref, ref_parts = evaluate(u, prob, p, w, with_parts=True)
        got, parts = kernel.evaluate(u, prob, p, w, with_parts=True)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
        assert set(parts) == set(ref_parts)
        for key in ref_parts:
            np.testing.assert_allclose(parts[key], ref_parts[key], rtol=0, atol=1e-9, err_msg=key)
        checked += int(np.any(ref_parts["coll"] > 0)) + int(np.any(ref_parts["expl"] < 0))
        tracked += int(np.any(ref_parts["track"] > 0))
    assert checked > 20          # the collision and exploration terms were really exercised
    assert (tracked > 10) == (config == "G")


def test_kernel_lattice_projection_and_cells_are_the_numpy_ones_exactly():
    for p in (MissionParams(), MissionParams(hc_steps=3, mpc_levels_v=2, mpc_levels_omega=3),
              MissionParams(hc_steps=1, mpc_levels_v=1)):
        rng = np.random.default_rng(p.hc_steps)
        for _ in range(50):
            state = np.array([1.0, 2.0, rng.uniform(p.v_min, p.v_max), 0.0, rng.uniform(-p.omega_max, p.omega_max)])
            u = rng.normal(size=(p.hc_steps, 2))
            # the lattice alone, and with the previous answer shifted and projected as its last row
            np.testing.assert_array_equal(kernel.candidates(state, p, None), candidates(state, p, None))
            np.testing.assert_array_equal(kernel.candidates(state, p, u), candidates(state, p, u))
            np.testing.assert_array_equal(kernel.project_feasible(u, state, p), project_feasible(u, state, p))
    p = MissionParams()
    hp = p.hp_steps
    filled = 0
    for prob in _problems(p, 40, seed=5):
        seed = kernel.evaluate(candidate_inputs(prob.state, p)[:1], prob, p, Weights.from_params(p), True)[1]
        a, b = (np.tile([-1e4, -1e4, 1.0], (10 * hp, 1)) for _ in range(2))
        select_cells(prob.grid, seed["px"][0], seed["py"][0], p, a)
        kernel.select_cells(prob.grid, seed["px"][0], seed["py"][0], p, b)
        np.testing.assert_array_equal(b, a)
        filled += int((a[:, 0] > 0).sum())
    assert filled > 500


@pytest.mark.parametrize("config", ["A", "C", "E", "G"])
def test_the_kernels_tick_terms_are_the_references(config):
    """kernel.tick_terms (p-hat, the step mask, the terminal step, E's homing speed) against
    costs.tick_terms, to the bit, with the end inside and beyond the horizon."""
    p = MissionParams(config=config)
    homing = 0
    for prob in _problems(p, 40, seed=ord(config) + 2):
        a, b = tick_terms(prob, p), kernel.tick_terms(prob, p)
        np.testing.assert_array_equal(b.ref, a.ref)
        np.testing.assert_array_equal(b.mask, a.mask)
        assert (b.k_term, b.v_home) == (a.k_term, a.v_home)
        homing += a.v_home is not None
    assert homing == (40 if p.timed_homing else 0)


@pytest.mark.parametrize("config", ["C", "E", "G"])
def test_the_kernel_packs_the_local_solves_parameters_as_the_reference(config):
    """kernel.local_params against MpcPlanner's numpy reference, to the bit, at the lattice's best
    seed: neighbours picked and ordered (and E's barrier at the reciprocal position), cells,
    the ball, the pull, the nominal and tracked paths."""
    p = MissionParams(config=config, mpc_refine=False)
    ref, fast = MpcPlanner(p, kernel="numpy"), MpcPlanner(p, kernel="numba")
    neighbours = cells = 0
    hp = p.hp_steps
    for prob in _problems(p, 40, seed=ord(config) + 1):
        u = candidate_inputs(prob.state, p)
        costs, parts = evaluate(u, prob, p, ref.w, with_parts=True)
        b = int(np.argmin(costs))
        a = ref._local_params(prob, parts["px"][b], parts["py"][b])
        np.testing.assert_array_equal(fast._local_params(prob, parts["px"][b], parts["py"][b]), a)
        slot = dict(zip([n for n, _ in ref.layout], np.split(a, np.cumsum([k for _, k in ref.layout])[:-1])))
        neighbours += int((slot["others"] < 1e3).sum()) // (2 * hp)
        cells += int((slot["cells"][:10 * hp] > 0).sum())
    assert neighbours >= 20 and cells > 300, (neighbours, cells)


def test_planners_on_either_kernel_give_the_same_commands():
    """Closed loop: two planners, one per kernel, fly the same vehicle for 40 ticks."""
    p = MissionParams(config="E")
    cores = {k: AgentCore(p, 0, kernel=k) for k in ("numpy", "numba")}
    start = np.array([[20.0, 20.0], [30.0, 22.0]])
    exits = np.array([[60.0, 60.0], [10.0, 70.0]])
    for core in cores.values():
        core.set_fleet_start(start, exits)
    state = np.array([20.0, 20.0, p.v_opt, 0.2, 0.0])
    flown = 0.0
    peer = np.array([30.0, 22.0]) + np.arange(1, p.hp_steps + 1)[:, None] * np.array([-0.6, 0.1])
    for tick in range(40):
        sols = {}
        for name, core in cores.items():
            core.observe(state)
            sols[name] = core.plan(tick, state, peer[None] - tick * np.array([-0.6, 0.1]), exits[0])
        np.testing.assert_allclose(sols["numba"].u, sols["numpy"].u, rtol=0, atol=1e-6)
        assert sols["numba"].cost == pytest.approx(sols["numpy"].cost, abs=1e-9)
        flown += float(np.hypot(*(sols["numpy"].states[1, :2] - state[:2])))
        state = sols["numpy"].states[1]
    assert flown > 20 * p.dt_s * p.v_min          # it flew, and no tick failed to plan


def test_the_kernel_is_chosen_by_fleet_kernel(monkeypatch):
    from fleet_cli.ros_env import KERNEL_ENV
    p = MissionParams(mpc_refine=False)
    monkeypatch.delenv(KERNEL_ENV, raising=False)
    assert MpcPlanner(p).kernel == "numba"
    monkeypatch.setenv(KERNEL_ENV, "NumPy ")
    assert MpcPlanner(p).kernel == "numpy"
    monkeypatch.setenv(KERNEL_ENV, "fortran")
    with pytest.raises(ValueError, match="FLEET_KERNEL='fortran': expected numba or numpy"):
        MpcPlanner(p)


@pytest.mark.parametrize("config", ["C", "E", "G"])
def test_assembled_hessian_equals_casadis_automatic_one(config):
    """uav_agent.hessian against ca.hessian of the same objective, at the lattice's best seed and
    near it, on problems where cells, neighbours (and E's barrier) and the ball are all active."""
    import casadi as ca
    p = MissionParams(config=config)
    planner = MpcPlanner(p, kernel="numpy")
    z = ca.SX.sym("z", 2 * p.hc_steps)
    par = ca.SX.sym("p", planner.local_objective.size1_in(1))
    automatic = ca.Function("h", [z, par], [ca.hessian(planner.local_objective(z, par), z)[0]])
    # counted as scalar operations, the MX graph's calls and vectors expanded
    assert planner.objective_hessian.expand().n_instructions() < 0.45 * automatic.n_instructions()
    rng = np.random.default_rng(11)
    worst, near = 0.0, 0
    for prob in _problems(p, 40, seed=7):
        u = candidate_inputs(prob.state, p)
        costs, parts = evaluate(u, prob, p, planner.w, with_parts=True)
        b = int(np.argmin(costs))
        values = planner._local_params(prob, parts["px"][b], parts["py"][b])
        near += int(np.any(parts["coll"] > 0))
        for point in (u[b].ravel(), u[b].ravel() + rng.normal(0.0, 0.02, u[b].size)):
            a = np.array(automatic(point, values))
            h = np.array(planner.objective_hessian(point, values))
            worst = max(worst, float(np.abs(a - h).max() / max(1.0, np.abs(a).max())))
    assert near >= 5 and worst < 1e-12, (near, worst)


@pytest.mark.parametrize("config", ["C", "E"])
def test_a_fleet_of_four_solves_with_three_neighbour_slots_as_with_six(config):
    """mpc.neighbour_slots: a fleet of 4 gives the local solve 3 neighbour slots, one of 7 the full
    6; on problems with up to 3 neighbours both planners give the same bits (a padded slot adds
    exact zeros to J and its derivatives), the local solve included."""
    small, full = MissionParams(config=config, n_vehicles=4), MissionParams(config=config, n_vehicles=7)
    a, b = MpcPlanner(small, kernel="numba", codegen="off"), MpcPlanner(full, kernel="numba", codegen="off")
    assert (a.neighbours, b.neighbours) == (3, 6)
    refined = 0
    for prob in _problems(small, 30, seed=11):
        sa, sb = a.solve(prob), b.solve(prob)
        assert np.array_equal(sa.u, sb.u) and np.array_equal(sa.states, sb.states) and sa.cost == sb.cost
        refined += sa.refined
    assert refined >= 5
