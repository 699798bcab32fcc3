"""``exit_allocator`` node: collects the agents' eq. 10 rows, assigns, broadcasts (latched).

Round r (``MissionParams.is_round``: tick 0, and every ``realloc_period_s`` in
configuration D) is the tick at which the agents computed their rows.  Once a row from every
live vehicle is in, the allocator solves ``R' = R + S`` (eq. 11; S needs each vehicle's
position at tick r, which its row carries), keeps the current assignment unless the new one
is better by the hysteresis margin (:func:`exit_allocator.assignment.reallocate`), and
publishes the result on the latched ``/fleet/assignment`` stamped with the round.  An allocator
(re)started during a mission decides from the first round at or after the first tick it hears,
never one an earlier allocator had to decide (whose rows, latched, it still receives).  It
publishes once per round, so every node knows round r is decided; the content changes only
when the assignment does.  Vehicles the simulator reports lost are dropped and their exits
freed at the next round.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a SIGINT while importing is not lost

# isort: split

import json
import time
from pathlib import Path

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from fleet_cli.teardown import exit_now
from fleet_core.capacity import within_capacity
from fleet_core.metrics import distance_matrix
from uav_msgs_py import codec, qos, topics
from uav_msgs_py.fleet_node import FleetNode
from uav_msgs_py.node_main import run_node
from uav_msgs_py.ros_params import declare_mission_params

from .assignment import reallocate


class ExitAllocator(FleetNode):
    def __init__(self, **kwargs):
        super().__init__(topics.ALLOCATOR_NODE, **kwargs)
        self.p = declare_mission_params(self)
        self.out_dir = self.declare_parameter(
            "out_dir", "", ParameterDescriptor(description="directory for exit_allocator.json: the rounds "
                                               "decided and the process's CPU ('' writes nothing)",
                                               read_only=True)).value
        n = self.p.n_vehicles
        self.n_exits = self.p.exits_count
        self.exits: np.ndarray | None = None
        self.capacities: np.ndarray | None = None
        self.live: set[int] = set(range(n))
        # round -> vehicle -> (position (x, y) at the round's tick, eq. 10 row), from its cost row
        self.rows: dict[int, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
        self.current: np.ndarray | None = None
        self.last_round = -1
        # the first of the simulator's ticks this allocator believed: rounds before it were the
        # business of an allocator before this one (the agents hold its answer), and a row of
        # such a round, latched, reaches a restarted allocator all the same
        self.joined_tick: int | None = None
        self.decided: list[dict] = []          # each round decided, for exit_allocator.json
        self.pub = self.create_publisher(Int32MultiArray, topics.ASSIGNMENT, qos.LATCHED)
        self.create_subscription(Float64MultiArray, topics.EXITS, self._on_exits, qos.LATCHED_READER)
        # the per-tick topics travel as serialized bytes (uav_msgs_py.cdr: no message objects)
        self.create_subscription(Int32MultiArray, topics.STATUS, self._on_status, qos.RELIABLE, raw=True)
        for i in range(n):
            self.create_subscription(Float64MultiArray, topics.exit_costs(i), self._on_row, qos.LATCHED_READER)
        self.watch_simulator(self.p.sim_timeout_s, self.p.startup_timeout_s)
        self.join_departures(n, me=(codec.ALLOCATOR, 0))
        self.start_diagnostics(topics.ALLOCATOR_NODE)
        self.log_start(f"{n} vehicles, {self.n_exits} exits ({self.p.allocation_method}); waiting for round 0's "
                       f"cost rows")

    # -- inputs --------------------------------------------------------------------------
    def _on_exits(self, msg: Float64MultiArray) -> None:
        got = self.decode("exits", "exits", codec.decode_exits, msg, self.n_exits)
        if got is None:
            return
        exits, caps = got
        held = None if self.exits is None else (self.exits, self.capacities)
        if not self.unchanged("exitschanged", "exits", held, (exits, caps)):
            return
        self.exits, self.capacities = exits, caps
        self._try_solve()

    def _on_status(self, msg: bytes) -> None:
        got = self.follow_status(msg, self.p.n_vehicles, self.p.n_ticks)
        if got is None:
            return
        tick, phase, live = got
        first = self.joined_tick is None
        if first:
            self.joined_tick = tick
        if phase != codec.RUNNING:
            self.done = True
            return
        if set(live) != self.live:
            self.get_logger().info(f"tick {tick}: live vehicles now {sorted(live)}")
            self.live = set(live)
            self._free_lost_exits()
            self._try_solve()
        elif first:                       # rows that came before it can be decided now
            self._try_solve()

    def _on_row(self, msg: Float64MultiArray) -> None:
        got = self.decode("row", "cost row", codec.decode_cost_row, msg, self.p.n_vehicles, self.n_exits)
        if got is None:
            return
        vehicle, rnd, position, row = got
        if not self.p.is_round(rnd):
            self.warn("row", f"dropped cost row of uav_{vehicle}: {rnd} is not an allocation round")
            return
        if vehicle not in self.live or rnd <= self.last_round:
            return
        if rnd > self.last_tick + max(self.p.round_ticks, 1):
            self.warn("rowfuture", f"dropped cost row of uav_{vehicle} for round {rnd}: beyond tick "
                      f"{self.last_tick}")
            return
        self.rows.setdefault(rnd, {})[vehicle] = (position, row)
        self._try_solve()

    def _free_lost_exits(self) -> None:
        """A lost vehicle's exit is freed at once: the current assignment is republished (same
        round) with -1 for it, and the next round assigns among the survivors."""
        if self.current is None or self.last_round < 0:
            return
        freed = [i for i in range(self.p.n_vehicles) if i not in self.live and self.current[i] >= 0]
        if freed:
            self.current = self.current.copy()
            self.current[freed] = -1
            self.pub.publish(codec.encode_assignment(self.last_round, self.current))
            self.get_logger().info(f"exits of lost {['uav_%d' % i for i in freed]} freed: {self.current.tolist()}")

    # -- rounds --------------------------------------------------------------------------
    def _try_solve(self) -> None:
        if self.capacities is None or self.joined_tick is None:
            return
        for rnd in sorted(self.rows):
            if rnd < self.joined_tick:
                continue
            if not self.live.issubset(self.rows[rnd]):
                continue
            self._solve_round(rnd, sorted(self.live))

    def _solve_round(self, rnd: int, ids: list[int]) -> None:
        p = self.p
        solve_ms = 0.0
        n = p.n_vehicles
        rows = np.array([self.rows[rnd][i][1] for i in ids])
        if self.p.fixed_assignment:
            chosen = np.array(ids) % self.n_exits
        else:
            remaining = p.duration_s - rnd * p.dt_s
            if rnd > 0:
                pos = np.array([self.rows[rnd][i][0] for i in ids])
                dist = distance_matrix(pos, self.exits)
            else:
                dist = np.zeros_like(rows)               # no reachability question at the start
            current = None if self.current is None else self.current[ids]
            if current is not None and np.any(current < 0):
                current = None
            t0 = time.perf_counter()
            try:
                chosen, _ = reallocate(rows, dist, remaining, current, self.capacities, p.v_opt, p.v_max,
                                       p.f_safe, p.t_margin_s, p.realloc_hysteresis, p.allocation_method,
                                       p.realloc_comfortable_only)
                solve_ms = 1000.0 * (time.perf_counter() - t0)
            except ValueError as exc:
                self.get_logger().error(f"round {rnd}: {exc}")
                return
        exit_of = np.full(n, -1, dtype=np.int64)
        exit_of[ids] = chosen
        if not within_capacity(exit_of, self.capacities):   # never broadcast an over-capacity assignment
            self.get_logger().error(f"round {rnd}: assignment {exit_of.tolist()} exceeds a capacity; "
                                    f"keeping the current one")
            exit_of = self.current if self.current is not None else exit_of
        changed = self.current is None or not np.array_equal(exit_of, self.current)
        if changed:
            self.get_logger().info(f"round {rnd}: assignment {exit_of.tolist()}")
        self.current = exit_of
        self.decided.append({"round": rnd, "vehicles": ids, "assignment": exit_of.tolist(), "changed": changed,
                             "solve_ms": solve_ms})
        self.last_round = rnd
        self.pub.publish(codec.encode_assignment(rnd, exit_of))
        self.rows = {r: v for r, v in self.rows.items() if r > rnd}

    def on_departure(self, role: int, index: int, status: int) -> None:
        if role == codec.SIMULATOR and not self.done:
            self.get_logger().error(f"the simulator's process exited (status {status}): leaving")
            self.exit_code, self.done = (0 if status == 0 else 4), True

    def diagnostic_values(self) -> dict:
        return {"last_round": self.last_round, "live": len(self.live)}

    def stats(self) -> dict:
        return {"rounds": self.decided, "loop_cpu": self.loop_cpu()}

    def on_shutdown(self, code: int) -> None:
        self.announce_departure(code)
        if self.out_dir:
            out = Path(self.out_dir)
            out.mkdir(parents=True, exist_ok=True)
            (out / "exit_allocator.json").write_text(json.dumps(self.stats()))


def main(args=None) -> int:
    return run_node(lambda: ExitAllocator(), args)


if __name__ == "__main__":
    exit_now(main())
