"""Run a whole mission in one process: the real node classes on one executor.

Used by the integration tests and benchmark campaigns.  It differs from ``run_fleet.py``
only in deployment: the same nodes and topics, but one process, one ROS context and one
single-threaded executor, so the agents' solves are serialised instead of running on
separate processes (and cores), and messages still go through the middleware.
"""
from __future__ import annotations

import time
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from exit_allocator.node import ExitAllocator
from fleet_core.params import MissionParams
from uav_agent.node import UavAgent

from .node import FleetSim


def _overrides(p: MissionParams, extra: dict[str, Any]) -> list[Parameter]:
    values = p.to_dict()
    values.update(extra)
    return [Parameter(k, value=v) for k, v in values.items()]


class Fleet:
    """The nodes of one in-process mission, with what fault tests need to break them."""

    def __init__(self, p: MissionParams, ctx: Context, out_dir: str, wait_for_nodes: str = ""):
        self.p, self.ctx = p, ctx
        # not the EventsExecutor of the node processes: fault tests remove and destroy a node
        # mid-mission, and the EventsExecutor then still ran a callback it had queued for it
        # ("cannot use Destroyable because destruction was requested")
        self.executor = SingleThreadedExecutor(context=ctx)
        self.sim = FleetSim(context=ctx, parameter_overrides=_overrides(
            p, {"out_dir": out_dir, "wait_for_nodes": wait_for_nodes}))
        self.allocator: ExitAllocator | None = None
        self.allocators: list[ExitAllocator] = []
        self.start_allocator()
        self.agents = [UavAgent(i, context=ctx, parameter_overrides=_overrides(p, {"vehicle_id": i}))
                       for i in range(p.n_vehicles)]
        self.dead: list = []
        for n in [self.sim, *self.agents]:
            self.executor.add_node(n)

    @property
    def tick(self) -> int:
        return self.sim.world.tick

    def start_allocator(self) -> ExitAllocator:
        self.allocator = ExitAllocator(context=self.ctx, parameter_overrides=_overrides(self.p, {}))
        self.allocators.append(self.allocator)
        self.executor.add_node(self.allocator)
        return self.allocator

    def _kill(self, node) -> None:
        self.executor.remove_node(node)
        node.destroy_node()
        self.dead.append(node)

    def kill_agent(self, i: int) -> None:
        """What a killed agent process looks like to the others: it vanishes."""
        self._kill(self.agents[i])

    def kill_allocator(self) -> None:
        self._kill(self.allocator)
        self.allocator = None

    def live_nodes(self) -> list:
        return [n for n in [self.sim, *self.allocators, *self.agents] if n not in self.dead]


def run_inprocess(p: MissionParams, out_dir: str = "", domain_id: int | None = None,
                  wall_timeout_s: float = 600.0, inspect: Callable | None = None,
                  during: Callable | None = None, extra_nodes: Callable | None = None,
                  wait_for_nodes: str = "") -> dict:
    """Fly mission ``p``; returns the simulator's summary plus ``wall_s`` and solve times.

    ``during(fleet)`` is called after every executor spin (fault injection);
    ``extra_nodes(ctx)`` returns more nodes to spin alongside (a stranger on the domain);
    ``inspect(sim, allocator, agents)`` is called before the nodes are destroyed;
    ``wait_for_nodes`` names extra nodes the simulator waits for before tick 0 (a recorder).
    """
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    fleet = None
    extras = []
    try:
        fleet = Fleet(p, ctx, out_dir, wait_for_nodes)
        extras = list(extra_nodes(ctx)) if extra_nodes else []
        for n in extras:
            fleet.executor.add_node(n)
        sim, ex = fleet.sim, fleet.executor
        t0 = time.monotonic()
        while not sim.done:
            ex.spin_once(timeout_sec=0.05)
            if during is not None:
                during(fleet)
            if time.monotonic() - t0 > wall_timeout_s:
                sim._finish(interrupted=True)
                break
        wall = time.monotonic() - t0
        # let the agents and the allocator see the final status
        t1 = time.monotonic()
        alive = [a for a in fleet.agents if a not in fleet.dead]
        while not all(a.done for a in alive) and time.monotonic() - t1 < 2.0:
            ex.spin_once(timeout_sec=0.02)
        summary = sim.summary(interrupted=not sim.world.finished)
        summary["wall_s"] = wall
        summary["solve_ms"] = [t for a in fleet.agents for t in a.core.solve_ms]
        summary["solve_cpu_ms"] = [t for a in fleet.agents for t in a.core.solve_cpu_ms]
        summary["refined_ticks"] = sum(a.core.refined for a in fleet.agents)
        if inspect is not None:
            inspect(sim, fleet.allocator, fleet.agents)
        return summary
    finally:
        if fleet is not None:
            for n in fleet.live_nodes() + extras:
                n.destroy_node()
        rclpy.try_shutdown(context=ctx)
