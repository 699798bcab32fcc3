"""Several ``uav_agent`` nodes in one process: ``python -m uav_agent.group --ids 0-7 --ros-args ...``.

Every vehicle keeps its own node (``uav_agent_<i>``), parameters, topics and MPC, exactly as
when it runs alone; the K nodes only share the process, one rclpy Context (so one DDS
participant instead of K: Fast DDS's localhost discovery reaches 32 participants, and each
costs memory) and one executor.  The mission parameters of ``--ros-args`` apply to every node
of the group; each node's ``vehicle_id`` comes from ``--ids``.  A node the group must drop (it
is declared lost, or one of its callbacks failed) leaves on its own and the others go on
(``uav_msgs_py.node_main.run_nodes``); the process's exit status is the first non-zero one.
"""
from __future__ import annotations

import sys

from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args

from fleet_cli.args import OneLineParser
from uav_msgs_py.node_main import run_nodes

from .node import UavAgent


def parse_ids(text: str) -> list[int]:
    """``3``, ``0-7`` or ``0,2,5-6`` -> sorted vehicle ids; ValueError otherwise."""
    ids: set[int] = set()
    for token in (t.strip() for t in text.split(",")):
        lo, _, hi = token.partition("-")
        try:
            span = range(int(lo), int(hi or lo) + 1)
        except ValueError:
            raise ValueError(f"--ids {text!r}: expected I, I-J or a comma-separated list of them") from None
        if not span or span.start < 0:
            raise ValueError(f"--ids {text!r}: expected ids 0 and up, I <= J")
        ids.update(span)
    return sorted(ids)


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
            nodes.append(UavAgent(i, parameter_overrides=[Parameter("vehicle_id", value=i)]))
            nodes[-1].process_agents = len(ids)
        return nodes
    return run_nodes(make, argv)


if __name__ == "__main__":
    raise SystemExit(main())
