"""``fleet_viz`` node: the fleet as RViz markers on ``/fleet/markers``.

Listens to what the fleet already publishes (every vehicle's odometry and predicted path, the
exits, the assignment, the status) and publishes one ``visualization_msgs/MarkerArray`` per
tick, in frame ``map``, every marker stamped with the tick's sim time (the odometry's stamp).
What is drawn, where and in which colour is decided by :mod:`fleet_viz.markers`; this node only
decodes messages into it and copies its records into messages.

    python -m fleet_viz.node --ros-args -p n_vehicles:=4 ...   (every mission parameter)

It never holds the mission up: nobody waits for it, and the fleet's start-up checks look for
their own nodes by name, so its subscriptions cannot stand in for theirs.  Started after
tick 0 it draws from the ticks it sees.  It leaves when the
mission ends (after its last tick's markers are delivered) or when the simulator falls silent.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a SIGINT while importing is not lost

# isort: split

import time

from geometry_msgs.msg import Point
from nav_msgs.msg import Odometry, Path as PathMsg
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from std_msgs.msg import ColorRGBA, Float64MultiArray, Int32MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from fleet_cli.teardown import exit_now
from uav_msgs_py import codec, qos, topics
from uav_msgs_py.fleet_node import FleetNode
from uav_msgs_py.node_main import run_node
from uav_msgs_py.ros_params import declare_mission_params

from . import markers as mk

VIZ_NODE = topics.VIZ_NODE
_TYPES = {mk.ARROW: Marker.ARROW, mk.LINE_STRIP: Marker.LINE_STRIP, mk.CYLINDER: Marker.CYLINDER,
          mk.TEXT: Marker.TEXT_VIEW_FACING}


def to_marker(spec: mk.MarkerSpec, stamp) -> Marker:
    """A Marker message from a :class:`fleet_viz.markers.MarkerSpec`."""
    m = Marker()
    m.header.frame_id = topics.MAP_FRAME
    m.header.stamp = stamp
    m.ns, m.id = spec.ns, int(spec.id)
    if spec.action == mk.DELETE:
        m.action = Marker.DELETE
        return m
    m.action = Marker.ADD
    m.type = _TYPES[spec.kind]
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in spec.position)
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in spec.orientation)
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in spec.scale)
    m.color = ColorRGBA(r=float(spec.rgba[0]), g=float(spec.rgba[1]), b=float(spec.rgba[2]),
                        a=float(spec.rgba[3]))
    if spec.points is not None:
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in spec.points]
    m.text = spec.text
    return m


class FleetViz(FleetNode):
    def __init__(self, **kwargs):
        super().__init__(VIZ_NODE, **kwargs)
        self.p = declare_mission_params(self)
        p = self.p
        # a late plan or assignment is waited for as long as an agent waits for a peer's data
        self.feed = mk.FrameAssembler(p.n_vehicles, p.hp_steps, p.round_of, p.peer_timeout_s)
        self.published_ticks: list[int] = []
        self.pub = self.create_publisher(MarkerArray, topics.MARKERS, qos.RELIABLE)
        # latched topics: no one counts their subscribers, and a late joiner gets the latest
        self.create_subscription(Float64MultiArray, topics.EXITS, self._on_exits, qos.LATCHED_READER)
        self.create_subscription(Int32MultiArray, topics.ASSIGNMENT, self._on_assignment, qos.LATCHED_READER)
        self._heard_status = False
        for i in range(p.n_vehicles):
            self.create_subscription(Odometry, topics.odom(i), lambda m, i=i: self._on_odom(i, m), qos.RELIABLE)
            self.create_subscription(PathMsg, topics.predicted_path(i), lambda m, i=i: self._on_path(i, m),
                                     qos.RELIABLE)
        self.create_subscription(Int32MultiArray, topics.STATUS, self._on_status, qos.RELIABLE)
        self.timer = self.create_timer(0.05, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.watch_simulator(p.sim_timeout_s, p.startup_timeout_s)
        self.join_departures(p.n_vehicles)
        self.start_diagnostics(topics.VIZ_NODE)

    # -- inputs -----------------------------------------------------------------------------
    def _legal(self, tick: int) -> bool:
        """Odometry and plans can only be of the ticks the simulator has reached (odometry
        of tick k comes just before its status) and not past the mission's end; before the
        first status (a viewer joining a running mission) any tick of the mission."""
        upper = self.feed.max_status_tick + 1 if self._heard_status else self.p.n_ticks
        return 0 <= tick <= min(upper, self.p.n_ticks)

    def _on_exits(self, msg: Float64MultiArray) -> None:
        got = self.decode("exits", "exits", codec.decode_exits, msg, self.p.exits_count)
        if got is None:
            return
        exits, caps = got
        self.feed.set_exits(exits, caps)
        self._flush()

    def _on_assignment(self, msg: Int32MultiArray) -> None:
        # any round of the mission: a viewer joining late gets the latest one, from the past
        got = self.accept_assignment(msg, self.p, self.p.n_ticks)
        if got is None:
            return
        rnd, exit_of = got
        self.feed.add_assignment(rnd, exit_of)
        self._flush()

    def _on_odom(self, vehicle: int, msg: Odometry) -> None:
        got = self.decode(f"odom{vehicle}", f"odometry of uav_{vehicle}", codec.decode_odom, msg, vehicle,
                          self.p.dt_s)
        if got is None:
            return
        tick, state = got
        if not self._legal(tick):
            self.warn(f"odomtick{vehicle}", f"dropped odometry of uav_{vehicle} for tick {tick}")
            return
        self.feed.add_odom(vehicle, tick, state)
        self._flush()

    def _on_path(self, vehicle: int, msg: PathMsg) -> None:
        got = self.decode(f"path{vehicle}", f"path of uav_{vehicle}", codec.decode_path, msg, self.p.dt_s,
                          self.p.hp_steps + 1)
        if got is None:
            return
        tick, xy = got
        if not self._legal(tick):
            self.warn(f"pathtick{vehicle}", f"dropped path of uav_{vehicle} for tick {tick}")
            return
        self.feed.add_plan(vehicle, tick, xy)
        self._flush()

    def _on_status(self, msg: Int32MultiArray) -> None:
        got = self.decode("status", "status", codec.decode_status, msg, self.p.n_vehicles)
        if got is None:
            return
        tick, phase, live = got
        # the simulator's status comes tick after tick (the final one may repeat a tick)
        last = self.feed.max_status_tick
        legal = 0 <= tick <= self.p.n_ticks if not self._heard_status else last <= tick <= last + 1
        if not legal:
            self.warn("statustick", f"dropped status for tick {tick} after tick {last}")
            return
        self.heard_tick(tick)
        self._heard_status = True
        self.feed.add_status(tick, phase == codec.RUNNING, live, time.monotonic())
        self._flush()

    # -- output -----------------------------------------------------------------------------
    def _flush(self) -> None:
        if self.done:
            return
        for frame in self.feed.due(time.monotonic()):
            stamp = codec.tick_to_stamp(frame.tick, self.p.dt_s)
            specs = mk.fleet_markers(frame, self.p.d_danger, self.p.exit_ball_radius_m)
            self.pub.publish(MarkerArray(markers=[to_marker(s, stamp) for s in specs]))
            self.published_ticks.append(frame.tick)
        if self.feed.over(time.monotonic()):
            self.pub.wait_for_all_acked(Duration(seconds=1.0))
            self.get_logger().info(f"mission over: markers of {len(self.published_ticks)} ticks published")
            self.done = True

    def _on_timer(self) -> None:
        self._flush()          # what only time can release: a tick waiting for a late plan

    def on_departure(self, role: int, index: int, status: int) -> None:
        if role == codec.SIMULATOR:
            self.done = True


def main(args=None) -> int:
    return run_node(lambda: FleetViz(), args)


if __name__ == "__main__":
    exit_now(main())
