"""Missions flown by the real nodes in one process (fresh ROS context and domain per test)."""
import json

import numpy as np
import pytest

from fleet_core.grid import ExplorationGrid
from fleet_core.params import MissionParams
from fleet_sim.records import read_trajectories

pytestmark = pytest.mark.ros


def test_fig4_crossing_flies_safely_to_the_exits(ros_domain, tmp_path, run_inprocess):
    p = MissionParams(scenario="crossing", config="A", duration_s=100.0, seed=3)
    s = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain)
    assert s["ticks"] == 100 and not s["interrupted"]
    assert s["min_separation_m"] > p.d_danger and not s["danger"]
    # every path crosses the centre region: the vehicles did meet there
    cols = read_trajectories(tmp_path / "trajectories.csv")
    assert np.hypot(cols["x"] - 39.0, cols["y"] - 39.0).min() < 8.0
    assert s["final_assignment"] == [0, 1, 2, 3]
    assert max(s["d_exit_m"]) < 1.5


def test_exploration_beats_configuration_a_and_the_maps_agree(ros_domain, tmp_path, run_inprocess):
    seen = {}

    def grab(sim, alloc, agents):
        seen["truth"] = sim.world.grid.G.copy()
        seen["agents"] = [a.core.grid.G.copy() for a in agents]
        seen["next_tick"] = [a.next_tick for a in agents]

    p = MissionParams(config="C", duration_s=90.0, seed=4)
    c = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain, inspect=grab)
    a = run_inprocess(p.replace(config="A"), domain_id=ros_domain)
    assert c["expl_pct"] > a["expl_pct"] + 5.0
    assert not c["danger"] and not a["danger"]
    # the simulator's map is exactly what the recorded positions give
    cols = read_trajectories(tmp_path / "trajectories.csv")
    replay = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
    for t in range(p.n_ticks + 1):
        sel = cols["tick"] == t
        replay.observe(np.column_stack([cols["x"][sel], cols["y"][sel]]))
    np.testing.assert_allclose(seen["truth"], replay.G, atol=1e-12)
    # each agent's copy: its own updates to its last solved tick, its peers' one tick less
    for i, G in enumerate(seen["agents"]):
        last = seen["next_tick"][i] - 1
        expect = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
        keep = ((cols["vehicle"] == i) & (cols["tick"] <= last)) | ((cols["vehicle"] != i) & (cols["tick"] <= last - 1))
        expect.observe(np.column_stack([cols["x"][keep], cols["y"][keep]]))
        np.testing.assert_allclose(G, expect.G, atol=1e-3)


def test_same_seed_same_trajectories(ros_domain, tmp_path, run_inprocess):
    p = MissionParams(config="C", duration_s=25.0, seed=9, n_vehicles=3)
    run_inprocess(p, out_dir=str(tmp_path / "a"), domain_id=ros_domain)
    run_inprocess(p, out_dir=str(tmp_path / "b"), domain_id=ros_domain)
    a = (tmp_path / "a" / "trajectories.csv").read_text()
    assert a == (tmp_path / "b" / "trajectories.csv").read_text()
    assert len(a.splitlines()) == 1 + 3 * 26


def test_either_executor_flies_the_same_mission(ros_domain, tmp_path, run_inprocess, monkeypatch):
    """The SingleThreadedExecutor (``FLEET_EXECUTOR=single``, under which the simulator drains
    every command queued at each command, FleetSim._on_cmd) and the EventsExecutor (one command a
    callback) give the same trajectories: lockstep, not arrival, decides."""
    from fleet_cli.ros_env import EXECUTOR_ENV
    p = MissionParams(config="D", duration_s=25.0, seed=6, n_vehicles=4)
    runs = {}
    for choice in ("events", "single"):
        monkeypatch.setenv(EXECUTOR_ENV, choice)
        runs[choice] = run_inprocess(p, out_dir=str(tmp_path / choice), domain_id=ros_domain)
        assert runs[choice]["ticks"] == 25 and not runs[choice]["interrupted"]
    assert (tmp_path / "events" / "trajectories.csv").read_text() == (tmp_path / "single" / "trajectories.csv").read_text()


def test_capacities_hold_in_every_broadcast_of_a_reallocating_mission(ros_domain, tmp_path, assignment_log, run_inprocess):
    p = MissionParams(config="D", n_vehicles=6, n_exits=3, exit_capacity=2, duration_s=120.0, seed=5,
                      realloc_period_s=10.0)
    log = assignment_log(6, 3)
    s = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain, extra_nodes=log.nodes)
    seen = {"published": log.rounds}
    rounds = [r for r, _ in seen["published"]]
    assert rounds == list(range(0, 120, 10))              # one broadcast per round, in order
    for _, exit_of in seen["published"]:
        assert max(np.bincount(exit_of, minlength=3)) <= 2
        assert min(exit_of) >= 0
    assert not s["capacity_exceeded"] and max(s["exit_occupancy_max"]) <= 2
    assert not s["danger"]
    cols = read_trajectories(tmp_path / "trajectories.csv")
    for t in np.unique(cols["tick"]):
        assert max(np.bincount(cols["exit"][cols["tick"] == t].astype(int), minlength=3)) <= 2
    # the recorded exit column follows the rounds: it changes only at round ticks
    for v in range(6):
        ex = cols["exit"][cols["vehicle"] == v]
        ticks = cols["tick"][cols["vehicle"] == v]
        assert all(int(ticks[k]) % 10 == 0 for k in np.flatnonzero(np.diff(ex) != 0) + 1)
    # exit_allocator.json: the rounds as broadcast, and "changed" wherever the assignment moved
    written = json.loads((tmp_path / "exit_allocator.json").read_text())
    assert [(r["round"], r["assignment"]) for r in written["rounds"]] == [(r, list(e)) for r, e in seen["published"]]
    assert [r["changed"] for r in written["rounds"]] == [True] + [
        list(a) != list(b) for (_, a), (_, b) in zip(seen["published"], seen["published"][1:])]
    assert all(r["vehicles"] == list(range(6)) and r["solve_ms"] >= 0.0 for r in written["rounds"])
    # every node's process, from tick 0 to the last (120): in-process, all one process
    records = [written["loop_cpu"], s["loop_cpu"],
               *(json.loads((tmp_path / f"agent_{i}.json").read_text())["loop_cpu"] for i in range(6))]
    assert {(r["first_tick"], r["last_tick"], r["pid"]) for r in records} == {(0, 120, records[0]["pid"])}
    assert all(r["process_cpu_s"] > 0.0 for r in records)


def test_every_node_reports_on_diagnostics(ros_domain, run_inprocess):
    """/diagnostics (diagnostic_msgs/DiagnosticArray, about 1 Hz wall): each node's state and
    figures, the agents' solve times among them."""
    heard = {}

    def listener(ctx):
        from diagnostic_msgs.msg import DiagnosticArray

        from uav_msgs_py import qos, topics
        from uav_msgs_py.fleet_node import NoQosEventsNode
        node = NoQosEventsNode("diag_listener", context=ctx)
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                 lambda m: heard.update({s.name: s for s in m.status}), qos.DIAGNOSTICS)
        return [node]

    p = MissionParams(n_vehicles=2, duration_s=4.0, seed=3, realtime=True, dt_s=0.1)   # 4 s of wall time
    run_inprocess(p, domain_id=ros_domain, extra_nodes=listener)
    assert {"/fleet_sim", "/exit_allocator", "/uav_agent_0", "/uav_agent_1"} <= set(heard)
    agent = {kv.key: kv.value for kv in heard["/uav_agent_0"].values}
    assert {"tick", "dropped_malformed", "longest_tick_wait_s", "ticks_solved", "solve_cpu_ms_median"} <= set(agent)
    assert int(agent["ticks_solved"]) > 0 and float(agent["solve_cpu_ms_median"]) > 0
    assert agent["dropped_malformed"] == "0"
    assert heard["/uav_agent_0"].hardware_id == "uav_0" and heard["/uav_agent_0"].level in (b"\x00", b"\x01")
    sim = {kv.key: kv.value for kv in heard["/fleet_sim"].values}
    assert int(sim["ticks_done"]) > 0 and sim["live"] == "2"


def test_no_node_of_the_fleet_carries_a_qos_event_handler(ros_domain, run_inprocess):
    """rclpy's default incompatible-QoS and incompatible-type handlers are what the EventsExecutor
    deadlocked on with Fast DDS (uav_msgs_py.qos.NO_PUBLISHER_EVENTS): none on any publisher or
    subscription of any node, /parameter_events and the shared readers included; the same call
    on a plain rclpy Node makes them."""
    from rclpy.event_handler import EventHandler
    from rclpy.node import Node
    from std_msgs.msg import Int32MultiArray

    from uav_msgs_py import qos
    handlers, entities = {}, {}

    def look(sim, allocator, agents):
        for node in [sim, allocator, *agents]:
            ends = [*node.publishers, *node.subscriptions]
            entities[node.get_name()] = len(ends)
            handlers[node.get_name()] = [w for w in node.waitables if isinstance(w, EventHandler)] + \
                [h for e in ends for h in e.event_handlers]

    def plain(ctx):
        node = Node("plain_probe", context=ctx)
        handlers["plain_probe"] = node.create_publisher(Int32MultiArray, "/probe", qos.RELIABLE).event_handlers
        return [node]

    run_inprocess(MissionParams(n_vehicles=2, duration_s=3.0), domain_id=ros_domain, inspect=look,
                  extra_nodes=plain)
    assert len(handlers.pop("plain_probe")) >= 1          # what rclpy does by default
    assert set(handlers) == {"fleet_sim", "exit_allocator", "uav_agent_0", "uav_agent_1"}
    assert min(entities.values()) >= 5 and all(h == [] for h in handlers.values()), \
        {name: len(h) for name, h in handlers.items()}


def test_a_shared_reader_gives_every_agent_the_same_map_and_plans(ros_domain, tmp_path, run_inprocess):
    """One reader of /fleet/coop_update and one of /fleet/status for all the agents (what a
    uav_agent.group process does):
    each agent's map is still exactly the ground truth of what it can know, and the mission is
    the one with a reader per agent, byte for byte."""
    seen = {}

    def grab(sim, alloc, agents):
        seen["agents"] = [a.core.grid.G.copy() for a in agents]
        seen["next_tick"] = [a.next_tick for a in agents]

    p = MissionParams(config="D", n_vehicles=4, duration_s=40.0, seed=7, realloc_period_s=10.0)
    run_inprocess(p, out_dir=str(tmp_path / "own"), domain_id=ros_domain, shared_readers=False)
    run_inprocess(p, out_dir=str(tmp_path / "shared"), domain_id=ros_domain, inspect=grab, shared_readers=True)
    assert (tmp_path / "shared" / "trajectories.csv").read_text() == (tmp_path / "own" / "trajectories.csv").read_text()
    cols = read_trajectories(tmp_path / "shared" / "trajectories.csv")
    for i, G in enumerate(seen["agents"]):
        last = seen["next_tick"][i] - 1
        expect = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
        keep = ((cols["vehicle"] == i) & (cols["tick"] <= last)) | ((cols["vehicle"] != i) & (cols["tick"] <= last - 1))
        expect.observe(np.column_stack([cols["x"][keep], cols["y"][keep]]))
        np.testing.assert_array_equal(G, expect.G)



def test_the_compiled_sqp_flies_the_mission_of_the_virtual_machine(ros_domain, tmp_path, run_inprocess,
                                                                  compiled_cache, monkeypatch):
    """Agents whose SQP derivatives run as compiled C (uav_agent.sqp_code) fly the mission of
    agents on CasADi's virtual machine, byte for byte, and say which they used."""
    import json
    p = MissionParams(config="C", n_vehicles=4, duration_s=60.0, seed=4)      # the fixture's graph
    for code in ("auto", "off"):
        monkeypatch.setenv("FLEET_SQP_CODEGEN", code)
        s = run_inprocess(p, out_dir=str(tmp_path / code), domain_id=ros_domain)
        assert s["ticks"] == 60 and not s["interrupted"]
        used = {json.loads((tmp_path / code / f"agent_{i}.json").read_text())["sqp_code"] for i in range(4)}
        assert used == {"c" if code == "auto" else "vm"}
    assert (tmp_path / "auto" / "trajectories.csv").read_text() == (tmp_path / "off" / "trajectories.csv").read_text()


def test_group_readers_credit_an_agent_for_its_own_reader_or_its_process_s(ros_domain, spin_until):
    """FleetNode.group_readers from the ROS graph, for the cooperation updates and the status:
    uav_agent_0 and _1 share one process and its one reader of each (uav_agent.group), uav_agent_2
    reads with its own subscriptions, uav_agent_3 writes but shares its process with a viewer's
    readers only, uav_agent_4 is not there."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray, Int32MultiArray

    from uav_msgs_py import qos, topics
    from uav_msgs_py.fleet_node import FleetNode

    contexts, nodes = [], []

    def process(*names, reader_of=None):
        ctx = Context()
        rclpy.init(context=ctx, domain_id=ros_domain)
        contexts.append(ctx)
        made = {name: Node(name, context=ctx) for name in names}
        for node in made.values():
            if node.get_name() != "viewer":
                node.create_publisher(Float64MultiArray, topics.COOP, qos.fleet_reliable(5))
        if reader_of is not None:
            made[reader_of].create_subscription(Float64MultiArray, topics.COOP, lambda m: None,
                                                qos.fleet_reliable(5))
            made[reader_of].create_subscription(Int32MultiArray, topics.STATUS, lambda m: None, qos.RELIABLE)
        nodes.extend(made.values())
        return made

    try:
        process("uav_agent_0", "uav_agent_1", reader_of="uav_agent_0")
        process("uav_agent_2", reader_of="uav_agent_2")
        process("uav_agent_3", "viewer", reader_of="viewer")
        ctx = Context()
        rclpy.init(context=ctx, domain_id=ros_domain)
        contexts.append(ctx)
        probe = FleetNode("probe", context=ctx)
        nodes.append(probe)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(probe)
        names = {f"uav_agent_{i}" for i in range(5)}
        want = ({"uav_agent_0", "uav_agent_1", "uav_agent_2"}, 2)

        def both():
            return [probe.group_readers(topic, names) for topic in (topics.COOP, topics.STATUS)]
        spin_until(executor, lambda: both() == [want, want], timeout_s=20.0)
        got = both()
        assert got == [want, want]
        # and a little later still: the viewer's readers never count for uav_agent_3
        executor.spin_once(timeout_sec=0.5)
        assert both() == got
    finally:
        for node in nodes:
            node.destroy_node()
        for ctx in contexts:
            ctx.try_shutdown()


def test_the_simulator_s_tick_writers_count_as_matched_only_with_every_reader_shown(ros_domain, spin_until):
    """FleetSim._tick_writers_matched: a reader of the status in another participant counts once
    the writer has matched it; a viewer whose QoS cannot match (transient local against the
    status's volatile writer) keeps it false, as long as it is on the graph."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int32MultiArray

    from fleet_launch.inprocess import _overrides
    from fleet_sim.node import FleetSim
    from uav_msgs_py import qos, topics

    contexts = []

    def context():
        ctx = Context()
        rclpy.init(context=ctx, domain_id=ros_domain)
        contexts.append(ctx)
        return ctx

    sim_ctx, other = context(), context()
    sim = FleetSim(context=sim_ctx, parameter_overrides=_overrides(MissionParams(n_vehicles=2, n_exits=2), {}))
    executor = SingleThreadedExecutor(context=sim_ctx)
    executor.add_node(sim)
    nodes = [sim]

    try:
        assert sim._tick_writers_matched()            # nobody reads: nothing to wait for
        reader = Node("reader", context=other)
        nodes.append(reader)
        reader.create_subscription(Int32MultiArray, topics.STATUS, lambda m: None, qos.RELIABLE)
        assert spin_until(executor, lambda: sim.count_subscribers(topics.STATUS) == 1)
        assert spin_until(executor, sim._tick_writers_matched)
        viewer = Node("viewer", context=other)
        nodes.append(viewer)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        viewer.create_subscription(Int32MultiArray, topics.STATUS, lambda m: None, latched)
        assert spin_until(executor, lambda: sim.count_subscribers(topics.STATUS) == 2)
        assert not spin_until(executor, sim._tick_writers_matched, timeout_s=1.0)
        assert sim.status_pub.get_subscription_count() == 1
    finally:
        for node in nodes:
            node.destroy_node()
        for ctx in contexts:
            ctx.try_shutdown()


class LoneAllocator:
    """The exit_allocator node alone on a fresh context, with a fake fleet around it: latched
    exits and cost rows, the simulator's status, and every assignment it broadcasts (``log``,
    conftest's AssignmentLog)."""

    def __init__(self, ros_domain, p: MissionParams, assignment_log, spin_until):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray, Int32MultiArray

        from exit_allocator.node import ExitAllocator
        from fleet_launch.inprocess import _overrides
        from uav_msgs_py import codec, qos, topics
        from uav_msgs_py.fleet_node import NoQosEventsNode

        self.codec, n = codec, p.n_vehicles
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=ros_domain)
        self.allocator = ExitAllocator(context=self.ctx, parameter_overrides=_overrides(p, {}))
        self.peer = NoQosEventsNode("fake_fleet", context=self.ctx)
        self.log = assignment_log(n, p.exits_count)
        self.nodes = [self.allocator, self.peer, *self.log.nodes(self.ctx)]
        self.exits = self.peer.create_publisher(Float64MultiArray, topics.EXITS, qos.LATCHED)
        self.status_pub = self.peer.create_publisher(Int32MultiArray, topics.STATUS, qos.RELIABLE)
        self.rows = [self.peer.create_publisher(Float64MultiArray, topics.exit_costs(i), qos.LATCHED)
                     for i in range(n)]
        self.executor = SingleThreadedExecutor(context=self.ctx)
        for nd in self.nodes:
            self.executor.add_node(nd)
        self._spin_until = spin_until
        self.spin_until(lambda: self.status_pub.get_subscription_count() >= 1)

    def spin_until(self, done, timeout_s: float = 20.0) -> bool:
        return self._spin_until(self.executor, done, timeout_s)

    def status(self, tick: int, live: list[int]) -> None:
        self.status_pub.publish(self.codec.encode_status_cdr(tick, self.codec.RUNNING, live))

    def row(self, i: int, rnd: int, position, costs) -> None:
        self.rows[i].publish(self.codec.encode_cost_row(i, rnd, np.asarray(position, float), np.asarray(costs, float)))

    def close(self) -> None:
        for nd in self.nodes:
            nd.destroy_node()
        self.ctx.try_shutdown()


def test_the_allocator_tests_reachability_from_the_positions_the_rows_carry(ros_domain, assignment_log, spin_until):
    """The allocator joining a configuration-D mission at its round of tick 280 (20 s left):
    each vehicle's eq. 10 row prefers the exit 195 m away, out of reach at v_max = 1 m/s, so
    eq. 11's penalty must swap them.  The positions come only from the rows (the allocator
    reads no odometry): were they ignored, both vehicles would sit at the origin, both equally
    far from the far exit, and the rows' choice [0, 1] would stand."""
    p = MissionParams(n_vehicles=2, config="D", duration_s=300.0)
    assert p.is_round(280) and p.v_max == 1.0
    fleet = LoneAllocator(ros_domain, p, assignment_log, spin_until)
    try:
        fleet.exits.publish(fleet.codec.encode_exits(np.array([[0.0, 0.0], [200.0, 0.0]]), np.array([1, 1])))
        fleet.status(280, [0, 1])
        fleet.row(0, 280, [195.0, 0.0], [1.0, 2.0])
        fleet.row(1, 280, [5.0, 0.0], [2.0, 1.0])
        fleet.spin_until(lambda: fleet.log.rounds)
        assert fleet.log.rounds == [(280, [1, 0])]
    finally:
        fleet.close()


def test_a_restarted_allocator_leaves_the_rounds_before_it_alone(ros_domain, assignment_log, spin_until):
    """Restarted at tick 33 of a configuration-D mission, the allocator still receives the
    latched rows of round 30, whose assignment the agents already hold from the allocator before
    it: it must not decide that round again (fresh, with no current assignment to keep, it
    could decide otherwise, mid-round), only round 40 and later."""
    p = MissionParams(n_vehicles=2, config="D", duration_s=300.0)
    assert p.is_round(30) and not p.is_round(33) and p.is_round(40)
    fleet = LoneAllocator(ros_domain, p, assignment_log, spin_until)
    try:
        fleet.exits.publish(fleet.codec.encode_exits(np.array([[0.0, 0.0], [200.0, 0.0]]), np.array([1, 1])))
        fleet.status(33, [0, 1])
        fleet.spin_until(lambda: fleet.allocator.joined_tick is not None)
        for i in range(2):
            fleet.row(i, 30, [100.0, 0.0], [[1.0, 2.0], [2.0, 1.0]][i])
        fleet.spin_until(lambda: len(fleet.allocator.rows.get(30, {})) == 2)
        fleet.spin_until(lambda: fleet.log.rounds, timeout_s=1.0)
        assert fleet.log.rounds == []                   # round 30 was not this allocator's
        for tick in range(34, 41):
            fleet.status(tick, [0, 1])
        for i in range(2):
            fleet.row(i, 40, [100.0, 0.0], [[1.0, 2.0], [2.0, 1.0]][i])
        fleet.spin_until(lambda: fleet.log.rounds)
        assert fleet.log.rounds == [(40, [0, 1])]
    finally:
        fleet.close()
