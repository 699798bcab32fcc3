"""RViz markers: fleet_viz.markers against hand-computed values, and fleet_viz in a mission."""
import math
import time

import numpy as np
import pytest

from fleet_core.params import MissionParams
from fleet_viz import markers as mk
from fleet_viz.markers import FleetFrame, FrameAssembler, fleet_markers


def _frame(positions, exit_of, live=None, exits=((10.0, 10.0), (60.0, 10.0), (30.0, 60.0)), caps=(1, 1, 2),
           headings=None, paths=None):
    n = len(positions)
    live = list(range(n)) if live is None else live
    headings = [0.0] * n if headings is None else headings
    states = {i: np.array([positions[i][0], positions[i][1], 0.7, headings[i], 0.0]) for i in live}
    return FleetFrame(tick=5, n_vehicles=n, live=live, states=states, exit_of=np.array(exit_of),
                      exits=np.array(exits), capacities=np.array(caps), paths=paths or {})


def _by(specs, ns):
    return {s.id: s for s in specs if s.ns == ns}


@pytest.mark.unit
def test_palette_is_the_figures_tab10():
    import matplotlib
    tab10 = matplotlib.colormaps["tab10"].colors
    assert len(mk.EXIT_PALETTE) == 10
    np.testing.assert_allclose(np.array(mk.EXIT_PALETTE), np.array(tab10), atol=1e-12)
    assert mk.exit_colour(12) == mk.EXIT_PALETTE[2] and mk.exit_colour(-1) == mk.NEUTRAL
    assert mk.NEUTRAL not in mk.EXIT_PALETTE


@pytest.mark.unit
def test_a_pair_3_m_apart_with_d_danger_4_has_red_circles_of_radius_2():
    specs = fleet_markers(_frame([(20.0, 20.0), (23.0, 20.0)], [0, 1]), d_danger=4.0, exit_ball_radius=1.0)
    danger = _by(specs, mk.NS_DANGER)
    assert sorted(danger) == [0, 1]
    for i, (x, y) in enumerate([(20.0, 20.0), (23.0, 20.0)]):
        s = danger[i]
        assert s.action == mk.ADD and s.kind == mk.CYLINDER
        assert s.position[:2] == (x, y)
        assert s.scale[:2] == (4.0, 4.0)          # diameter d_danger: radius d_danger / 2 = 2 m
        assert s.rgba[:3] == mk.DANGER
    # 4.5 m apart: the circles no longer touch, and neither is red
    specs = fleet_markers(_frame([(20.0, 20.0), (24.5, 20.0)], [0, 1]), d_danger=4.0, exit_ball_radius=1.0)
    assert all(s.rgba[:3] == mk.NEUTRAL for s in _by(specs, mk.NS_DANGER).values())


@pytest.mark.unit
def test_danger_is_per_vehicle_and_strict():
    # 0-1 are 3 m apart, 2 is 10 m away from both; exactly d_danger apart is not danger
    np.testing.assert_array_equal(mk.in_danger(np.array([[0, 0], [3, 0], [0, 10]]), 4.0), [True, True, False])
    np.testing.assert_array_equal(mk.in_danger(np.array([[0, 0], [4, 0]]), 4.0), [False, False])
    np.testing.assert_array_equal(mk.in_danger(np.array([[1, 1]]), 4.0), [False])


@pytest.mark.unit
def test_colours_follow_the_assignment_and_exits_show_occupancy():
    specs = fleet_markers(_frame([(5.0, 5.0), (40.0, 40.0)], [2, 0], headings=[0.0, math.pi / 2]),
                          d_danger=4.0, exit_ball_radius=1.0)
    veh = _by(specs, mk.NS_VEHICLES)
    assert veh[0].rgba == (*mk.EXIT_PALETTE[2], 1.0) and veh[1].rgba == (*mk.EXIT_PALETTE[0], 1.0)
    assert veh[0].kind == mk.ARROW and veh[0].position == (5.0, 5.0, mk.Z_VEHICLE)
    # yaw pi/2 (north): quaternion (0, 0, sin(pi/4), cos(pi/4))
    np.testing.assert_allclose(veh[1].orientation, [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)
    exits = _by(specs, mk.NS_EXITS)
    assert exits[0].rgba[:3] == mk.EXIT_PALETTE[0]
    assert exits[1].rgba[:3] == mk.NEUTRAL                  # nobody goes to exit 1
    assert exits[2].rgba[:3] == mk.EXIT_PALETTE[2]
    assert exits[2].position[:2] == (30.0, 60.0) and exits[2].scale[:2] == (2.0, 2.0)   # the 1 m ball
    labels = _by(specs, mk.NS_LABELS)
    assert [labels[j].text for j in range(3)] == ["exit 0 (1/1)", "exit 1 (0/1)", "exit 2 (1/2)"]
    assert labels[1].kind == mk.TEXT and labels[1].position[:2] == (60.0, 10.0)


@pytest.mark.unit
def test_a_lost_vehicle_gets_delete_and_frees_its_exit():
    # vehicle 1 is not live any more (its exit still says 1 until the allocator frees it)
    specs = fleet_markers(_frame([(5.0, 5.0), (40.0, 40.0), (70.0, 70.0)], [0, 1, 2], live=[0, 2]),
                          d_danger=4.0, exit_ball_radius=1.0)
    for ns in (mk.NS_VEHICLES, mk.NS_PATHS, mk.NS_DANGER):
        got = _by(specs, ns)
        assert got[1].action == mk.DELETE, ns
    assert _by(specs, mk.NS_VEHICLES)[0].action == mk.ADD and _by(specs, mk.NS_VEHICLES)[2].action == mk.ADD
    assert _by(specs, mk.NS_LABELS)[1].text == "exit 1 (0/1)"
    assert _by(specs, mk.NS_EXITS)[1].rgba[:3] == mk.NEUTRAL
    # one marker per (ns, id): 3 vehicles x 3 namespaces + 3 exits x 2
    assert len({(s.ns, s.id) for s in specs}) == len(specs) == 15


@pytest.mark.unit
def test_paths_are_line_strips_in_the_vehicle_colour():
    xy = np.array([[5.0, 5.0], [5.7, 5.0], [6.4, 5.1]])
    specs = fleet_markers(_frame([(5.0, 5.0), (40.0, 40.0)], [1, 0], paths={0: xy}), 4.0, 1.0)
    paths = _by(specs, mk.NS_PATHS)
    assert paths[0].kind == mk.LINE_STRIP and paths[0].rgba == (*mk.EXIT_PALETTE[1], 1.0)
    np.testing.assert_array_equal(paths[0].points[:, :2], xy)
    assert paths[1].action == mk.DELETE                    # no plan known for vehicle 1


@pytest.mark.unit
class TestAssembler:
    P = MissionParams(n_vehicles=2, config="D", realloc_period_s=10.0, duration_s=30.0, hp_steps=4)

    def feed(self):
        p = self.P
        f = FrameAssembler(p.n_vehicles, p.hp_steps, p.round_of, wait_s=1.0)
        f.set_exits(np.array([[10.0, 10.0], [60.0, 60.0]]), np.array([1, 1]))
        return f

    @staticmethod
    def plan(k, x0):
        return np.column_stack([x0 + np.arange(5.0), np.full(5, float(k))])    # ticks k .. k+4

    def test_a_tick_goes_out_once_its_odometry_plans_and_round_are_in(self):
        f = self.feed()
        f.add_assignment(0, np.array([1, 0]))
        f.add_odom(0, 0, np.array([1.0, 2.0, 0.7, 0.0, 0.0]))
        f.add_status(0, True, [0, 1], now=0.0)
        assert f.due(0.0) == []                          # uav_1's odometry is missing
        f.add_odom(1, 0, np.array([3.0, 4.0, 0.7, 0.0, 0.0]))
        (fr,) = f.due(0.0)
        assert fr.tick == 0 and fr.live == [0, 1] and fr.paths == {}     # no plan before tick 0
        np.testing.assert_array_equal(fr.exit_of, [1, 0])
        assert f.due(0.0) == []                          # each tick once
        # tick 1: shown with the plans made at tick 0, from tick 1 on (hp_steps points)
        f.add_plan(0, 0, self.plan(0, 1.0))
        f.add_plan(1, 0, self.plan(0, 3.0))
        f.add_plan(1, 1, self.plan(1, 9.0))              # uav_1 already solved tick 1: not used for tick 1
        for i in (0, 1):
            f.add_odom(i, 1, np.array([2.0 + 2 * i, 2.0, 0.7, 0.0, 0.0]))
        f.add_status(1, True, [0, 1], now=0.1)
        (fr,) = f.due(0.1)
        assert fr.tick == 1
        np.testing.assert_array_equal(fr.paths[0], self.plan(0, 1.0)[1:])
        np.testing.assert_array_equal(fr.paths[1], self.plan(0, 3.0)[1:])
        assert len(fr.paths[0]) == self.P.hp_steps

    def test_a_round_tick_waits_for_its_assignment_then_for_time(self):
        f = self.feed()
        f.add_assignment(0, np.array([1, 0]))
        f.last = 9                                       # ticks 0..9 went out
        for i in (0, 1):
            f.add_plan(i, 9, self.plan(9, 0.0))
            f.add_odom(i, 10, np.array([1.0, 1.0, 0.7, 0.0, 0.0]))
        f.add_status(10, True, [0, 1], now=5.0)
        assert f.due(5.0) == []                          # round 10's assignment not in yet
        f.add_assignment(10, np.array([0, 1]))
        (fr,) = f.due(5.1)
        np.testing.assert_array_equal(fr.exit_of, [0, 1])
        # tick 11 without uav_1's plan of tick 10: waits wait_s, then goes with its older plan
        f.add_plan(0, 10, self.plan(10, 0.0))
        for i in (0, 1):
            f.add_odom(i, 11, np.array([1.0, 1.0, 0.7, 0.0, 0.0]))
        f.add_status(11, True, [0, 1], now=6.0)
        assert f.due(6.0) == [] and f.due(6.9) == []     # complete from 6.0 on, waited 0.9 s
        (fr,) = f.due(7.0)
        np.testing.assert_array_equal(fr.paths[1], self.plan(9, 0.0)[2:])     # ticks 11 .. 13

    def test_a_lost_vehicle_is_not_waited_for_and_the_end_is_known(self):
        f = self.feed()
        f.add_assignment(0, np.array([1, 0]))
        f.last = 4
        f.add_plan(0, 4, self.plan(4, 0.0))
        f.add_odom(0, 5, np.array([1.0, 1.0, 0.7, 0.0, 0.0]))
        f.add_status(5, True, [0], now=0.0)             # uav_1 was lost at tick 4
        (fr,) = f.due(0.0)
        assert fr.live == [0] and set(fr.states) == {0}
        assert not f.over(0.0)
        f.add_plan(0, 5, self.plan(5, 0.0))
        f.add_odom(0, 6, np.array([1.0, 1.0, 0.7, 0.0, 0.0]))
        f.add_status(6, False, [0], now=1.0)            # ENDED
        assert not f.over(1.0)
        assert [fr.tick for fr in f.due(1.0)] == [6]
        assert f.over(1.0)

    def test_older_incomplete_ticks_are_dropped_for_a_complete_newer_one(self):
        f = self.feed()
        f.add_assignment(0, np.array([1, 0]))
        f.add_status(3, True, [0, 1], now=0.0)          # joined late: tick 3's odometry half missed
        f.add_odom(1, 3, np.array([1.0, 1.0, 0.7, 0.0, 0.0]))
        for i in (0, 1):
            f.add_plan(i, 3, self.plan(3, 0.0))
            f.add_odom(i, 4, np.array([1.0, 1.0, 0.7, 0.0, 0.0]))
        f.add_status(4, True, [0, 1], now=0.0)
        assert [fr.tick for fr in f.due(0.0)] == [4]
        assert 3 not in f.status and 3 not in f.odom


# -- the node in a mission -----------------------------------------------------------------
class Probe:
    """Keeps every MarkerArray published on /fleet/markers."""

    def __init__(self, ctx):
        from visualization_msgs.msg import MarkerArray

        from uav_msgs_py import qos, topics
        from uav_msgs_py.fleet_node import NoQosEventsNode
        self.node = NoQosEventsNode("marker_probe", context=ctx)
        self.arrays = []
        self.node.create_subscription(MarkerArray, topics.MARKERS, self.arrays.append, qos.RELIABLE)


@pytest.mark.ros
def test_fleet_viz_draws_the_recorded_mission(ros_domain, tmp_path):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from visualization_msgs.msg import Marker

    from fleet_launch.inprocess import run_inprocess
    from fleet_sim.records import read_trajectories
    from fleet_viz.node import FleetViz

    p = MissionParams(n_vehicles=2, duration_s=20.0, seed=3)
    seen = {}

    def extras(ctx):
        seen["ctx"] = ctx
        seen["viz"] = FleetViz(context=ctx, parameter_overrides=[Parameter(k, value=v)
                                                                 for k, v in p.to_dict().items()])
        seen["probe"] = Probe(ctx)
        return [seen["viz"], seen["probe"].node]

    def drain(sim, alloc, agents):
        # run_inprocess stops spinning once the fleet is done; the viewer and the probe go on
        # until the final tick's markers have arrived (or 5 s)
        ex = SingleThreadedExecutor(context=seen["ctx"])
        ex.add_node(seen["viz"])
        ex.add_node(seen["probe"].node)
        t0 = time.monotonic()
        while not seen["viz"].done and time.monotonic() - t0 < 5.0:
            ex.spin_once(timeout_sec=0.05)
        while len(seen["probe"].arrays) < len(seen["viz"].published_ticks) and time.monotonic() - t0 < 5.0:
            ex.spin_once(timeout_sec=0.05)

    s = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain, extra_nodes=extras, inspect=drain)
    assert s["ticks"] == 20 and not s["interrupted"]
    assert seen["viz"].done and seen["viz"].published_ticks == list(range(p.n_ticks + 1))
    cols = read_trajectories(tmp_path / "trajectories.csv")
    arrays = seen["probe"].arrays
    ticks = []
    for arr in arrays:
        stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in arr.markers}
        assert len(stamps) == 1                           # one tick per array
        sec, nsec = stamps.pop()
        ticks.append(round(sec + nsec * 1e-9))       # dt = 1 s: tick k at k s
        assert sec + nsec * 1e-9 == ticks[-1] * p.dt_s
        assert {m.header.frame_id for m in arr.markers} == {"map"}
    assert ticks == list(range(p.n_ticks + 1))              # every tick in order, once, the final one too
    for k, arr in zip(ticks, arrays):
        rows = cols["tick"] == k
        by = {(m.ns, m.id): m for m in arr.markers}
        assert len(by) == len(arr.markers) == 3 * 2 + 2 * 2
        for i in range(2):
            row = np.flatnonzero(rows & (cols["vehicle"] == i))[0]
            v = by[("vehicles", i)]
            assert v.action == Marker.ADD and v.type == Marker.ARROW
            assert (v.pose.position.x, v.pose.position.y) == (cols["x"][row], cols["y"][row])
            yaw = 2.0 * math.atan2(v.pose.orientation.z, v.pose.orientation.w)
            assert math.remainder(yaw - cols["psi"][row], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
            rgb = (v.color.r, v.color.g, v.color.b)
            assert rgb == pytest.approx(mk.exit_colour(int(cols["exit"][row])), abs=1e-6)   # float32
            d = by[("danger", i)]
            assert d.scale.x == d.scale.y == p.d_danger
            assert (d.color.r, d.color.g, d.color.b) == pytest.approx(mk.NEUTRAL, abs=1e-6)  # never in danger
            path = by[("paths", i)]
            if k == 0:
                assert path.action == Marker.DELETE        # no plan exists before tick 0's solve
                continue
            assert path.type == Marker.LINE_STRIP and len(path.points) == p.hp_steps
            # the plan made at k-1 predicts tick k where the simulator put the vehicle
            assert math.hypot(path.points[0].x - cols["x"][row], path.points[0].y - cols["y"][row]) < 1e-3
        occ = np.bincount(cols["exit"][rows].astype(int), minlength=2)
        for j in range(2):
            assert by[("labels", j)].text == f"exit {j} ({occ[j]}/1)"
    assert s["min_separation_m"] > p.d_danger
    # nobody waits for the viewer: the same mission without it flies the same
    run_inprocess(p, out_dir=str(tmp_path / "alone"), domain_id=ros_domain)
    assert (tmp_path / "alone" / "trajectories.csv").read_text() == (tmp_path / "trajectories.csv").read_text()
