"""Configuration E's collision model: a barrier under reciprocity (costs.effective_path)."""
import numpy as np
import pytest

from fleet_core.dynamics import step
from fleet_core.params import MissionParams
from uav_agent.core import (
    AgentCore,
    predict_from_path,
    predict_from_state,
    predict_peers,
)
from uav_agent.costs import (
    Problem,
    Weights,
    barrier_penalty,
    collision_penalty,
    effective_path,
    evaluate,
    neighbours_in_reach,
)
from uav_agent.mpc import MpcPlanner, candidate_inputs
from uav_agent.weighting import Balance

pytestmark = pytest.mark.unit

E = MissionParams(config="E")


def test_the_barrier_is_quadratic_below_its_distance_and_only_in_e():
    d = np.array([2.0, 4.0, 4.5, 5.0, 7.0])
    # 10 (5 - d)^2 with e_barrier_m = 5 m, e_barrier_weight = 10 per m^2
    np.testing.assert_allclose(barrier_penalty(d, E), [90.0, 10.0, 2.5, 0.0, 0.0])
    for config in "ABCDL":
        np.testing.assert_array_equal(barrier_penalty(d, MissionParams(config=config)), 0.0)
    # eq. 5 alone cannot tell 2.7 m from 4 m: within 0.3 % of each other
    assert collision_penalty(2.7, E) / collision_penalty(4.0, E) == pytest.approx(1.0, abs=3e-3)


def test_reciprocity_scales_the_deviation_from_the_published_plan():
    nominal = np.column_stack([np.arange(1.0, 22.0), np.zeros(21)])     # straight along y = 0
    px = nominal[:, 0][None, :]
    py = np.ones((1, 21))                                              # 1 m to the left of it
    ex, ey = effective_path(px, py, nominal[:, 0], nominal[:, 1], E)
    np.testing.assert_allclose(ex, px)
    np.testing.assert_allclose(ey, 1.5)                                # (1 + 0.5) x 1 m
    for config in "ABCDL":
        same = effective_path(px, py, nominal[:, 0], nominal[:, 1], MissionParams(config=config))
        assert same[0] is px and same[1] is py
    # no published plan yet: nothing to deviate from
    assert effective_path(px, py, None, None, E)[1] is py


def test_e_reaches_as_far_as_its_barrier_can_see_and_no_farther():
    state = np.array([10.0, 10.0, 0.7, 0.0, 0.0])
    steps = np.arange(1, 22)
    # eq. 5 sees t + 8 m (v_max t dt + d_safe); E's barrier also (1 + 2 r) v_max t dt + e_barrier_m = 2 t + 5 m
    reach_e = np.maximum(steps + 8.0, 2 * steps + 5.0)
    edge = np.stack([10.0 + np.maximum(steps + 8.5, 2 * steps + 5.0), np.full(21, 10.0)], axis=1)
    far = np.stack([10.0 + reach_e + 0.01, np.full(21, 10.0)], axis=1)
    others = np.stack([edge, far])
    assert neighbours_in_reach(state, others, E).shape[0] == 1
    assert neighbours_in_reach(state, others, MissionParams(config="D")).shape[0] == 0
    u = candidate_inputs(state, E)
    nominal = predict_from_state(state, E)
    grid = np.zeros((32, 32))
    w = Weights.from_params(E)
    full = Problem(state, np.array([60.0, 60.0]), others, grid, 200.0, Balance(1, 0.2, 0.2), nominal=nominal)
    cut = Problem(state, np.array([60.0, 60.0]), others[:1], grid, 200.0, Balance(1, 0.2, 0.2), nominal=nominal)
    assert np.array_equal(evaluate(u, full, E, w), evaluate(u, cut, E, w))


def test_the_local_objective_has_es_collision_model():
    """The CasADi graph scores a close encounter as the numpy evaluator does."""
    planner = MpcPlanner(E)
    state = np.array([35.0, 40.0, 0.7, 0.0, 0.0])
    nominal = predict_from_state(state, E)
    peer = predict_from_state(np.array([43.3, 40.5, 0.7, np.pi, 0.0]), E)
    prob = Problem(state, np.array([70.0, 10.0]), peer[None], np.zeros((32, 32)), 300.0,
                   Balance(1.0, 0.2, 0.2), nominal=nominal)
    cands = candidate_inputs(state, E)
    costs, parts = evaluate(cands, prob, E, planner.w, with_parts=True)
    assert parts["coll"].max() > 1.0                 # the barrier is in play
    for b in (int(np.argmin(costs)), int(np.argmax(parts["coll"]))):
        par = planner._local_params(prob, parts["px"][b], parts["py"][b])
        assert float(planner.local_objective(cands[b].ravel(), par)) == pytest.approx(
            float(parts["coll"][b] + parts["mv"][b] + parts["momega"][b] + parts["mt"][b] + parts["mf"][b]
                  + parts["expl"][b]), abs=1e-6)


def _head_on(config: str, gap: float, lateral: float, ticks: int = 12) -> float:
    """Two AgentCores flying at each other, each planning against the other's last path as the
    nodes do (uav_agent.node); the closest distance they reach (m)."""
    p = MissionParams(config=config, n_vehicles=2)
    st = np.array([[35.0, 40.0, 0.7, 0.0, 0.0], [35.0 + gap, 40.0 + lateral, 0.7, np.pi, 0.0]])
    exits = np.array([[70.0, 10.0], [8.0, 70.0]])
    cores = [AgentCore(p, i) for i in range(2)]
    for c in cores:
        c.set_fleet_start(st[:, :2], exits)
    paths: dict[int, np.ndarray] = {}
    closest = np.inf
    for k in range(ticks):
        sols = []
        for i, core in enumerate(cores):
            j = 1 - i
            other = predict_from_path(k - 1, paths[j], k, p.hp_steps) if j in paths else predict_from_state(st[j], p)
            core.observe(st[i])
            sols.append(core.plan(k, st[i], other[None], exits[i]))
        paths = {i: s.states[:, :2] for i, s in enumerate(sols)}
        st = np.array([step(st[i], sols[i].u[0], p) for i in range(2)])
        closest = min(closest, float(np.hypot(*(st[0, :2] - st[1, :2]))))
    return closest


@pytest.mark.parametrize("gap, lateral", [(8.3, 0.0), (8.3, 0.5), (9.0, 0.0), (8.5, -1.0)])
def test_two_vehicles_meeting_head_on_stay_out_of_danger_in_e(gap, lateral):
    # the pair must brake and turn together: measured 4.15-4.68 m; C and D come within 0.6-2.5 m
    assert _head_on("E", gap, lateral) > E.d_danger


def test_the_paper_model_does_not_resolve_a_close_head_on_start():
    """Why E exists: against a neighbour predicted to hold its course, each vehicle's best lone
    manoeuvre is to speed up and turn, and two vehicles doing so meet (measured 2.05 m)."""
    assert _head_on("D", 8.3, 0.0) < MissionParams().d_danger


def test_outside_the_barrier_e_scores_collisions_as_the_paper_does():
    """Reciprocity only shapes the barrier: eq. 5 itself is taken against the published plans.
    (Applied to eq. 5 too, it rewarded changing plans: on seed 50 two vehicles 5-6 m apart
    alternated between two manoeuvres every tick and never went home, ending 14 and 19 m off.)"""
    state = np.array([35.0, 40.0, 0.7, 0.0, 0.0])
    peer = predict_from_state(np.array([40.0, 47.0, 0.7, 0.0, 0.0]), E)       # alongside, 8.6 m off
    nominal = predict_from_state(state, E)
    u = candidate_inputs(state, E)
    grid = np.zeros((32, 32))
    prob = Problem(state, np.array([70.0, 10.0]), peer[None], grid, 300.0, Balance(1.0, 0.2, 0.2), nominal=nominal)
    _, e_parts = evaluate(u, prob, E, Weights.from_params(E), with_parts=True)
    d = MissionParams(config="D")
    _, d_parts = evaluate(u, prob, d, Weights.from_params(d), with_parts=True)
    ex, ey = effective_path(e_parts["px"], e_parts["py"], nominal[:, 0], nominal[:, 1], E)
    clear = np.hypot(ex - peer[:, 0], ey - peer[:, 1]).min(axis=1) > E.e_barrier_m
    assert clear.sum() > 100 and (~clear).sum() > 0          # both kinds among the candidates
    np.testing.assert_allclose(e_parts["coll"][clear], d_parts["coll"][clear], rtol=0, atol=1e-12)
    assert np.all(e_parts["coll"][~clear] > d_parts["coll"][~clear])


@pytest.mark.unit
def test_a_peer_path_is_read_at_its_ticks_then_continued_straight():
    xy = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.0], [3.0, 1.0]])   # ticks 10 .. 13
    # tick 11 onwards from tick 10: the path's points 1 .. 3, then 1 m a step along +x
    np.testing.assert_array_equal(predict_from_path(10, xy, 10, 5),
                                  [[1.0, 0.5], [2.0, 1.0], [3.0, 1.0], [4.0, 1.0], [5.0, 1.0]])
    # a path that ends before the horizon starts: extrapolated all along
    np.testing.assert_array_equal(predict_from_path(10, xy, 14, 2), [[5.0, 1.0], [6.0, 1.0]])
    # ticks before the path's stamp hold its first point
    np.testing.assert_array_equal(predict_from_path(10, xy, 7, 4), [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.5]])
    # a path of one point: it stands still
    np.testing.assert_array_equal(predict_from_path(3, xy[:1], 3, 2), [[0.0, 0.0], [0.0, 0.0]])


@pytest.mark.unit
def test_the_peers_paths_read_together_give_the_bits_of_each_read_alone():
    rng = np.random.default_rng(5)
    hp = 21
    same = [(56, rng.uniform(0.0, 300.0, (22, 2))) for _ in range(63)]
    # the usual tick (every path of tick - 1), at ticks on, inside and past the paths' ends
    for tick in (57, 60, 76, 80, 56, 55):
        together = predict_peers(same, tick, hp)
        assert together.shape == (63, hp, 2)
        np.testing.assert_array_equal(together, [predict_from_path(s, xy, tick, hp) for s, xy in same])
    # stamps or lengths that differ, paths of one point, no peer at all
    mixed = same[:3] + [(50, rng.uniform(0.0, 300.0, (22, 2))), (56, rng.uniform(0.0, 300.0, (9, 2)))]
    np.testing.assert_array_equal(predict_peers(mixed, 57, hp), [predict_from_path(s, xy, 57, hp) for s, xy in mixed])
    points = [(56, rng.uniform(0.0, 300.0, (1, 2))) for _ in range(3)]
    np.testing.assert_array_equal(predict_peers(points, 57, 4), [predict_from_path(s, xy, 57, 4) for s, xy in points])
    assert predict_peers([], 57, hp).shape == (0, hp, 2)


@pytest.mark.unit
def test_peers_deltas_merged_at_once_give_the_map_of_merging_them_one_by_one():
    p = MissionParams()
    rng = np.random.default_rng(6)
    source = AgentCore(p, 0)
    deltas = []
    for _ in range(12):                 # overlapping footprints, some cells in several deltas
        idx, levels = source.observe(np.array([*rng.uniform(20.0, 30.0, 2), 0.7, 0.0, 0.0]))
        deltas.append((idx.copy(), levels.copy()))
    one_by_one, at_once = AgentCore(p, 1), AgentCore(p, 2)
    for core in (one_by_one, at_once):
        core.observe(np.array([25.0, 25.0, 0.7, 0.0, 0.0]))       # a map of its own first
    for d in deltas:
        one_by_one.merge(*d)
    at_once.merge_all(deltas)
    np.testing.assert_array_equal(at_once.grid.G, one_by_one.grid.G)
    assert (at_once.grid.G > 0).sum() > 30
    at_once.merge_all([])
    np.testing.assert_array_equal(at_once.grid.G, one_by_one.grid.G)


@pytest.mark.unit
def test_a_peer_without_a_path_is_predicted_on_its_arc_and_shared_read_only():
    p = MissionParams()
    # straight at 1 m/s along +x from (10, 20): x = 10 + t for t = 1 .. Hp
    straight = predict_from_state(np.array([10.0, 20.0, 1.0, 0.0, 0.0]), p)
    np.testing.assert_allclose(straight, np.column_stack([10.0 + np.arange(1, p.hp_steps + 1),
                                                          np.full(p.hp_steps, 20.0)]), atol=1e-9)
    # turning left at 0.1 rad/s and 0.7 m/s: on the 7 m circle about (10, 27), 0.1 rad a step
    state = np.array([10.0, 20.0, 0.7, 0.0, 0.1])
    arc = predict_from_state(state, p)
    np.testing.assert_allclose(np.hypot(arc[:, 0] - 10.0, arc[:, 1] - 27.0), 7.0, atol=1e-9)
    angle = np.arctan2(arc[:, 1] - 27.0, arc[:, 0] - 10.0) + np.pi / 2
    np.testing.assert_allclose(angle, 0.1 * np.arange(1, p.hp_steps + 1), atol=1e-9)
    # every agent of a process gets the same numbers, which none of them may change
    again = predict_from_state(state.copy(), p)
    np.testing.assert_array_equal(again, arc)
    with pytest.raises(ValueError):
        again[0, 0] = 0.0
    state[0] = 50.0                    # the caller's array is not the key of what it got
    np.testing.assert_array_equal(predict_from_state(np.array([10.0, 20.0, 0.7, 0.0, 0.1]), p), arc)
    assert predict_from_state(state, p)[0, 0] == pytest.approx(arc[0, 0] + 40.0)
