"""Coverage plans of configuration G and the protocol's ceiling (fleet_core.coverage)."""
import math

import numpy as np
import pytest

from fleet_core.coverage import PlanSettings, PlanTracker, _grid_coverage, _sample, ceiling, fleet_plans, \
    lane_offsets, split_snake
from fleet_core.grid import ExplorationGrid
from fleet_core.params import MissionParams


@pytest.mark.unit
def test_grid_coverage_is_the_exploration_grid_of_the_same_points():
    p = MissionParams()
    rng = np.random.default_rng(4)
    pts = rng.uniform(-3, 81, (300, 2))
    grid = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
    grid.observe(pts)
    assert _grid_coverage(pts, p.field_size_m, p.d_grid, p.r_max) == pytest.approx(grid.coverage_pct(), abs=1e-9)


@pytest.mark.unit
def test_the_ceiling_of_the_paper_protocol():
    """1200 m of straight lanes (4 vehicles x 300 s x 1 m/s) on the 78 m field, graded coverage on
    the 32 x 32 grid: about 79 %, at lanes about r_max apart; more length can only raise it, and
    a field's worth of lanes about 5 m apart gives 80.0 % (the issue's estimate was 82 %)."""
    p = MissionParams()
    cov, spacing = ceiling(p.field_size_m, p.d_grid, p.r_max, 4 * p.duration_s * p.v_max)
    assert 77.0 < cov < 81.0 and 4.0 <= spacing <= 6.0
    assert ceiling(p.field_size_m, p.d_grid, p.r_max, 600.0)[0] < cov < \
        ceiling(p.field_size_m, p.d_grid, p.r_max, 2400.0)[0]
    full, _ = ceiling(p.field_size_m, p.d_grid, p.r_max, 1e6, spacings=np.array([5.0]))
    assert 79.0 < full < 83.0
    assert lane_offsets(78.0, 6.5).tolist() == pytest.approx((np.arange(12) + 0.5) * 6.5)


@pytest.mark.unit
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_plans_start_at_the_vehicle_end_at_its_exit_and_fit_the_time(seed):
    from fleet_sim.scenario import make_scenario
    p = MissionParams(config="G", seed=seed)
    sc = make_scenario(p)
    st = PlanSettings.from_params(p)
    starts, exits = sc.states[:, :2], sc.exits[[3, 0, 2, 1]]
    paths, info = fleet_plans(starts, exits, p.duration_s, st, headings=sc.states[:, 3])
    assert info["lanes_along"] in ("x", "y") and p.g_spacing_min_m <= info["spacing_m"] <= p.g_spacing_max_m
    budget = st.plan_speed * (p.duration_s - st.reserve_s)
    lengths = []
    for v, path in enumerate(paths):
        np.testing.assert_allclose(path[0], starts[v])
        np.testing.assert_allclose(path[-1], exits[v])
        assert (path >= -1e-9).all() and (path <= p.field_size_m + 1e-9).all()
        lengths.append(float(np.hypot(*np.diff(path, axis=0).T).sum()))
    # each plan uses its time: within its budget up to the turns onto and off the lanes, and most of it
    assert max(lengths) <= budget + st.turn_radius * math.pi and min(lengths) > 0.8 * budget, lengths
    # no two plans fly the same lane: their lane points are d_danger apart from any other plan's
    lane_pts = [_sample(path[1:-1], 1.0) for path in paths]
    for a in range(len(paths)):
        for b in range(a + 1, len(paths)):
            d = np.hypot(lane_pts[a][:, None, 0] - lane_pts[b][None, :, 0],
                         lane_pts[a][:, None, 1] - lane_pts[b][None, :, 1])
            assert (d.min(axis=1) < 1.0).mean() < 0.05, (a, b)
    # together they reach most of the ceiling
    assert info["estimated_expl_pct"] > 0.75 * ceiling(p.field_size_m, p.d_grid, p.r_max, 4 * budget)[0]


@pytest.mark.unit
@pytest.mark.parametrize("budget, expected", [(80.0, 100.0), (50.0, 80.0)])
def test_the_snake_is_cut_where_each_vehicle_can_afford_its_piece(budget, expected):
    """One 100 m lane along x, no turn costs, 1 m cuts.  Vehicle 0 starts at x = 30 and ends at
    x = 0, vehicle 1 starts at x = 70 and ends at x = 100.  Flying back from c to 0 costs
    |30 - c| + c, so vehicle 0 affords [0, c] up to c = (budget + 30) / 2; vehicle 1 symmetrically
    [100 - (budget + 30) / 2, 100].  With 80 m each the cuts meet (45 <= cut <= 55) and the whole
    lane is flown; with 50 m each they reach 40 and 60 and leave the 20 m between unflown."""
    lane = np.array([[0.0, 0.0], [100.0, 0.0]])
    starts = np.array([[30.0, 0.0], [70.0, 0.0]])
    exits = np.array([[0.0, 0.0], [100.0, 0.0]])
    paths = split_snake(lane, starts, exits, budget, 0.0, step=1.0)
    flown = 0.0
    for v, path in enumerate(paths):
        np.testing.assert_allclose(path[0], starts[v])
        np.testing.assert_allclose(path[-1], exits[v])
        assert float(np.hypot(*np.diff(path, axis=0).T).sum()) <= budget + 1e-9
        piece = path[1:-1, 0]
        flown += piece.max() - piece.min()
    assert flown == pytest.approx(expected)
    reach = (budget + 30.0) / 2.0
    assert paths[0][1:-1, 0].max() <= min(reach, 55.0) + 1e-9 and paths[1][1:-1, 0].min() >= max(100.0 - reach, 45.0) - 1e-9
    assert paths[0][1:-1, 0].max() <= paths[1][1:-1, 0].min() + 1e-9        # the pieces do not overlap


@pytest.mark.unit
def test_a_replan_keeps_the_lanes_and_flies_only_the_open_ones():
    p = MissionParams(config="G", seed=2)
    st = PlanSettings.from_params(p)
    starts = np.array([[10.0, 10.0], [60.0, 10.0], [10.0, 60.0]])
    exits = np.array([[5.0, 40.0], [70.0, 40.0], [40.0, 70.0]])
    first, info = fleet_plans(starts, exits, 200.0, st)
    lanes = lane_offsets(p.field_size_m, info["spacing_m"])
    closed = lanes[: len(lanes) // 2]
    again, info2 = fleet_plans(starts, exits, 200.0, st, open_lanes=lambda vertical, ls: ls[len(ls) // 2:],
                               keep=info)
    assert (info2["spacing_m"], info2["lanes_along"]) == (info["spacing_m"], info["lanes_along"])
    axis = 0 if info["lanes_along"] == "y" else 1
    lowest_open = lanes[len(lanes) // 2]
    flown = 0
    for path in again:
        inner = path[1:-1, axis]                 # the lanes and the turns between them, not the legs
        assert (inner >= lowest_open - 1e-9).all()
        flown += inner.size
    assert flown > 0 and len(first) == len(again) == 3
    assert closed.size > 0


@pytest.mark.unit
def test_the_tracker_moves_forward_only_and_gives_points_ahead():
    tr = PlanTracker(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))
    assert tr.length == pytest.approx(20.0)
    assert tr.corners_ahead() == pytest.approx(math.pi / 2)          # the right angle at (10, 0)
    tr.advance(np.array([2.0, 0.5]), 21.0)
    ref = tr.point(tr.s + np.arange(1, 4) * 1.0)
    np.testing.assert_allclose(ref, [[3.0, 0.0], [4.0, 0.0], [5.0, 0.0]])
    tr.advance(np.array([10.2, 4.0]), 21.0)
    assert tr.s == pytest.approx(14.0) and tr.corners_ahead() == 0.0
    # a sampled half circle turns pi / 8 a vertex: no sharp corner
    th = np.linspace(0.0, math.pi, 9)
    assert PlanTracker(np.column_stack([np.cos(th), np.sin(th)]) * 3.0).corners_ahead() == 0.0
    tr.advance(np.array([0.0, 0.0]), 21.0)              # pushed back: progress holds
    assert tr.s == pytest.approx(14.0)
    np.testing.assert_allclose(tr.point(np.array([25.0])), [[10.0, 10.0]])


@pytest.mark.unit
def test_a_plan_keeps_its_reserve_for_the_final_approach_and_times_it_to_the_end():
    """A 100 m plan at 1 m/s with g_reserve_s = 2.5: far out it is on time only with the reserve
    left (100 s of plan needs 102.5 s), on its final approach (42 m and less with Table 2) only
    with the time to T_end; there the tracked reference is slowed to end at the exit at T_end."""
    from uav_agent.core import AgentCore
    p = MissionParams(config="G", g_reserve_s=2.5)
    core = AgentCore(p, 0)
    core.tracker = PlanTracker(np.array([[10.0, 10.0], [110.0, 10.0]]))
    assert not core.final_leg()
    assert not core.plan_on_time(102.0) and core.plan_on_time(102.5)
    core.tracker.s = 70.0                                  # 30 m left: the final approach
    assert core.final_leg() and core.plan_on_time(30.0) and not core.plan_on_time(29.5)
    others = np.zeros((0, p.hp_steps, 2))
    core.kd = 1.0
    remaining = 40.0                                       # 30 m in 40 s: 0.75 m/s
    tick = int(round((p.duration_s - remaining) / p.dt_s))
    state = np.array([80.0, 10.0, 0.75, 0.0, 0.0])
    core.plan(tick, state, others, np.array([110.0, 10.0]))
    # progress snapped to the vehicle's position, 30 m left; the reference ran 0.75 m a step
    assert core.tracker.s == pytest.approx(70.0)
    sol = core.plan(tick, state, others, np.array([110.0, 10.0]))
    assert 0.6 < sol.states[1:6, 2].mean() < 0.9


@pytest.mark.ros
def test_g_absorbs_the_region_of_a_vehicle_lost_at_100_s(ros_domain, tmp_path, run_inprocess):
    """Configuration G, a vehicle killed at t = 100 s: the survivors replan at once over the lanes
    still open, their new plans reach into the lost vehicle's unflown lanes, which end the
    mission half covered (nothing else would have flown them), and they end at their exits."""
    seen = {}

    def kill(fleet):
        if fleet.tick == 100 and not fleet.dead:
            tracker = fleet.agents[2].core.tracker
            seen["victim"] = (tracker.path.copy(), tracker.s)
            fleet.kill_agent(2)

    def grab(sim, alloc, agents):
        seen["plans"] = {a.i: (list(a.core.plan_info), a.core.tracker.path.copy()) for a in agents}

    p = MissionParams(config="G", seed=3, partition_timeout_s=1.0, peer_timeout_s=0.5, sim_timeout_s=3.0)
    s = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain, during=kill, inspect=grab)
    assert s["lost_vehicles"] == [{"vehicle": 2, "tick": 100}] and not s["danger"]
    assert max(s["d_exit_m"][i] for i in (0, 1, 3)) < 1.5
    for i in (0, 1, 3):
        assert [(x["tick"], x["vehicles"]) for x in seen["plans"][i][0]] == [(0, [0, 1, 2, 3]), (101, [0, 1, 3])]
    path, progress = seen["victim"]
    tracker = PlanTracker(path)
    left = tracker.point(np.arange(progress, tracker.length - 25.0, 1.0))    # its lanes, not its leg home
    near = np.zeros(len(left), bool)
    for i in (0, 1, 3):
        pts = _sample(seen["plans"][i][1], 0.5)
        near |= np.hypot(left[:, None, 0] - pts[None, :, 0], left[:, None, 1] - pts[None, :, 1]).min(axis=1) < 2.5
    assert len(left) > 50 and near.mean() > 0.3
    grid = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
    rows = [line.split(",") for line in (tmp_path / "trajectories.csv").read_text().splitlines()[1:]]
    grid.observe(np.array([[float(r[3]), float(r[4])] for r in rows]))
    assert grid.coverage_pct() == pytest.approx(s["expl_pct"], abs=1e-6)
    cells = (np.minimum(left // p.d_grid, grid.n - 1)).astype(int)
    assert grid.G[cells[:, 1], cells[:, 0]].mean() > 0.35
