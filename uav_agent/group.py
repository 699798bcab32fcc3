"""Several ``uav_agent`` nodes in one process: ``python -m uav_agent.group --ids 0-7 --ros-args ...``.

Every vehicle keeps its own node (``uav_agent_<i>``), parameters, topics and MPC, exactly as
when it runs alone; the K nodes only share the process, one rclpy Context (so one DDS
participant instead of K: Fast DDS's localhost discovery reaches 32 participants, and each
costs memory) and one executor.  The mission parameters of ``--ros-args`` apply to every node
of the group; each node's ``vehicle_id`` comes from ``--ids``.  A node the group must drop (it
is declared lost, or one of its callbacks failed) leaves on its own and the others go on
(``uav_msgs_py.node_main.run_nodes``); the process's exit status is the first non-zero one.

The group reads ``/fleet/coop_update`` and ``/fleet/status`` once for all its agents
(:class:`SharedReaders`): every agent needs every peer's update each tick (its predicted path
and map delta) and the simulator's status, and with subscriptions of its own each agent took
each of the n - 1 updates and the status through the middleware, K times a process.  One
subscription a topic, one decode, K buffered copies: the agents see exactly the same data
(their maps stay equal to the ground truth everywhere), and with K growing with n (the
automatic ``--agents-per-process``) the middleware work per vehicle stays about constant.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a SIGINT while importing is not lost

# isort: split

import sys
import traceback

from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from fleet_cli.args import OneLineParser, parse_ids
from fleet_cli.teardown import exit_now
from uav_msgs_py import codec, qos, topics
from uav_msgs_py.fleet_node import NoQosEventsNode
from uav_msgs_py.node_main import run_nodes

from .node import UavAgent


class SharedReaders:
    """The process's one reader of ``/fleet/coop_update`` and of ``/fleet/status``, handing each
    message to every agent.

    The subscriptions belong to the group's first node (so the graph shows a fleet agent
    reading the topics; ``FleetNode.group_readers`` credits the others of the same participant)
    but are not bound to that node's life: they go on when that node is dropped.  An agent whose
    handling of a message fails is dropped alone (``FleetNode._guarded``)."""

    def __init__(self, agents: list[UavAgent]):
        self.agents = agents
        host = agents[0]
        p = host.p
        self._n = p.n_vehicles
        self._decode_args = (p.n_vehicles, p.hp_steps + 1, host.core.grid.n_cells)
        # not the host node's guarded create_subscription, which would fall silent with the host
        self.subs = [
            NoQosEventsNode.create_subscription(host, Float64MultiArray, topics.COOP, self._on_update,
                                                qos.fleet_reliable(p.n_vehicles), raw=True),
            NoQosEventsNode.create_subscription(host, Int32MultiArray, topics.STATUS, self._on_status,
                                                qos.RELIABLE, raw=True)]
        self._take = [a._guarded(a.take_updates) for a in agents]
        self._solve = [a._guarded(a._try_solve) for a in agents]
        self._take_status = [a._guarded(a.take_status) for a in agents]

    def _decode(self, msg):
        return self.agents[0].decode("update", "cooperation update", codec.decode_coop_update,
                                     msg, *self._decode_args)

    def _on_update(self, msg) -> None:
        """A tick's updates arrive together: decode them all, hand the lot to each agent (one call
        an agent, not one an update: at n = 64 a group of 32 made 2048 calls a tick), then let
        every agent try its tick."""
        burst: list = []

        def one(m) -> None:
            got = self._decode(m)
            if got is not None:
                burst.append(got)
        try:
            one(msg)
            self.agents[0].drain(self.subs[0], one)
        except Exception:                     # noqa: BLE001 - the reader serves the whole group
            self.agents[0].get_logger().error("cooperation update not handled:\n" + traceback.format_exc())
        if burst:
            for take in self._take:
                take(burst)
        for solve in self._solve:
            solve()

    def _on_status(self, msg) -> None:
        try:
            got = self.agents[0].decode("status", "status", codec.decode_status, msg, self._n)
        except Exception:                     # noqa: BLE001 - the reader serves the whole group
            self.agents[0].get_logger().error("status not handled:\n" + traceback.format_exc())
            return
        if got is not None:
            for take in self._take_status:
                take(got)


def main(args=None) -> int:
    argv = sys.argv if args is None else args
    ap = OneLineParser(prog="uav_agent.group", description=__doc__.split("\n\n")[0])
    ap.add_argument("--ids", required=True, help="the vehicles of this process: I, I-J or a comma-separated list")
    try:
        ids = parse_ids(ap.parse_args(remove_ros_args(argv)[1:]).ids)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # vehicle_id given explicitly: it wins over a parameter file's /** section
    def make() -> list[UavAgent]:
        nodes = []
        for i in ids:
            nodes.append(UavAgent(i, shared_readers=len(ids) > 1,
                                  parameter_overrides=[Parameter("vehicle_id", value=i)]))
            nodes[-1].process_agents = len(ids)
        if len(nodes) > 1:
            nodes[0].shared_readers = SharedReaders(nodes)          # kept alive with the nodes
        return nodes
    return run_nodes(make, argv)


if __name__ == "__main__":
    exit_now(main())
