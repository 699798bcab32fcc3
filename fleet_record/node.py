"""``fleet_recorder`` node: records a mission as a rosbag2 directory ``<out_dir>/bag`` (MCAP).

    python -m fleet_record.node --ros-args -p n_vehicles:=4 -p out_dir:=runs/demo ...

It records every topic the ROS graph shows under the fleet's names, with the type the graph
gives (:mod:`fleet_record.bag`), looking for new ones every 0.05 s until the mission runs
and every 0.5 s after.  Subscriptions are raw (the callback hands the CDR bytes to the
writer, no deserialisation) with QoS that matches the publishers: transient local where
every publisher is (the latched topics, so a recorder started late still gets the exits,
the map, the cost rows and the assignment), reliable otherwise.  It cannot hold the lockstep
fleet up: publishers keep their last messages for a slow reader and never wait for one, and
the fleet's start-up checks look for their own nodes by name, so this one cannot stand in
for them.  The simulator waits for it only when told to (``wait_for_nodes:=fleet_recorder``,
what ``run_fleet.py --record`` sets): then the bag starts at tick 0.  Timestamps are mission
(sim) time.

It leaves, like the agents, on the simulator's final status (ENDED or ABORTED), once nothing
has arrived for 0.2 s (at most 2 s later), or when the simulator stops ticking (exit code
4); the bag is closed in ``on_shutdown`` and, at the latest, ``destroy_node``, after taking
whatever already arrived, so an interrupted mission leaves a readable bag too.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a SIGINT while importing is not lost

# isort: split

import json
import time
from pathlib import Path

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rosbags.interfaces import Qos
from std_msgs.msg import Int32MultiArray

from fleet_cli.teardown import exit_now
from uav_msgs_py import codec, qos, topics
from uav_msgs_py.fleet_node import FleetNode
from uav_msgs_py.node_main import run_node
from uav_msgs_py.ros_params import declare_mission_params
from uav_msgs_py.types import message_class

from .bag import MissionBag, bag_qos, is_fleet_topic, reader_kind

NODE_NAME = topics.RECORDER_NODE
DISCOVER_EVERY_S = (0.05, 0.5)      # before the first /clock, after it
DRAIN_IDLE_S = 0.2
DRAIN_MAX_S = 2.0


def offered_profile(profile) -> Qos:
    """An rclpy QoSProfile (as a publisher's endpoint info reports it) in rosbag2's terms."""
    return bag_qos(int(profile.history), profile.depth, int(profile.reliability), int(profile.durability),
                   profile.deadline.nanoseconds, profile.lifespan.nanoseconds, int(profile.liveliness),
                   profile.liveliness_lease_duration.nanoseconds, profile.avoid_ros_namespace_conventions)


class FleetRecorder(FleetNode):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.p = declare_mission_params(self)
        out_dir = self.declare_parameter(
            "out_dir", "", ParameterDescriptor(description="mission output directory; the bag is written to "
                                               "<out_dir>/bag (an earlier bag there is replaced)",
                                               read_only=True)).value
        if not out_dir:
            raise ValueError("out_dir is required: the bag is written to <out_dir>/bag")
        self.bag = MissionBag(Path(out_dir) / "bag",
                              custom_data={"fleet.mission_params": json.dumps(self.p.to_dict(), sort_keys=True)})
        self.types: dict[str, str] = {}             # topic -> type, of every topic subscribed
        self.offered: dict[str, list[Qos]] = {}     # topic -> publishers' profiles when subscribed
        self.running = False                        # a /clock was recorded
        self._skipped: set[str] = set()
        self._end_at: float | None = None
        self._last_write = time.monotonic()
        self._last_discover = -1e9
        # the end of the mission, decoded and checked as every fleet node does (a typed
        # subscription of its own: the raw one only forwards bytes)
        self.create_subscription(Int32MultiArray, topics.STATUS, self._on_status, qos.RELIABLE)
        self.create_timer(0.05, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.watch_simulator(self.p.sim_timeout_s, self.p.startup_timeout_s)
        self.join_departures(self.p.n_vehicles)
        self.start_diagnostics(topics.RECORDER_NODE)
        self.get_logger().info(f"recording the fleet's topics into {self.bag.path}")

    def _discover(self) -> None:
        """Subscribe to the fleet topics on the graph that have publishers and no reader here."""
        self._last_discover = time.monotonic()
        for name, types in self.get_topic_names_and_types():
            if name in self.types or name in self._skipped or not is_fleet_topic(name, self.p.n_vehicles):
                continue
            offered = [offered_profile(e.qos_profile) for e in self.get_publishers_info_by_topic(name)]
            if not offered:
                continue                            # only readers so far: look again later
            msgtype, kind = types[0], reader_kind(offered)
            why = None
            if len(types) > 1:
                why = f"it carries several types {types}"
            elif kind is None:
                why = "a publisher offers best effort (every fleet topic is reliable)"
            elif not self.bag.knows(msgtype):
                why = f"{msgtype} is not a ROS 2 Jazzy type known to rosbags"
            else:
                try:
                    cls = message_class(msgtype)
                except (LookupError, ValueError):
                    why = f"no Python module for {msgtype}"
            if why is not None:
                self._skipped.add(name)
                self.get_logger().warning(f"not recording {name}: {why}")
                continue
            self.types[name] = msgtype
            self.offered[name] = offered
            self.create_subscription(cls, name, lambda data, name=name: self._on_raw(name, data),
                                     qos.LATCHED_READER if kind == "latched" else qos.RELIABLE, raw=True)
            self.get_logger().info(f"recording {name} ({msgtype}, {kind})")

    def _on_timer(self) -> None:
        now = time.monotonic()
        if now - self._last_discover >= DISCOVER_EVERY_S[self.running]:
            self._discover()
        if self._end_at is not None and not self.done and (
                now - max(self._end_at, self._last_write) >= DRAIN_IDLE_S or now - self._end_at >= DRAIN_MAX_S):
            self.done = True

    # -- recording -----------------------------------------------------------------------
    def _on_raw(self, name: str, data: bytes) -> None:
        if not self.bag.has_topic(name):
            self._open_topic(name)
        self.bag.write(name, data)
        self._last_write = time.monotonic()
        if name == topics.CLOCK:
            self.running = True

    def _open_topic(self, name: str) -> None:
        """Add the topic to the bag at its first message, with the profiles of the publishers
        there now (those seen when subscribing if none is listed any more)."""
        msgtype = self.types[name]
        infos = self.get_publishers_info_by_topic(name)
        expected = self.bag.type_hash(msgtype)
        for e in infos:
            got = str(e.topic_type_hash)
            if got not in ("INVALID", expected):
                self.get_logger().warning(f"{name}: {e.node_name} publishes {msgtype} with hash {got}, the bag "
                                          f"holds the Jazzy definition {expected}; readers may not decode it")
        self.bag.add_topic(name, msgtype, [offered_profile(e.qos_profile) for e in infos] or self.offered[name])

    # -- the end -------------------------------------------------------------------------
    def _on_status(self, msg: Int32MultiArray) -> None:
        got = self.follow_status(msg, self.p.n_vehicles, self.p.n_ticks)
        if got is None:
            return
        tick, phase, _ = got
        if phase != codec.RUNNING and self._end_at is None:
            self._end_at = time.monotonic()
            self.get_logger().info(f"mission {'ended' if phase == codec.ENDED else 'aborted'} at tick {tick}")

    def _drain(self) -> None:
        """Take what already arrived but was not handed to a callback yet (an in-process
        fleet's executor stops spinning once its own nodes are done), on a private executor."""
        if not self.context.ok():
            return
        ex = SingleThreadedExecutor(context=self.context)
        ex.add_node(self)                 # moves the node off the executor it was on (not spinning now)
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < DRAIN_MAX_S and \
                    time.monotonic() - max(t0, self._last_write) < DRAIN_IDLE_S:
                ex.spin_once(timeout_sec=0.02)
        finally:
            ex.remove_node(self)
            ex.shutdown(timeout_sec=0.1)

    def close(self) -> None:
        """Drain, then close the bag (idempotent); logs what was recorded."""
        if self.bag.closed:
            return
        try:
            self._drain()
        finally:
            self.bag.close()
        self.get_logger().info(f"bag closed: {sum(self.bag.counts.values())} messages on "
                               f"{len(self.bag.counts)} topics in {self.bag.path}")

    def on_shutdown(self, code: int) -> None:
        self.close()

    def destroy_node(self):
        self.close()
        return super().destroy_node()

    def on_departure(self, role: int, index: int, status: int) -> None:
        if role == codec.SIMULATOR and self._end_at is None:
            self._end_at = time.monotonic()      # drain what is in flight, then close the bag


def main(args=None) -> int:
    return run_node(lambda: FleetRecorder(), args)


if __name__ == "__main__":
    exit_now(main())
