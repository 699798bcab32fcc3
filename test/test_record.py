"""fleet_recorder: a mission recorded as a rosbag2 (MCAP) directory, read back with rosbags."""
import json
import math
import time

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from visualization_msgs.msg import MarkerArray

from fleet_core.params import MissionParams
from fleet_record.bag import (
    MissionBag,
    bag_qos,
    cdr_stamp_ns,
    is_fleet_topic,
    opens_with_stamp,
    reader_kind,
)
from fleet_sim.records import read_trajectories
from uav_msgs_py import topics
from uav_msgs_py.topics import RECORDER_NODE as NODE_NAME

TS = get_typestore(Stores.ROS2_JAZZY)
INF_NS = 2**63 - 1


def _odom(sec: int, nanosec: int, x: float, little_endian: bool = True) -> bytes:
    Odometry = TS.types["nav_msgs/msg/Odometry"]
    m = TS.types
    stamp = m["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    header = m["std_msgs/msg/Header"](stamp=stamp, frame_id="map")
    pose = m["geometry_msgs/msg/PoseWithCovariance"](
        pose=m["geometry_msgs/msg/Pose"](position=m["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
                                         orientation=m["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36))
    twist = m["geometry_msgs/msg/TwistWithCovariance"](
        twist=m["geometry_msgs/msg/Twist"](linear=m["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                           angular=m["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
        covariance=np.zeros(36))
    msg = Odometry(header=header, child_frame_id="uav_0/base_link", pose=pose, twist=twist)
    return bytes(TS.serialize_cdr(msg, "nav_msgs/msg/Odometry", little_endian=little_endian))


def _clock(sec: int, nanosec: int) -> bytes:
    m = TS.types
    msg = m["rosgraph_msgs/msg/Clock"](clock=m["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec))
    return bytes(TS.serialize_cdr(msg, "rosgraph_msgs/msg/Clock"))


def _floats(values) -> bytes:
    m = TS.types
    msg = m["std_msgs/msg/Float64MultiArray"](layout=m["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                                              data=np.asarray(values, dtype=np.float64))
    return bytes(TS.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray"))


# -- the pure parts ------------------------------------------------------------------------
@pytest.mark.unit
def test_stamps_are_read_from_the_serialised_bytes_in_either_byte_order():
    assert cdr_stamp_ns(_odom(12, 5, 1.0)) == 12_000_000_005
    assert cdr_stamp_ns(_odom(12, 5, 1.0, little_endian=False)) == 12_000_000_005
    assert cdr_stamp_ns(_clock(300, 0)) == 300_000_000_000
    with pytest.raises(ValueError):
        cdr_stamp_ns(b"\x00\x01\x00\x00\x07")
    assert opens_with_stamp(TS, "nav_msgs/msg/Odometry") and opens_with_stamp(TS, "rosgraph_msgs/msg/Clock")
    assert opens_with_stamp(TS, "nav_msgs/msg/OccupancyGrid")
    assert not opens_with_stamp(TS, "std_msgs/msg/Int32MultiArray")
    assert not opens_with_stamp(TS, "visualization_msgs/msg/MarkerArray")      # a sequence comes first


@pytest.mark.unit
def test_fleet_topic_names_and_qos_metadata():
    assert all(is_fleet_topic(name, 3) for name in [topics.CLOCK, topics.STATUS, topics.MAP, "/fleet/markers",
                                                    topics.odom(2), topics.exit_costs(0), "/uav_1/some_new_topic"])
    assert not any(is_fleet_topic(name, 3) for name in ["/uav_3/odom", "/rosout", "/parameter_events", "/uav_x/odom",
                                                        "/uav_1", "/tf"])
    latched = bag_qos(3, 0, 1, 1, INF_NS, INF_NS, 1, INF_NS, False)
    assert latched.durability == QosDurability.TRANSIENT_LOCAL and latched.reliability == QosReliability.RELIABLE
    assert tuple(latched.deadline) == (9223372036, 854775807)          # rosbag2's infinite duration
    assert tuple(bag_qos(1, 50, 1, 2, 1_500_000_000, 0, 1, 0, False).deadline) == (1, 500_000_000)
    volatile = bag_qos(3, 0, 1, 2, INF_NS, INF_NS, 1, INF_NS, False)
    best_effort = bag_qos(3, 0, 2, 2, INF_NS, INF_NS, 1, INF_NS, False)
    assert reader_kind([latched, latched]) == "latched"
    assert reader_kind([latched, volatile]) == "reliable"    # a transient-local reader would miss the volatile one
    assert reader_kind([best_effort]) is None and reader_kind([]) is None


@pytest.mark.unit
def test_a_bag_stores_messages_at_mission_time(tmp_path):
    path = tmp_path / "bag"
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "metadata.yaml").write_text("old")        # an earlier bag is replaced
    bag = MissionBag(path)
    q = [bag_qos(3, 0, 1, 2, INF_NS, INF_NS, 1, INF_NS, False)]
    for name, msgtype in (("/clock", "rosgraph_msgs/msg/Clock"), ("/uav_0/odom", "nav_msgs/msg/Odometry"),
                          ("/uav_0/grid_delta", "std_msgs/msg/Float64MultiArray")):
        bag.add_topic(name, msgtype, q)
    assert bag.write("/uav_0/grid_delta", _floats([0.0, 0.0])) == 0     # before any clock: t = 0
    assert bag.write("/clock", _clock(3, 0)) == 3 * 10**9
    assert bag.write("/uav_0/odom", _odom(4, 0, 2.5)) == 4 * 10**9       # its own stamp
    assert bag.write("/uav_0/grid_delta", _floats([0.0, 3.0])) == 3 * 10**9   # the latest clock
    with pytest.raises(KeyError):
        bag.add_topic("/fleet/x", "no_such_msgs/msg/Thing", q)
    bag.close()
    bag.close()
    with Reader(path) as r:
        got = [(c.topic, t) for c, t, _ in r.messages()]
        assert sorted(got, key=lambda g: (g[1], g[0])) == [("/uav_0/grid_delta", 0), ("/clock", 3 * 10**9),
                                                           ("/uav_0/grid_delta", 3 * 10**9),
                                                           ("/uav_0/odom", 4 * 10**9)]
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a rosbag2 directory"):
        MissionBag(tmp_path / "notes")
    assert (tmp_path / "notes" / "keep.txt").exists()


# -- the node on its own ----------------------------------------------------------------------
@pytest.mark.ros
def test_the_recorder_finds_new_topics_ignores_other_fleets_and_drains_on_close(ros_domain, tmp_path, spin_until):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from fleet_record.node import FleetRecorder
    from uav_msgs_py import qos
    from uav_msgs_py.fleet_node import NoQosEventsNode
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    other = None
    try:
        p = MissionParams(n_vehicles=1)
        rec = FleetRecorder(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in
                                                              {**p.to_dict(), "out_dir": str(tmp_path)}.items()])
        other = NoQosEventsNode("stand_in", context=ctx)
        clock = other.create_publisher(Clock, topics.CLOCK, qos.CLOCK)
        markers = other.create_publisher(MarkerArray, "/fleet/markers", qos.RELIABLE)   # a topic added later
        stranger = other.create_publisher(Odometry, "/uav_1/odom", qos.RELIABLE)        # not this fleet's
        odom = other.create_publisher(Odometry, topics.odom(0), qos.RELIABLE)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(rec)
        assert spin_until(ex, lambda: {topics.CLOCK, "/fleet/markers", topics.odom(0)} <= set(rec.types)), "timed out"
        assert spin_until(ex, lambda: clock.get_subscription_count() == 1 and markers.get_subscription_count() == 1
                          and odom.get_subscription_count() == 1), "timed out"
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:
            ex.spin_once(timeout_sec=0.02)
        assert stranger.get_subscription_count() == 0
        # published, delivered, never spun: closing still takes them
        for k in range(5):
            clock.publish(Clock(clock=Time(sec=k)))
        markers.publish(MarkerArray())
        time.sleep(0.3)
        rec.destroy_node()
    finally:
        if other is not None:
            other.destroy_node()
        rclpy.try_shutdown(context=ctx)
    with Reader(tmp_path / "bag") as r:
        got = [(c.topic, t) for c, t, _ in r.messages()]
    assert sorted(t for name, t in got if name == "/clock") == [k * 10**9 for k in range(5)]
    assert [name for name, _ in got].count("/fleet/markers") == 1 and len(got) == 6


# -- a recorded mission --------------------------------------------------------------------
@pytest.mark.ros
def test_a_recorded_mission_reads_back_as_flown(ros_domain, tmp_path, run_inprocess):
    from rclpy.parameter import Parameter

    from fleet_record.node import FleetRecorder
    p = MissionParams(config="C", n_vehicles=2, duration_s=20.0, seed=2)
    overrides = [Parameter(k, value=v) for k, v in {**p.to_dict(), "out_dir": str(tmp_path)}.items()]
    made = []

    def recorder(ctx):
        made.append(FleetRecorder(context=ctx, parameter_overrides=overrides))
        return made

    seen = {}

    def grab(sim, alloc, agents):       # what the mission published, as the graph shows it
        seen["published"] = {name: {str(e.topic_type_hash) for e in sim.get_publishers_info_by_topic(name)}
                             for name, _ in sim.get_topic_names_and_types()
                             if is_fleet_topic(name, p.n_vehicles) and sim.count_publishers(name) > 0}

    s = run_inprocess(p, out_dir=str(tmp_path), domain_id=ros_domain, extra_nodes=recorder, inspect=grab,
                      wait_for_nodes=NODE_NAME)
    assert s["ticks"] == p.n_ticks and not s["interrupted"]
    assert made[0].bag.closed                       # closed by destroy_node, drained first
    bag = tmp_path / "bag"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["version"] == 9
    assert meta["relative_file_paths"] == ["bag.mcap"] and (bag / "bag.mcap").stat().st_size > 10_000
    cols = read_trajectories(tmp_path / "trajectories.csv")
    summary = json.loads((tmp_path / "summary.json").read_text())
    n, ticks = p.n_vehicles, p.n_ticks
    odom: dict[int, list] = {i: [] for i in range(n)}
    assignments, stamps_ok = [], True
    with Reader(bag) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        for conn, t, raw in r.messages():
            msg = TS.deserialize_cdr(raw, conn.msgtype)
            if hasattr(msg, "header"):
                stamps_ok &= t == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if conn.msgtype == "nav_msgs/msg/Odometry":
                i = int(conn.topic.split("/")[1].split("_")[1])
                odom[i].append((t / 1e9, msg.pose.pose.position.x, msg.pose.pose.position.y))
            elif conn.topic == topics.ASSIGNMENT:
                assignments.append((t, [int(v) for v in msg.data]))
        defs = {c.topic: c.msgdef.data for c in r.connections}
    assert stamps_ok
    # every fleet topic, and per tick what the simulator and the agents published (nobody left
    # during the mission: /fleet/departures has writers but carried nothing)
    assert set(counts) == set(seen["published"]) - {topics.DEPARTURES}
    rows_per_vehicle = [int(np.sum(cols["vehicle"] == i)) for i in range(n)]
    assert rows_per_vehicle == [ticks + 1] * n
    want = {topics.CLOCK: ticks + 1, topics.STATUS: ticks + 1, topics.EXITS: 1, topics.ASSIGNMENT: 1,
            topics.INITIAL_STATES: 1, topics.SIMULATOR: 1, topics.MAP: 1 + math.ceil(ticks / 10),
            topics.COOP: n * ticks}
    for i in range(n):
        want |= {topics.odom(i): rows_per_vehicle[i], topics.exit_costs(i): 1}
        # the agent's own topics (command, plan): one per tick it solved
        want |= {name: ticks for name in counts if name.startswith(f"/uav_{i}/") and name not in want}
    assert counts == want and counts[topics.cmd_accel(0)] == ticks and len(counts) >= 7 + 3 * n
    assert meta["message_count"] == sum(want.values())
    # the odometry of every tick is the simulator's record of it
    for i in range(n):
        sel = cols["vehicle"] == i
        rec = np.array(sorted(odom[i]))
        np.testing.assert_array_equal(rec[:, 0], cols["t"][sel])
        np.testing.assert_allclose(rec[:, 1], cols["x"][sel], rtol=0, atol=1e-9)
        np.testing.assert_allclose(rec[:, 2], cols["y"][sel], rtol=0, atol=1e-9)
    assert max(assignments)[1][1:] == summary["final_assignment"]
    # enough for ros2 bag and Foxglove: definitions, and QoS for latched replay
    assert "MSG: std_msgs/Header" in defs[topics.odom(0)]
    qos_of = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
              for t in meta["topics_with_message_count"]}
    assert {q["durability"] for q in qos_of[topics.MAP]} == {"transient_local"}
    assert {q["durability"] for q in qos_of[topics.exit_costs(1)]} == {"transient_local"}
    assert {q["durability"] for q in qos_of[topics.odom(0)]} == {"volatile"}
    assert all(q["reliability"] == "reliable" for qs in qos_of.values() for q in qs)
    # the definitions stored are those the publishers used (same type description hash)
    assert {t["topic_metadata"]["name"]: {t["topic_metadata"]["type_description_hash"]}
            for t in meta["topics_with_message_count"]} == \
        {k: v for k, v in seen["published"].items() if k != topics.DEPARTURES}
    assert meta["duration"]["nanoseconds"] == ticks * 10**9 and meta["starting_time"]["nanoseconds_since_epoch"] == 0
    # recording changes nothing in the mission
    run_inprocess(p, out_dir=str(tmp_path / "unrecorded"), domain_id=ros_domain)
    assert (tmp_path / "unrecorded" / "trajectories.csv").read_text() == (tmp_path / "trajectories.csv").read_text()
