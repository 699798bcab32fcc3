"""Faults and bad input (issue 5): the mission survives, nothing is lost, nothing hangs."""
import itertools
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from nav_msgs.msg import Path as PathMsg
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String
from test_multihost import _node_logs

from fleet_core.params import MissionParams
from fleet_launch.procfs import child_pid, children_of, node_name, stopped
from fleet_sim.records import loop_stamps, summary_from_trajectories
from uav_msgs_py import codec, topics

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "run_fleet.py"
FAST = dict(partition_timeout_s=1.0, peer_timeout_s=0.5, sim_timeout_s=3.0)


@pytest.mark.ros
def test_an_agent_dies_and_the_others_finish(ros_domain, tmp_path, run_inprocess):
    seen = {}

    def kill_at_10(fleet):
        if fleet.tick == 10 and not fleet.dead:
            fleet.kill_agent(2)

    def grab(sim, alloc, agents):
        seen["current"] = alloc.current.tolist()

    p = MissionParams(config="C", duration_s=60.0, seed=2, **FAST)
    s = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain, during=kill_at_10, inspect=grab)
    assert s["ticks"] == 60 and not s["interrupted"]
    assert s["lost_vehicles"] == [{"vehicle": 2, "tick": 10}]
    assert s["survivors"] == [0, 1, 3]
    assert s["d_exit_m"][2] is None and max(s["d_exit_m"][i] for i in (0, 1, 3)) < 1.5
    assert seen["current"][2] == -1                        # its exit was freed
    # the lost vehicle flew tick 10 with zero input, then left the records
    rows = [l.split(",") for l in (tmp_path / "trajectories.csv").read_text().splitlines()[1:]]
    mine = [r for r in rows if r[2] == "2"]
    assert int(mine[-1][0]) == 10 and float(mine[-1][8]) == 0.0 and float(mine[-1][9]) == 0.0


@pytest.mark.ros
def test_the_agent_holding_the_shared_reader_dies_and_the_others_still_read_their_peers(
        ros_domain, tmp_path, run_inprocess):
    """In-process the agents share one reader of the cooperation updates and one of the status,
    held by agent 0's node.  Agent 0 killed at tick 10: the readers go on for the others, and the
    mission is the one flown with readers per agent, byte for byte."""
    def kill_0_at_10(fleet):
        if fleet.tick == 10 and not fleet.dead:
            fleet.kill_agent(0)

    p = MissionParams(config="C", duration_s=40.0, seed=3, **FAST)
    runs = {}
    for shared in (True, False):
        out = tmp_path / str(shared)
        s = run_inprocess(p, out_dir=str(out), domain_id=ros_domain, during=kill_0_at_10, shared_readers=shared)
        assert s["ticks"] == 40 and s["lost_vehicles"] == [{"vehicle": 0, "tick": 10}]
        runs[shared] = (out / "trajectories.csv").read_text()
    assert runs[True] == runs[False]


@pytest.mark.ros
def test_a_mission_with_no_live_vehicle_left_ends_at_once(ros_domain, tmp_path, run_inprocess):
    """Every agent gone at tick 5: the simulator does not tick on alone; it ends the mission at
    once, interrupted, with exit status 5."""
    seen = {}

    def kill_all_at_5(fleet):
        if fleet.tick == 5 and not fleet.dead:
            for i in range(len(fleet.agents)):
                fleet.kill_agent(i)

    def grab(sim, alloc, agents):
        seen["code"] = sim.exit_code

    p = MissionParams(config="C", n_vehicles=2, duration_s=60.0, seed=2)
    t0 = time.monotonic()
    s = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain, during=kill_all_at_5, inspect=grab)
    assert time.monotonic() - t0 < 30.0                    # not partition_timeout_s per tick
    assert seen["code"] == 5 and s["interrupted"] and s["ticks"] == 6
    assert [x["vehicle"] for x in s["lost_vehicles"]] == [0, 1] and s["survivors"] == []


@pytest.mark.ros
def test_the_allocator_dies_and_a_new_one_resumes(ros_domain, assignment_log, run_inprocess):
    seen = {}
    log = assignment_log(4, 4)

    def fault(fleet):
        if fleet.tick == 15 and fleet.allocator is not None and len(fleet.allocators) == 1:
            fleet.kill_allocator()
        if fleet.tick == 33 and fleet.allocator is None:
            fleet.start_allocator()

    def grab(sim, alloc, agents):
        seen["recorded"] = sorted(sim.assignments)

    p = MissionParams(config="D", duration_s=60.0, seed=3, realloc_period_s=10.0, **FAST)
    s = run_inprocess(p, domain_id=ros_domain, during=fault, inspect=grab, extra_nodes=log.nodes)
    assert s["ticks"] == 60 and not s["interrupted"] and not s["danger"]
    rounds = [r for r, _ in log.rounds]
    assert 0 in rounds and {40, 50} <= set(rounds)         # the restarted allocator took over
    assert not {20, 30} & set(rounds)                      # nobody decided the rounds without one
    assert {0, 10, 40, 50} <= set(seen["recorded"]) and not {20, 30} & set(seen["recorded"])
    assert max(s["d_exit_m"]) < 1.5


class Stranger:
    """Publishes malformed traffic on every topic the fleet uses, a burst every ``period_s``."""

    def __init__(self, ctx, n, period_s: float = 0.1):
        from uav_msgs_py import qos
        from uav_msgs_py.fleet_node import NoQosEventsNode
        self.node = NoQosEventsNode("stranger", context=ctx)
        self.n = n
        nd = self.node
        self.pubs = {
            "odom": [nd.create_publisher(Odometry, topics.odom(i), qos.RELIABLE) for i in range(n)],
            "cmd": [nd.create_publisher(AccelStamped, topics.cmd_accel(i), qos.RELIABLE) for i in range(n)],
            "path": [nd.create_publisher(PathMsg, topics.predicted_path(i), qos.RELIABLE) for i in range(n)],
            "update": [nd.create_publisher(Float64MultiArray, topics.COOP, qos.fleet_reliable(n))] * n,
            "row": [nd.create_publisher(Float64MultiArray, topics.exit_costs(i), qos.LATCHED) for i in range(n)],
        }
        self.status = nd.create_publisher(Int32MultiArray, topics.STATUS, qos.RELIABLE)
        self.assign = nd.create_publisher(Int32MultiArray, topics.ASSIGNMENT, qos.LATCHED)
        self.exits = nd.create_publisher(Float64MultiArray, topics.EXITS, qos.LATCHED)
        self.initial = nd.create_publisher(Float64MultiArray, topics.INITIAL_STATES, qos.LATCHED)
        self.clock = nd.create_publisher(Clock, topics.CLOCK, qos.CLOCK)
        self.map = nd.create_publisher(OccupancyGrid, topics.MAP, qos.LATCHED)
        self.departures = nd.create_publisher(Int32MultiArray, topics.DEPARTURES, qos.DEPARTURES)
        self.simulator = nd.create_publisher(String, topics.SIMULATOR, qos.LATCHED)
        from rcl_interfaces.srv import SetParameters
        # a parameter service call that would turn rclpy's own /clock subscription on
        self.set_params = [nd.create_client(SetParameters, f"/{topics.agent_node_name(i)}/set_parameters")
                           for i in range(n)]
        self.burst_times: list[float] = []
        self.replay: dict = {}          # first real messages seen, replayed later: stamps from the past
        nd.create_subscription(Int32MultiArray, topics.STATUS, lambda m: self.replay.setdefault("status", m),
                               qos.RELIABLE)
        nd.create_subscription(Float64MultiArray, topics.COOP,
                               lambda m: self.replay.setdefault("update", m), qos.RELIABLE)
        nd.create_subscription(Odometry, topics.odom(0), lambda m: self.replay.setdefault("odom", m), qos.RELIABLE)
        nd.create_timer(period_s, self.burst)     # ~50 bad messages a burst across the topics

    def burst(self):
        self.burst_times.append(time.time())             # the clock of the nodes' log lines
        k, n = len(self.burst_times), self.n
        future, past = 100_000 + k, 0
        for i in range(n):
            bad = np.array([math.nan, 1.0, 0.5, 0.0, 0.0])
            self.pubs["odom"][i].publish(codec.encode_odom(i, 1, bad, 1.0))
            self.pubs["odom"][i].publish(codec.encode_odom(i, future, np.array([1.0, 1, 0.5, 0, 0]), 1.0))
            self.pubs["odom"][i].publish(codec.encode_odom((i + 1) % n, 1, np.ones(5), 1.0))   # wrong frame
            self.pubs["cmd"][i].publish(codec.encode_cmd(i, 1, np.array([math.inf, 0.0]), 1.0))
            self.pubs["cmd"][i].publish(codec.encode_cmd(i, future, np.array([0.1, 0.1]), 1.0))
            self.pubs["path"][i].publish(codec.encode_path(1, np.ones((5, 5)), 1.0))          # wrong size
            self.pubs["path"][i].publish(codec.encode_path(future, np.ones((22, 5)), 1.0))
            self.pubs["path"][i].publish(codec.encode_path(past, np.full((22, 5), math.nan), 1.0))
            plan = np.ones((22, 2))
            self.pubs["update"][i].publish(Float64MultiArray(data=[float(i), 1.0, 3.0]))     # too short
            self.pubs["update"][i].publish(codec.encode_coop_update(99, 1, plan, np.array([1]), np.array([0.5])))
            self.pubs["update"][i].publish(codec.encode_coop_update(i, future, plan, np.array([1]), np.array([1.0])))
            self.pubs["update"][i].publish(codec.encode_coop_update(i, 1, plan, np.array([5]), np.array([math.nan])))
            self.pubs["update"][i].publish(codec.encode_coop_update(i, 1, np.ones((5, 2)), np.array([1]),
                                                                    np.array([0.5])))   # wrong plan size
            if k % 10 == 0:                                                                     # huge
                self.pubs["update"][i].publish(Float64MultiArray(data=[float(i), 1.0, 22.0] + [0.5] * 200_000))
                self.pubs["path"][i].publish(codec.encode_path(1, np.ones((5000, 5)), 1.0))
            self.pubs["row"][i].publish(codec.encode_cost_row(i, 0, np.zeros(2), np.array([math.nan] * n)))
            self.pubs["row"][i].publish(codec.encode_cost_row(i, 0, np.array([math.inf, 0.0]), np.ones(n)))
            self.pubs["row"][i].publish(codec.encode_cost_row(77, 0, np.zeros(2), np.ones(n)))
            self.pubs["row"][i].publish(codec.encode_cost_row(i, future, np.zeros(2), np.ones(n)))
        # bytes no typed publisher sends, on the topics the fleet reads raw (uav_msgs_py.cdr): empty,
        # a header alone, real payloads cut short, random bytes after a valid header
        rng = np.random.default_rng(k)
        real = {"odom": codec.encode_odom_cdr(0, 1, np.ones(5), 1.0), "cmd": codec.encode_cmd_cdr(0, 1, np.ones(2), 1.0),
                "update": codec.encode_coop_update_cdr(0, 1, np.ones((22, 2)), np.array([1]), np.array([0.5])),
                "status": codec.encode_status_cdr(1, codec.RUNNING, list(range(n)))}
        for topic, good in real.items():
            junk = [b"", good[:4], good[:len(good) // 2], good[:4] + bytes(rng.integers(0, 256, 60, dtype=np.uint8))]
            targets = [self.status] if topic == "status" else [self.pubs[topic][i] for i in range(n)]
            for pub in targets:
                for raw in junk:
                    pub.publish(raw)
        self.status.publish(Int32MultiArray(data=[1, 7]))
        self.status.publish(codec.encode_status(future, codec.ENDED, list(range(n))))
        if k > 10:                       # replays of real messages from the first ticks
            if "status" in self.replay:
                self.status.publish(self.replay["status"])
            if "update" in self.replay:
                self.pubs["update"][0].publish(self.replay["update"])
            if "odom" in self.replay:
                self.pubs["odom"][0].publish(self.replay["odom"])
        self.assign.publish(Int32MultiArray(data=[0] + [n + 5] * n))
        self.assign.publish(codec.encode_assignment(future, np.arange(n)))
        self.exits.publish(Float64MultiArray(data=[1.0, math.nan]))
        self.initial.publish(Float64MultiArray(data=[1.0] * (5 * self.n - 1)))            # one number short
        self.clock.publish(Clock())
        # stamps rclpy's TimeSource would raise on (sec < 0; 2^31 s read as an int32; nanosec >= 1e9)
        for sec, nanosec in ((-1, 0), (-2 ** 31, 0), (2 ** 31 - 1, 2 ** 32 - 1)):
            self.clock.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
        self.map.publish(OccupancyGrid())
        self.departures.publish(Int32MultiArray(data=[7, 0, 0]))                    # unknown role
        self.departures.publish(Int32MultiArray(data=[codec.AGENT, n + 3, 9]))      # unknown vehicle
        self.departures.publish(Int32MultiArray(data=[codec.SIMULATOR, 0]))         # too short
        # identities no simulator sends: a short id, a name with a space, one run on after a good one
        good = codec.encode_simulator("0123456789abcdef", "stranger", 1, "2026-01-01T00:00:00Z").data
        for text in ("fleet_sim id=0123 host=h pid=1 started=x", good.replace("host=stranger", "host=a b"),
                     good + " more", "", "x" * 100_000):
            self.simulator.publish(String(data=text))
        if k % 10 == 1:
            from rcl_interfaces.msg import Parameter as ParameterMsg
            from rcl_interfaces.msg import ParameterType, ParameterValue
            from rcl_interfaces.srv import SetParameters
            req = SetParameters.Request(parameters=[ParameterMsg(
                name="use_sim_time", value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=True))])
            for c in self.set_params:
                if c.service_is_ready():
                    c.call_async(req)


@pytest.mark.ros
def test_malformed_traffic_changes_nothing(ros_domain, tmp_path, run_inprocess):
    p = MissionParams(config="D", n_vehicles=3, duration_s=25.0, seed=4, realloc_period_s=10.0)
    seen = {}

    def grab(sim, alloc, agents):
        seen["dropped"] = [sim.dropped, alloc.dropped] + [a.dropped for a in agents]

    strangers, burst_at = [], set()

    def stranger(ctx):
        strangers.append(Stranger(ctx, 3))
        return [strangers[0].node]

    def every_tick(fleet):
        # a burst at each tick besides the timer's: on a fast machine the 25 ticks took 75 ms, less
        # than the timer's period, and no node heard anything
        if fleet.tick not in burst_at:
            burst_at.add(fleet.tick)
            strangers[0].burst()

    clean = run_inprocess(p, out_dir=str(tmp_path / "clean"), domain_id=ros_domain)
    noisy = run_inprocess(p, out_dir=str(tmp_path / "noisy"), domain_id=ros_domain,
                          extra_nodes=stranger, inspect=grab, during=every_tick)
    assert noisy["ticks"] == clean["ticks"] == 25 and not noisy["interrupted"]
    assert min(seen["dropped"]) > 0, seen                 # every node heard the garbage, and dropped it
    assert (tmp_path / "noisy" / "trajectories.csv").read_text() == \
        (tmp_path / "clean" / "trajectories.csv").read_text()


@pytest.mark.ros
def test_a_command_heard_again_while_a_paced_tick_waits_advances_nothing(ros_domain, tmp_path, run_inprocess):
    """Paced to the wall clock, the simulator advances tick k once its commands are in, then waits
    for tick k + 1's time.  A command heard again in that wait (a second writer repeating each one,
    as a resent tick's answer or a stranger's replay would come) must not advance the world again
    with tick k's commands: it once did, every repeat a tick, and the vehicles flew ticks nobody
    had planned.  The paced mission's trajectories are the unpaced one's."""
    from uav_msgs_py import qos
    from uav_msgs_py.fleet_node import NoQosEventsNode
    p = MissionParams(config="D", n_vehicles=2, duration_s=3.0, dt_s=0.1, seed=4, realloc_period_s=1.0)
    repeated = set()

    def repeater(ctx):
        node = NoQosEventsNode("repeater", context=ctx)
        for i in range(p.n_vehicles):
            pub = node.create_publisher(AccelStamped, topics.cmd_accel(i), qos.RELIABLE)

            def again(msg, i=i, pub=pub):
                key = (i, msg.header.stamp.sec, msg.header.stamp.nanosec)
                if key not in repeated:                   # its own repeat comes back to it too
                    repeated.add(key)
                    pub.publish(msg)
            node.create_subscription(AccelStamped, topics.cmd_accel(i), again, qos.RELIABLE)
        return [node]

    clean = run_inprocess(p, out_dir=str(tmp_path / "clean"), domain_id=ros_domain)
    paced = run_inprocess(p.replace(realtime=True), out_dir=str(tmp_path / "paced"), domain_id=ros_domain,
                          extra_nodes=repeater)
    assert paced["ticks"] == clean["ticks"] == 30 and not paced["interrupted"]
    assert len(repeated) >= 2 * 25, len(repeated)        # it heard (and repeated) the commands
    assert _csv_difference(tmp_path / "clean", tmp_path / "paced") is None


@pytest.mark.ros
def test_exits_and_starts_that_change_in_flight_are_dropped(ros_domain, tmp_path, run_inprocess):
    """Well-formed exits and initial states unlike the mission's (what a second simulator on the
    domain publishes as it starts) do not redirect the fleet: the trajectories are the clean run's."""
    from uav_msgs_py import qos
    from uav_msgs_py.fleet_node import NoQosEventsNode
    p = MissionParams(config="D", n_vehicles=3, duration_s=25.0, seed=4, realloc_period_s=10.0)
    held = {}

    def other_simulator(ctx):
        node = NoQosEventsNode("other_sim", context=ctx)
        held["exits"] = node.create_publisher(Float64MultiArray, topics.EXITS, qos.LATCHED)
        held["starts"] = node.create_publisher(Float64MultiArray, topics.INITIAL_STATES, qos.LATCHED)
        return [node]

    def publish(fleet):
        if fleet.tick == 5 and "sent" not in held:
            held["sent"] = True
            held["exits"].publish(codec.encode_exits(np.array([[5.0, 5.0], [70.0, 70.0], [5.0, 70.0]]),
                                                     np.ones(3)))
            held["starts"].publish(codec.encode_states(np.ones((3, 5))))

    def grab(sim, alloc, agents):
        held["exits_used"] = [a.exits for a in agents] + [alloc.exits]
        held["sim_exits"] = sim.scenario.exits

    clean = run_inprocess(p, out_dir=str(tmp_path / "clean"), domain_id=ros_domain)
    moved = run_inprocess(p, out_dir=str(tmp_path / "moved"), domain_id=ros_domain, extra_nodes=other_simulator,
                          during=publish, inspect=grab)
    assert held.get("sent") and moved["ticks"] == clean["ticks"] == 25 and not moved["interrupted"]
    for exits in held["exits_used"]:
        np.testing.assert_array_equal(exits, held["sim_exits"])
    assert _csv_difference(tmp_path / "clean", tmp_path / "moved") is None


def _writer(name: str, held: dict, msg_type, topic: str, qos_profile):
    """``extra_nodes`` for run_inprocess: a node of its own on the fleet's context (another
    simulator, another mission's orchestrator) whose one publisher on ``topic`` it leaves in
    ``held["pub"]``."""
    def make(ctx):
        from uav_msgs_py.fleet_node import NoQosEventsNode
        node = NoQosEventsNode(name, context=ctx)
        held["pub"] = node.create_publisher(msg_type, topic, qos_profile)
        return [node]
    return make


@pytest.mark.ros
def test_departures_of_another_mission_change_nothing(ros_domain, tmp_path, run_inprocess):
    """Another mission's orchestrator on the domain says that its simulator and its uav_1 left
    (departures stamped with its mission's id): every node here knows its own mission, nobody
    leaves or is declared lost, and the trajectories are the clean run's.  The same news of uav_1
    stamped with this mission's id is this mission's uav_1 gone."""
    from uav_msgs_py import qos
    p = MissionParams(config="C", n_vehicles=3, duration_s=25.0, seed=4, **FAST)
    held = {}
    other_launcher = _writer("fleet_launcher_other", held, Int32MultiArray, topics.DEPARTURES, qos.DEPARTURES)

    def depart(mission):
        def during(fleet):
            if fleet.tick == 5 and "sent" not in held:
                held["sent"] = True
                held["pub"].publish(codec.encode_departure(codec.AGENT, 1, 137, mission or fleet.sim.sim_id))
                if mission:
                    held["pub"].publish(codec.encode_departure(codec.SIMULATOR, 0, 6, mission))
        return during

    def grab(sim, alloc, agents):
        held["missions"] = [sim.sim_id, sim.mission_id, alloc.mission_id, *(a.mission_id for a in agents)]
        held["left"] = [a.exit_code for a in agents if a.done and a.exit_code]

    clean = run_inprocess(p, out_dir=str(tmp_path / "clean"), domain_id=ros_domain)
    other = run_inprocess(p, out_dir=str(tmp_path / "other"), domain_id=ros_domain, extra_nodes=other_launcher,
                          during=depart("ffffffff00000001"), inspect=grab)
    assert held["sent"] and len(set(held["missions"])) == 1 and held["missions"][0] != "ffffffff00000001"
    assert other["ticks"] == clean["ticks"] == 25 and not other["interrupted"]
    assert other["lost_vehicles"] == [] and held["left"] == []
    assert _csv_difference(tmp_path / "clean", tmp_path / "other") is None
    held.clear()
    ours = run_inprocess(p, out_dir=str(tmp_path / "ours"), domain_id=ros_domain, extra_nodes=other_launcher,
                         during=depart(None), inspect=grab)
    assert held["sent"] and ours["ticks"] == 25 and [v["vehicle"] for v in ours["lost_vehicles"]] == [1]
    assert 5 <= ours["lost_vehicles"][0]["tick"] <= 6


@pytest.mark.ros
def test_an_agent_leaving_as_the_simulator_is_stopped_is_not_counted_lost(ros_domain, tmp_path, run_inprocess):
    """A simulator being stopped (run_nodes sets ``stop_requested`` at its SIGINT or SIGTERM,
    before run_fleet.py signals the agents) hears uav_1 leave with status 130: it leaves with the
    mission, so the summary names nobody lost.  The same news without the stop is uav_1 lost at
    tick 5-6 (test_departures_of_another_mission_change_nothing); here the stop is the flag alone,
    so the mission flies on to its end, the clean run's."""
    from uav_msgs_py import qos
    p = MissionParams(config="C", n_vehicles=3, duration_s=25.0, seed=4, **FAST)
    held = {}
    launcher = _writer("fleet_launcher_here", held, Int32MultiArray, topics.DEPARTURES, qos.DEPARTURES)

    def stopping(fleet):
        if fleet.tick == 5 and "sent" not in held:
            held["sent"] = True
            fleet.sim.stop_requested = True
            held["pub"].publish(codec.encode_departure(codec.AGENT, 1, 130, fleet.sim.sim_id))

    def grab(sim, alloc, agents):
        held["heard"] = sim.gone(codec.AGENT, 1)

    clean = run_inprocess(p, out_dir=str(tmp_path / "clean"), domain_id=ros_domain)
    s = run_inprocess(p, out_dir=str(tmp_path / "stopped"), domain_id=ros_domain, extra_nodes=launcher,
                      during=stopping, inspect=grab)
    assert held["sent"] and held["heard"]                 # the departure reached the simulator
    assert s["ticks"] == clean["ticks"] == 25 and s["lost_vehicles"] == []
    assert _csv_difference(tmp_path / "clean", tmp_path / "stopped") is None


@pytest.mark.ros
def test_a_second_simulator_on_the_domain_ends_the_mission(ros_domain, tmp_path, run_inprocess):
    """Another simulator's identity heard mid-mission: the mission ends at once with status 6 and
    partial results marked interrupted; its own identity, heard back, and malformed ones do not."""
    from uav_msgs_py import qos
    p = MissionParams(config="C", n_vehicles=3, duration_s=60.0, seed=5)
    held = {}
    other_simulator = _writer("other_sim", held, String, topics.SIMULATOR, qos.LATCHED)

    def announce(fleet):
        if fleet.tick == 3 and "bad" not in held:
            held["bad"] = True              # dropped as malformed: the mission goes on
            held["pub"].publish(String(data="fleet_sim id=nothex host=h pid=1 started=x"))
        if fleet.tick == 12 and "good" not in held:
            held["good"] = fleet.tick
            held["pub"].publish(codec.encode_simulator("00000000deadbeef", "elsewhere", 4242, "2026-12-22T00:00:00Z"))

    def grab(sim, alloc, agents):
        held["code"], held["dropped"] = sim.exit_code, sim.dropped

    s = run_inprocess(p, out_dir=str(tmp_path / "m"), domain_id=ros_domain, extra_nodes=other_simulator,
                      during=announce, inspect=grab)
    assert held["code"] == s["sim_exit_code"] == 6 and held["dropped"] >= 1
    assert s["interrupted"] and 12 <= s["ticks"] <= 16, s["ticks"]
    assert json.loads((tmp_path / "m" / "summary.json").read_text())["interrupted"]


@pytest.mark.ros
def test_a_tick_lost_to_a_reader_is_asked_again(ros_domain, tmp_path, run_inprocess):
    """A status that never reached an agent's callback and a command that never reached the
    simulator's (a burst pushing the one real sample out of a reader's KEEP_LAST history loses it
    for good): after fleet_sim.node.RESEND_S the simulator sends the tick again and the agent that
    had answered answers again.  The mission is the clean one and nobody is declared lost (without
    the resend the tick waited for partition_timeout_s, 30 s, and lost the vehicle)."""
    from fleet_sim.node import RESEND_S
    p = MissionParams(config="C", n_vehicles=3, duration_s=15.0, seed=5)
    clean = run_inprocess(p, out_dir=str(tmp_path / "clean"), domain_id=ros_domain)
    lost = {}

    def during(fleet):
        if lost.get("armed"):
            return
        lost["armed"] = True
        deliver = fleet.shared._take_status[1]       # what uav_1 is handed of the shared reader

        def lose_status(got):
            if got[0] == 5 and "status" not in lost:
                lost["status"] = True
                return
            deliver(got)
        fleet.shared._take_status[1] = lose_status
        take = fleet.sim._take_cmd

        def lose_cmd(vehicle, msg):
            if vehicle == 2 and codec.decode_cmd(msg, 2, p.dt_s)[0] == 9 and "cmd" not in lost:
                lost["cmd"] = True
                return
            take(vehicle, msg)
        fleet.sim._take_cmd = lose_cmd

    lossy = run_inprocess(p, out_dir=str(tmp_path / "lossy"), domain_id=ros_domain, during=during)
    assert lost.get("status") and lost.get("cmd")
    assert lossy["ticks"] == clean["ticks"] == 15 and not lossy["interrupted"] and not lossy["lost_vehicles"]
    assert (tmp_path / "lossy" / "trajectories.csv").read_text() == \
        (tmp_path / "clean" / "trajectories.csv").read_text()
    assert 2 * RESEND_S <= lossy["wall_s"] < clean["wall_s"] + 4 * RESEND_S + 5.0


@pytest.mark.ros
@pytest.mark.parametrize("both", [False, True], ids=["one_way", "both_ways"])
def test_a_cooperation_update_lost_to_a_reader_is_sent_again(ros_domain, tmp_path, run_inprocess, both):
    """uav_0's update of tick 6 never reaches uav_1's callback (and, ``both``, uav_1's never reaches
    uav_0's): uav_1 cannot plan tick 7, so the simulator asks for tick 7 again, and whoever sent
    tick 6's update sends it again, whether it answered tick 7 already or still waits for it.  The
    mission is the clean one (without that, tick 7 waited partition_timeout_s, 30 s, and was
    planned without the lost update)."""
    from fleet_sim.node import RESEND_S
    p = MissionParams(config="C", n_vehicles=3, duration_s=15.0, seed=5)
    clean = run_inprocess(p, out_dir=str(tmp_path / "clean"), domain_id=ros_domain)
    lost = set()
    drop = {(1, 0, 6), (0, 1, 6)} if both else {(1, 0, 6)}        # (reader, sender, tick)

    def during(fleet):
        hub = fleet.shared
        if getattr(hub, "lossy", False):
            return
        hub.lossy = True
        for reader in {r for r, _, _ in drop}:
            take = hub._take[reader]

            def lose(burst, reader=reader, take=take):
                kept = []
                for got in burst:                       # (sender, tick, ...) as the reader decoded them
                    key = (reader, got[0], got[1])
                    if key in drop and key not in lost:
                        lost.add(key)
                    else:
                        kept.append(got)
                take(kept)
            hub._take[reader] = lose

    lossy = run_inprocess(p, out_dir=str(tmp_path / "lossy"), domain_id=ros_domain, during=during)
    assert lost == drop
    assert lossy["ticks"] == clean["ticks"] == 15 and not lossy["interrupted"] and not lossy["lost_vehicles"]
    assert (tmp_path / "lossy" / "trajectories.csv").read_text() == \
        (tmp_path / "clean" / "trajectories.csv").read_text()
    assert RESEND_S <= lossy["wall_s"] < clean["wall_s"] + 4 * RESEND_S + 5.0


@pytest.mark.ros
def test_a_status_repeated_fast_gets_one_resend(ros_domain, monkeypatch):
    """The simulator asks again at most once a second; twenty copies of an answered tick's status
    within a few milliseconds (a stranger repeating it) get one re-send of the agent's messages,
    and another comes only after RESEND_EVERY_S."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from uav_agent import node as agent_node
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        a = agent_node.UavAgent(0, context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in {**MissionParams(n_vehicles=2).to_dict(), "vehicle_id": 0}.items()])
        sent = []
        for name in ("coop_pub", "cmd_pub"):
            monkeypatch.setattr(a, name, type("Pub", (), {"publish": lambda self, m, name=name: sent.append(name)})())
        a._sent, a.next_tick = {6: (b"update 6", b"command 6"), 7: (b"update 7", b"command 7")}, 8
        status = codec.encode_status_cdr(7, codec.RUNNING, [0, 1])
        clock = [100.0]
        monkeypatch.setattr(agent_node, "time", type("T", (), {"monotonic": staticmethod(lambda: clock[0]),
                                                               "process_time": time.process_time})())
        for _ in range(20):
            a._on_status(status)
        assert sent == ["coop_pub", "coop_pub", "cmd_pub"]          # tick 6's update, tick 7's, the command
        clock[0] += agent_node.RESEND_EVERY_S
        a._on_status(status)
        assert len(sent) == 6
        a.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_summary_can_be_rebuilt_from_the_trajectories(ros_domain, tmp_path, run_inprocess):
    p = MissionParams(config="D", n_vehicles=4, duration_s=30.0, seed=6, realloc_period_s=10.0)
    s = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain)
    r = summary_from_trajectories(p, tmp_path / "trajectories.csv")
    assert r["interrupted"] and r["ticks"] == s["ticks"]
    for key in ("expl_pct", "min_separation_m", "d_exit_mean_m"):
        assert r[key] == pytest.approx(s[key], abs=1e-9), key
    for key in ("d_exit_m", "reassignments", "exit_occupancy_final", "exit_occupancy_max", "final_assignment"):
        assert r[key] == pytest.approx(s[key]) if key == "d_exit_m" else r[key] == s[key], key


def _children(pid: int) -> list[int]:
    """pid's child processes, in ascending pid order."""
    return sorted(children_of(pid))


def _alive(pids: list[int]) -> list[int]:
    out = []
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        # a zombie waiting to be reaped is gone for our purposes, and so is one reaped since the kill
        try:
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().split()[2] != "Z":
                    out.append(pid)
        except FileNotFoundError:
            continue
    return out


def _start(args, tmp_path, domain, **env_extra):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), **env_extra)
    return subprocess.Popen([sys.executable, str(SCRIPT), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=str(tmp_path))


def _wait_for_ticks(out: Path, ticks: int, timeout: float = 60.0) -> None:
    """Until the mission in ``out`` has recorded at least ``ticks`` rows of trajectories.csv."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        rows = _rows_recorded(out)
        if rows is not None and rows >= ticks:
            return
        time.sleep(0.1)
    raise AssertionError(f"the mission did not start: {_rows_recorded(out)} rows after {timeout:.0f} s" +
                         (_node_logs(out.parent) if (out / "logs").is_dir() else ""))


def _rows_recorded(out: Path) -> int | None:
    """Rows in the mission's trajectories.csv so far (one per live vehicle and tick); None
    before the file exists."""
    csv_path = out / "trajectories.csv"
    return len(csv_path.read_text().splitlines()) - 1 if csv_path.exists() else None


def _csv_difference(a: Path, b: Path) -> str | None:
    """None if two missions' trajectories.csv are equal, else their first differing rows."""
    rows_a = (a / "trajectories.csv").read_text().splitlines()
    rows_b = (b / "trajectories.csv").read_text().splitlines()
    for k, (x, y) in enumerate(zip(rows_a, rows_b)):
        if x != y:
            return f"row {k}: {x!r} against {y!r}"
    return None if len(rows_a) == len(rows_b) else f"{len(rows_a)} rows against {len(rows_b)}"


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
@pytest.mark.system
def test_interrupt_stops_every_child_and_keeps_the_results(tmp_path, ros_domain, sig, code):
    out = tmp_path / "m"
    proc = _start(["--n", "3", "--agents-per-process", "1", "--out", str(out)], tmp_path, ros_domain)
    _wait_for_ticks(out, 3 * 5)
    children = _children(proc.pid)
    assert len(children) == 5                             # simulator, allocator, 3 agents
    proc.send_signal(sig)
    t0 = time.monotonic()
    while _alive(children) and time.monotonic() - t0 < 10.0:
        time.sleep(0.05)
    assert time.monotonic() - t0 < 5.0                    # every child gone within 5 s
    proc.communicate(timeout=30)                          # then the partial results are written
    assert proc.returncode == code
    assert _alive(children) == []
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] and 5 <= s["ticks"] < 300
    assert s["sim_exit_code"] == 130                      # the simulator's own, once stopped (SIGINT first)
    # ticks 0 .. T-1 were flown and recorded; tick T was published but never integrated
    assert len((out / "trajectories.csv").read_text().splitlines()) == 1 + 3 * s["ticks"]


@pytest.mark.system
def test_ctrl_c_during_start_up_is_an_interruption_not_an_error(tmp_path, ros_domain):
    """Ctrl-C once run_fleet.py has started its children but before a tick was flown (the nodes
    still importing, or waiting for each other): status 130 and one line saying so, every child
    gone.  It was "error: the simulator wrote no summary (exit code None)" and status 1 (or, once
    the simulator was up, a summary of no ticks whose MPC line blamed other hosts)."""
    out = tmp_path / "m"
    proc = _start(["--n", "3", "--out", str(out)], tmp_path, ros_domain)
    assert proc.stdout.readline().startswith("started ")         # its handler is in place
    children = _children(proc.pid)
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 5.0 and proc.returncode == 130, err
    assert _alive(children) == []
    assert "error" not in err and "Traceback" not in err, err
    summary = out / "summary.json"                               # the simulator's, if it was up
    if not summary.exists() or json.loads(summary.read_text())["ticks"] == 0:    # as always measured
        said = f"run_fleet.py: interrupted during start-up: no tick flown (logs in {out / 'logs'})"
        assert err.strip().splitlines() == [said], err


@pytest.mark.system
def test_ctrl_c_after_the_last_tick_keeps_the_mission_complete(tmp_path, ros_domain):
    """Ctrl-C once the simulator has written its summary (it is leaving, the others too, the
    results are being written): the mission stays complete, its files whole, the status 130.  A
    signal there had marked a mission of all its ticks interrupted, or, after the watch, raised
    KeyboardInterrupt into the writing of the results (2 of 30 random start-and-stop runs)."""
    out = tmp_path / "m"
    proc = _start(["--n", "3", "--duration", "20", "--out", str(out)], tmp_path, ros_domain)
    t0 = time.monotonic()
    while not (out / "summary.json").exists() and proc.poll() is None and time.monotonic() - t0 < 120:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    stdout, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
    s = json.loads((out / "summary.json").read_text())
    assert s["ticks"] == 20 and not s["interrupted"]
    assert "20 s  complete" in stdout and (out / "mission.png").stat().st_size > 0


@pytest.mark.system
def test_sigusr1_shows_where_the_fleet_waits_and_the_mission_goes_on(tmp_path, ros_domain):
    """kill -USR1 on run_fleet.py and on a node process in mid-mission: each prints its threads'
    stacks (run_fleet.py on its stderr, the node into its log) and the mission ends complete.
    Paced to the wall clock: unpaced, the 30 ticks were over in 0.1 s, before the signals came."""
    out = tmp_path / "m"
    proc = _start(["--n", "2", "--duration", "6", "--realtime", "--out", str(out)], tmp_path, ros_domain)
    _wait_for_ticks(out, 2 * 3)
    node = _children(proc.pid)[0]
    for pid in (proc.pid, node):
        os.kill(pid, signal.SIGUSR1)
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "Current thread" in err and "in watch_mission" in err, err
    assert "6 s  complete" in stdout
    logs = "".join(f.read_text() for f in (out / "logs").glob("*.log"))
    assert logs.count("Current thread") == 1           # the one node signalled, and once


@pytest.mark.parametrize("args, n, processes", [
    (["--n", "3", "--agents-per-process", "1"], 3, 5),     # a process a node
    (["--n", "6", "--agents-per-process", "6"], 6, 3),     # the agents in one process
])
@pytest.mark.system
def test_the_simulator_dies_and_everyone_notices(tmp_path, ros_domain, args, n, processes):
    """run_fleet.py sees its child die and says so on /fleet/departures: the agents and the
    allocator leave at once, not after sim_timeout_s (45 s) of silence.

    "At once" is read in each node's log, its "leaving" line against the kill (both wall clock):
    0.01-0.07 s in 15 runs, 1.0-2.2 s in 5 of 13 beside a CPU hog, where the launcher's announcement
    had waited out Fast DDS's 1 s health check of the dead process's shared-memory port (README,
    "An agent dies").  The exit comes later, by bounded waits that are no part of noticing: each
    process gives its nodes' departures 1 s to be acknowledged, and so does the launcher once (the
    dead reader never answers; its participant stays on the graph for its 20 s lease), and the
    figure is drawn.  Measured 2.8-3.4 s in all (13 runs), 5-6 s beside the hog, and 10.9 s once
    in CI, against a bound of 10 s then.  When each node waited for its own departure, the agents
    of one process left a second apart (0, 1, 2, 3 s in groups of four)."""
    out = tmp_path / "m"
    proc = _start([*args, "--out", str(out)], tmp_path, ros_domain)
    _wait_for_ticks(out, n * 5)
    children = _children(proc.pid)
    assert len(children) == processes
    sim = subprocess.run(["pgrep", "-f", f"fleet_sim.node.*out_dir:='{out}'"], capture_output=True, text=True)
    os.kill(int(sim.stdout.split()[0]), signal.SIGKILL)
    killed_at, t0 = time.time(), time.monotonic()
    _, err = proc.communicate(timeout=40)
    took = time.monotonic() - t0
    assert proc.returncode == 1
    logs = "".join(f.read_text() for f in (out / "logs").glob("*.log"))
    left = {m.group(2): round(float(m.group(1)) - killed_at, 3) for m in re.finditer(
        r"\[(\d+\.\d+)\] \[(\w+)\]: the simulator's process exited \(status 137\): leaving", logs)}
    assert set(left) == {"exit_allocator", *(topics.agent_node_name(i) for i in range(n))}, left
    # silence would take sim_timeout_s (45 s); the 1 s health checks could stack up to 2-3 s
    assert max(left.values()) < 5.0 and max(left.values()) - min(left.values()) < 3.0, left
    assert took < 25.0, (took, left)
    assert err.strip().splitlines()[-1].startswith("run_fleet.py: error: the simulator failed (killed by signal 9)")
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] and s["ticks"] >= 5
    rows = (out / "trajectories.csv").read_text().splitlines()
    assert int(rows[-1].split(",")[0]) == s["ticks"] - 1      # ticks 0 .. T-1 flown and recorded
    assert len(rows) == 1 + n * s["ticks"]
    assert _alive(children) == []


@pytest.mark.system
def test_two_missions_on_one_domain_both_say_so(tmp_path, ros_domain):
    """A second run_fleet.py on the ROS domain of a mission in flight: the two fleets would fly on
    each other's messages, so both simulators end their missions, and each run_fleet.py says why
    in its last line; neither reports a complete mission."""
    first = _start(["--n", "3", "--duration", "60", "--realtime", "--quiet", "--out", str(tmp_path / "a")],
                   tmp_path, ros_domain)
    _wait_for_ticks(tmp_path / "a", 3 * 3)
    second = _start(["--n", "3", "--seed", "2", "--quiet", "--out", str(tmp_path / "b")], tmp_path, ros_domain)
    _, err_b = second.communicate(timeout=60)
    _, err_a = first.communicate(timeout=60)
    why = "another mission's simulator is on the same ROS_DOMAIN_ID"
    assert first.returncode == 1 and why in err_a.strip().splitlines()[-1], err_a
    # 3: it heard the first during its start-up (as it does here within 0.1-0.7 s, long before its own
    # agents are up); 1 if a loaded machine ever let it reach its tick 0 first
    assert second.returncode in (1, 3) and why in err_b.strip().splitlines()[-1], err_b
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["interrupted"] and 3 <= s["ticks"] < 60
    assert "another simulator is on ROS_DOMAIN_ID" in (tmp_path / "a" / "logs" / "fleet_sim.log").read_text()


@pytest.mark.system
def test_same_seed_same_csv_across_processes(tmp_path, ros_domain):
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        proc = _start(["--n", "3", "--duration", "30", "--seed", "8", "--config", "D", "--out", str(out)],
                      tmp_path, ros_domain)
        proc.communicate(timeout=120)
        assert proc.returncode == 0
        outs.append((out / "trajectories.csv").read_text())
    assert outs[0] == outs[1] and len(outs[0].splitlines()) == 1 + 3 * 31


class StrangerProcess:
    """A Stranger spinning in a thread of this test process, on its own Context (a participant
    of its own, as a process on another machine would be)."""

    def __init__(self, domain: int, n: int, period_s: float = 0.1):
        import threading

        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.stranger = Stranger(self.ctx, n, period_s)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.stranger.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self.stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def close(self):
        import rclpy
        self.stop.set()
        self.thread.join(5)
        self.stranger.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.mark.system
def test_a_stranger_cannot_kill_or_change_the_node_processes(tmp_path, ros_domain):
    """Malformed traffic on every topic, /clock stamps of -1 s and 2^31 s among it, forged
    departures and use_sim_time set through the parameter services: against the node processes
    (the EventsExecutor path), no node exits and the trajectories are the clean run's."""
    # three reallocation rounds (ticks 0, 3, 6)
    mission = ["--n", "3", "--duration", "8", "--seed", "4", "--config", "D", "--realloc-period", "3"]
    clean = _start([*mission, "--out", str(tmp_path / "clean")], tmp_path, ros_domain)
    clean.communicate(timeout=120)
    assert clean.returncode == 0
    stranger = StrangerProcess(ros_domain, 3, period_s=0.05)
    try:
        # paced to the wall clock (8 s, 160 bursts in the loop): unpaced, a fast machine flew the
        # 25 ticks this test once had in 0.17 s, and an agent process whose participant had not
        # yet matched the stranger's writers ended its mission without having heard a burst
        noisy = _start([*mission, "--realtime", "--out", str(tmp_path / "noisy")], tmp_path, ros_domain)
        out, err = noisy.communicate(timeout=180)
    finally:
        stranger.close()
    assert noisy.returncode == 0, err
    logs = tmp_path / "noisy" / "logs"
    # it was there the whole time: bursting before tick 0 and after the last tick, by the
    # simulator's log (a count of bursts failed on a fast machine, whose whole run took 2 s)
    ready, done = loop_stamps(logs / "fleet_sim.log")
    times = stranger.stranger.burst_times
    assert times and times[0] < ready and times[-1] > done, (times[:1], ready, done, times[-1:])
    # one log per node process, however the agents are grouped (--agents-per-process auto)
    names = sorted(x.name for x in logs.glob("*.log"))
    assert {"fleet_sim.log", "exit_allocator.log"} <= set(names) and len(names) >= 3, names
    for name in names:
        text = (logs / name).read_text()
        assert "Traceback" not in text and "ValueError" not in text, name
        assert "dropped" in text, name                          # every process heard the garbage
    assert "dropped departure" in (logs / "fleet_sim.log").read_text()
    assert (tmp_path / "noisy" / "trajectories.csv").read_text() == \
        (tmp_path / "clean" / "trajectories.csv").read_text()


def _child_pid(orchestrator: int, name: str, timeout: float = 30.0) -> int:
    """The pid of the orchestrator's child that runs node ``name``, once it has started."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        pid = child_pid(orchestrator, name)
        if pid is not None:
            return pid
        time.sleep(0.02)
    started = [node_name(kid) for kid in children_of(orchestrator)]
    raise AssertionError(f"{name} never started; run_fleet.py's children: {started}")


def _agent_pid(orchestrator: int, i: int, timeout: float = 30.0) -> int:
    return _child_pid(orchestrator, f"uav_agent_{i}", timeout)


# one process per vehicle: a pause stops one vehicle's computer, not a group of them;
# 120 ticks (about a second of loop): a stop lands mid-mission, not in the teardown
# over UDP (--transport udp): under Fast DDS's shared memory a process stopped for over a second
# could come back deaf for good to some of its writers (fleet_launch.supervise.TRANSPORTS), and
# these tests, which stop one, failed so about once in five full suites (a simulator stopped 5 s
# that never again heard one agent and the allocator); what they test is the fleet's handling of
# a stopped computer, which reaches its peers over a network anyway
PAUSED_MISSION = ["--n", "3", "--duration", "120", "--seed", "8", "--config", "D", "--agents-per-process", "1",
                  "--transport", "udp"]


def _shared_memory_mapped(pid: int) -> list[str]:
    """The Fast DDS shared-memory files process ``pid`` has mapped (its segment, ports)."""
    with open(f"/proc/{pid}/maps") as f:
        return sorted({ln.split()[-1] for ln in f if "/dev/shm/fastrtps" in ln})


@pytest.fixture(scope="module")
def paused_reference(tmp_path_factory, module_domain):
    """PAUSED_MISSION flown undisturbed, once for the tests that pause one of its agents:
    (its directory, how long it took)."""
    tmp = tmp_path_factory.mktemp("paused_reference")
    t0 = time.monotonic()
    ref = _start([*PAUSED_MISSION, "--out", str(tmp / "ref")], tmp, module_domain)
    _, err = ref.communicate(timeout=120)
    assert ref.returncode == 0, f"reference: {err}{_node_logs(tmp)}"
    return tmp / "ref", time.monotonic() - t0


def _ended_well(proc, out: Path, tmp_path: Path, took: str = "") -> tuple[dict, str]:
    """Waits for run_fleet.py and checks that it exited 0; its summary and the nodes' log tails."""
    _, err = proc.communicate(timeout=120)
    logs = _node_logs(tmp_path)
    assert proc.returncode == 0, f"{took}: {err}{logs}"
    return json.loads((out / "summary.json").read_text()), logs


def _pause(pid: int, out: Path, seconds: float) -> int:
    """Stops process ``pid`` (SIGSTOP) for ``seconds``, then continues it; the rows the mission in
    ``out`` had recorded when it stopped."""
    os.kill(pid, signal.SIGSTOP)
    rows = _rows_recorded(out)
    mapped = _shared_memory_mapped(pid)
    time.sleep(seconds)
    os.kill(pid, signal.SIGCONT)
    assert mapped == [], f"the stopped process talks over shared memory: {mapped}"
    return rows


def _paused_outcome(out: Path, ref: Path, took: str, tmp_path: Path, proc) -> None:
    """The checks of a mission one of whose agents was paused: it ends well, nobody lost, the
    reference's trajectories."""
    s, logs = _ended_well(proc, out, tmp_path, took)
    assert s["lost_vehicles"] == [] and s["ticks"] == 120, (took, s["lost_vehicles"], s["ticks"], logs)
    diff = _csv_difference(out, ref)
    assert diff is None, f"{took}: {diff}{logs}"


@pytest.mark.system
def test_a_paused_agent_is_slow_not_dead(tmp_path, ros_domain, paused_reference):
    """An agent process stopped for 4 s (SIGSTOP) and continued: the virtual time waits, nobody
    is declared lost, the trajectories are those of the undisturbed run."""
    ref, ref_s = paused_reference
    out = tmp_path / "m"
    t1 = time.monotonic()
    proc = _start([*PAUSED_MISSION, "--out", str(out)], tmp_path, ros_domain)
    pid = _agent_pid(proc.pid, 1)
    _wait_for_ticks(out, 3 * 10)
    rows = _pause(pid, out, 4.0)
    # over shared memory it failed about once in 5-8 full suites, never alone (PAUSED_MISSION's
    # transport): every assert says what it can
    took = f"reference {ref_s:.1f} s, paused mission {time.monotonic() - t1:.1f} s, stopped after {rows} rows"
    assert rows < 3 * 120, took                          # it was stopped before the end
    _paused_outcome(out, ref, took, tmp_path, proc)


@pytest.mark.system
def test_an_agent_stopped_between_its_command_and_its_update_holds_the_fleet(tmp_path, ros_domain,
                                                                            paused_reference):
    """The narrowest pause: uav_1's process stops itself right after the first of its two
    publications of tick 30 (its command; test/stop_site) for 4 s.  The simulator may take tick
    30's command and send tick 31, but the peers wait for uav_1's update of tick 30 rather than
    plan without it (for up to MissionParams.agent_wait_s, 15 s): the reference's trajectories,
    nobody lost."""
    ref, ref_s = paused_reference
    out = tmp_path / "m"
    t1 = time.monotonic()
    proc = _start([*PAUSED_MISSION, "--out", str(out)], tmp_path, ros_domain, **_stop_site_env())
    pid = _agent_pid(proc.pid, 1)
    _wait_stopped(pid, proc, tmp_path)
    rows = _rows_recorded(out)
    time.sleep(4.0)
    os.kill(pid, signal.SIGCONT)
    took = f"reference {ref_s:.1f} s, stopped mission {time.monotonic() - t1:.1f} s, stopped after {rows} rows"
    # stopped at tick 30 with the command out: the simulator may have recorded tick 30 (3 rows a tick)
    assert rows in (3 * 30, 3 * 31), took
    _paused_outcome(out, ref, took, tmp_path, proc)
    sim_log = (out / "logs" / "fleet_sim.log").read_text()
    assert "tick 31: no command from uav_0, uav_1, uav_2" in sim_log, sim_log    # tick 31 waited for all


def _stop_site_env() -> dict:
    """What makes uav_1 stop itself between its two publications of tick 30 (test/stop_site)."""
    site = Path(__file__).resolve().parent / "stop_site"
    path = os.pathsep.join([str(site)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
    return {"FLEET_TEST_STOP_AT": "1:30", "PYTHONPATH": path}


def _wait_stopped(pid: int, proc, tmp_path: Path, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not stopped(pid):
        assert time.monotonic() < deadline and proc.poll() is None, f"never stopped{_node_logs(tmp_path)}"
        time.sleep(0.01)


@pytest.mark.system
def test_a_peer_cut_off_after_its_command_is_lost_alone(tmp_path, ros_domain):
    """uav_1 stops between its command and its update of tick 30 for longer than
    partition_timeout_s (2.5 s here): its peers plan tick 31 without its update after
    agent_wait_s (half of it) and answer, so that the simulator declares uav_1 lost, and only
    it; resumed, uav_1 reads that it is out and leaves.  (When the peers waited all of
    partition_timeout_s, the three were declared lost together: "no live vehicle left".)
    300 ticks, and uav_1 continued as soon as it is declared lost: the mission is still flying
    when it reads its next status (with 120 ticks, once, the mission was over by then)."""
    out = tmp_path / "m"
    proc = _start([*PAUSED_MISSION, "--duration", "300", "--set", "partition_timeout_s=2.5", "--out", str(out)],
                  tmp_path, ros_domain, **_stop_site_env())
    pid = _agent_pid(proc.pid, 1)
    _wait_stopped(pid, proc, tmp_path)
    sim_log = out / "logs" / "fleet_sim.log"
    deadline = time.monotonic() + 30.0
    while "uav_1 silent for 2.5 s" not in sim_log.read_text() and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(pid, signal.SIGCONT)
    s, logs = _ended_well(proc, out, tmp_path)
    assert s["lost_vehicles"] == [{"vehicle": 1, "tick": 31}] and s["ticks"] == 300 and not s["interrupted"], logs
    assert s["d_exit_m"][1] is None and max(s["d_exit_m"][i] for i in (0, 2)) < 1.5, s["d_exit_m"]
    for i in (0, 2):
        agent_log = (out / "logs" / f"uav_agent_{i}.log").read_text()
        assert "tick 31: planning without fresh data from ['uav_1']" in agent_log, agent_log
    assert "the simulator no longer counts uav_1 (declared lost): leaving" in (out / "logs" / "uav_agent_1.log").read_text()


@pytest.mark.system
def test_an_allocator_stopped_over_rounds_loses_nobody(tmp_path, ros_domain):
    """The allocator's process stopped for 10 s from tick 21 on, with partition_timeout_s 3 s and
    sim_timeout_s 4 s:
    * at each round the agents keep their last assignment after agent_wait_s (1.5 s), so the
      mission flies on with every vehicle (when they waited all of partition_timeout_s, the
      simulator declared the whole fleet lost at the first round and the mission ended);
    * the simulator waits partition_timeout_s at a round's first tick, not at every tick of it:
      tick 40 or later is recorded by the time the allocator continues (each tick of the round
      had cost 3 s: tick 33 at the most);
    * counted from the tick's sending, not from the agents' commands (which come agent_wait_s
      later): a round costs 3 s, not 4.5;
    * continued, the allocator does not take its own stop for the simulator's silence
      (FleetNode.awake_time): it stays in the mission."""
    out = tmp_path / "m"
    proc = _start([*PAUSED_MISSION, "--set", "partition_timeout_s=3.0", "--set", "sim_timeout_s=4.0",
                   "--out", str(out)], tmp_path, ros_domain)
    pid = _child_pid(proc.pid, "exit_allocator")
    # rounds every 10 ticks: stopped at tick 21 or later, it misses the rounds from tick 30 (or 40) on
    _wait_for_ticks(out, 3 * 21)
    os.kill(pid, signal.SIGSTOP)
    rows = _rows_recorded(out)
    time.sleep(10.0)
    rows_after = _rows_recorded(out)
    os.kill(pid, signal.SIGCONT)
    took = f"stopped after {rows} rows, continued after {rows_after}"
    s, logs = _ended_well(proc, out, tmp_path, took)
    assert s["lost_vehicles"] == [] and s["ticks"] == 120 and not s["interrupted"], (took, logs)
    assert rows_after > 3 * 40, took
    late = [float(m.group(1)) for m in re.finditer(r"\[(\d+\.\d+)\] \[fleet_sim\]: tick \d+: no assignment for round",
                                                     (out / "logs" / "fleet_sim.log").read_text())]
    assert len(late) >= 2 and max(b - a for a, b in itertools.pairwise(late)) < 4.0, (took, late)
    for i in range(3):
        agent_log = (out / "logs" / f"uav_agent_{i}.log").read_text()
        assert re.search(r"no assignment for round \d+; keeping the last one", agent_log), (took, agent_log)
    allocator_log = (out / "logs" / "exit_allocator.log").read_text()
    assert "leaving" not in allocator_log, allocator_log


@pytest.mark.system
def test_a_simulator_stopped_longer_than_partition_timeout_loses_nobody(tmp_path, ros_domain, paused_reference):
    """The simulator's process stopped for 5 s with partition_timeout_s 3 s: on waking it reads
    the commands that wait in its queue before it judges anyone silent (FleetNode.awake_time), so
    nobody is lost and the trajectories are the undisturbed run's.  (Judged on the wall clock, it
    declared lost every vehicle whose command it had not read yet.)"""
    ref, ref_s = paused_reference
    out = tmp_path / "m"
    t1 = time.monotonic()
    proc = _start([*PAUSED_MISSION, "--set", "partition_timeout_s=3.0", "--out", str(out)], tmp_path, ros_domain)
    pid = _child_pid(proc.pid, "fleet_sim")
    _wait_for_ticks(out, 3 * 25)
    rows = _pause(pid, out, 5.0)
    took = f"reference {ref_s:.1f} s, stopped mission {time.monotonic() - t1:.1f} s, stopped after {rows} rows"
    assert rows < 3 * 120, took
    _paused_outcome(out, ref, took, tmp_path, proc)


@pytest.mark.system
def test_a_killed_agent_is_declared_lost_at_once(tmp_path, ros_domain):
    """SIGKILL: run_fleet.py sees its child exit and says so; the simulator declares the vehicle
    lost within seconds (not after partition_timeout_s) and the others finish at their exits."""
    out = tmp_path / "m"
    proc = _start(["--n", "3", "--duration", "150", "--seed", "2", "--agents-per-process", "1", "--out", str(out)],
                  tmp_path, ros_domain)
    pid = _agent_pid(proc.pid, 2)
    _wait_for_ticks(out, 3 * 10)
    os.kill(pid, signal.SIGKILL)
    killed_at = time.time()
    proc.communicate(timeout=120)
    assert proc.returncode == 0
    s = json.loads((out / "summary.json").read_text())
    assert [x["vehicle"] for x in s["lost_vehicles"]] == [2]
    log = (out / "logs" / "fleet_sim.log").read_text()
    line = next(x for x in log.splitlines() if "uav_2: its agent's process exited (status 137)" in x)
    # Usually 0.02-0.09 s.  Fast DDS's shared-memory transport can hold the first push into the
    # dead process's port after it was found unhealthy for its health check (1 s by default):
    # 2 of 45 kills here took 1.0 s (one traced to run_fleet.py's publish), and one on CI 2.0 s.
    # Five seconds still tells the exit report from the 30 s silence.
    assert float(line.split("]")[1].strip(" [")) - killed_at < 5.0 < MissionParams().partition_timeout_s
    assert s["d_exit_m"][2] is None and max(s["d_exit_m"][i] for i in (0, 1)) < 1.5


@pytest.mark.system
def test_a_child_dead_at_start_up_stops_the_fleet_with_status_3(tmp_path, ros_domain):
    """An agent killed while the fleet starts: run_fleet.py stops the others and exits 3 within
    5 s (the interrupt's bound), with one line naming it and its exit status."""
    out = tmp_path / "m"
    proc = _start(["--n", "3", "--agents-per-process", "1", "--out", str(out)], tmp_path, ros_domain)
    pid = _agent_pid(proc.pid, 1)
    children = _children(proc.pid)
    os.kill(pid, signal.SIGKILL)
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=30)
    # usually 0.9-1.7 s; a node that dropped its SIGINT's KeyboardInterrupt while importing
    # (uav_msgs_py.early_signals) leaves only once its imports are done: 2.8 s once in 80
    assert time.monotonic() - t0 < 5.0
    assert proc.returncode == 3
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("run_fleet.py: error: uav_agent_1 exited with status 137 "
                                                   "during start-up"), err
    assert _alive(children) == []
