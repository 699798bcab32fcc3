"""``exit_allocator`` node: collects the agents' eq. 10 rows, assigns, broadcasts (latched).

Round r is the tick at which the agents computed their rows.  The allocator waits for a
row from every live vehicle for that round, solves the assignment and publishes it on the
latched ``/fleet/assignment`` before the first move, and again whenever it changes.
Vehicles the simulator reports lost are dropped and their exits freed.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from uav_msgs_py import codec, qos, topics
from uav_msgs_py.node_main import run_node
from uav_msgs_py.ros_params import declare_mission_params

from .assignment import assign


class ExitAllocator(Node):
    def __init__(self, **kwargs):
        super().__init__(topics.ALLOCATOR_NODE, **kwargs)
        self.p = declare_mission_params(self)
        self.done = False
        self.exit_code = 0
        n = self.p.n_vehicles
        self.n_exits = self.p.exits_count
        self.capacities: np.ndarray | None = None
        self.live: set[int] = set(range(n))
        self.rows: dict[int, dict[int, np.ndarray]] = {}     # round -> vehicle -> row
        self.current: np.ndarray | None = None
        self.rounds_solved: list[int] = []
        self._warned: dict[str, float] = {}
        self.pub = self.create_publisher(Int32MultiArray, topics.ASSIGNMENT, qos.LATCHED)
        self.create_subscription(Float64MultiArray, topics.EXITS, self._on_exits, qos.LATCHED)
        self.create_subscription(Int32MultiArray, topics.STATUS, self._on_status, qos.RELIABLE)
        self.row_subs = [self.create_subscription(Float64MultiArray, topics.exit_costs(i), self._on_row,
                                                  qos.LATCHED) for i in range(n)]

    def _warn(self, key: str, text: str, every_s: float = 2.0) -> None:
        now = time.monotonic()
        if now - self._warned.get(key, -1e9) >= every_s:
            self._warned[key] = now
            self.get_logger().warning(text)

    def _on_exits(self, msg: Float64MultiArray) -> None:
        try:
            exits, caps = codec.decode_exits(msg)
        except codec.MessageError as exc:
            self._warn("exits", f"dropped exits: {exc}")
            return
        if len(exits) != self.n_exits:
            self._warn("exits", f"dropped exits: {len(exits)} exits, expected {self.n_exits}")
            return
        self.capacities = caps
        self._try_solve()

    def _on_status(self, msg: Int32MultiArray) -> None:
        try:
            tick, phase, live = codec.decode_status(msg, self.p.n_vehicles)
        except codec.MessageError as exc:
            self._warn("status", f"dropped status: {exc}")
            return
        if phase != codec.RUNNING:
            self.done = True
            return
        if set(live) != self.live:
            self.live = set(live)
            self._try_solve()

    def _on_row(self, msg: Float64MultiArray) -> None:
        try:
            vehicle, rnd, row = codec.decode_cost_row(msg, self.p.n_vehicles, self.n_exits)
        except codec.MessageError as exc:
            self._warn("row", f"dropped cost row: {exc}")
            return
        if vehicle not in self.live or (self.rounds_solved and rnd <= self.rounds_solved[-1]):
            return
        self.rows.setdefault(rnd, {})[vehicle] = row
        self._try_solve()

    def _try_solve(self) -> None:
        if self.capacities is None:
            return
        for rnd in sorted(self.rows):
            got = self.rows[rnd]
            if not self.live.issubset(got):
                continue
            ids = sorted(self.live)
            exit_of = np.full(self.p.n_vehicles, -1, dtype=np.int64)
            try:
                if self.p.fixed_assignment:
                    exit_of[ids] = np.array(ids) % self.n_exits
                else:
                    exit_of[ids] = assign(np.array([got[i] for i in ids]), self.capacities)
            except ValueError as exc:
                self.get_logger().error(f"round {rnd}: {exc}")
                return
            self.rounds_solved.append(rnd)
            self.rows = {r: v for r, v in self.rows.items() if r > rnd}
            if self.current is None or not np.array_equal(exit_of, self.current):
                self.current = exit_of
                self.pub.publish(codec.encode_assignment(rnd, exit_of))
                self.get_logger().info(f"round {rnd}: assignment {exit_of.tolist()}")

    def on_shutdown(self, code: int) -> None:
        pass


def main(args=None) -> int:
    return run_node(lambda: ExitAllocator(), args)


if __name__ == "__main__":
    raise SystemExit(main())
