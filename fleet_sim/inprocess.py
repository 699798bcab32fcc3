"""Run a whole mission in one process: the real node classes on one executor.

Used by the integration tests and benchmark campaigns.  It differs from ``run_fleet.py``
only in deployment: the same nodes and topics, but one process, one ROS context and one
single-threaded executor, so the agents' solves are serialised instead of running on
separate processes (and cores), and messages still go through the middleware.
"""
from __future__ import annotations

import time
from typing import Any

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


def run_inprocess(p: MissionParams, out_dir: str = "", domain_id: int | None = None,
                  wall_timeout_s: float = 600.0, inspect=None) -> dict:
    """Fly mission ``p``; returns the simulator's summary plus ``wall_s`` and solve times.

    ``inspect(sim, allocator, agents)``, if given, is called before the nodes are destroyed.
    """
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    nodes = []
    try:
        sim = FleetSim(context=ctx, parameter_overrides=_overrides(p, {"out_dir": out_dir}))
        alloc = ExitAllocator(context=ctx, parameter_overrides=_overrides(p, {}))
        agents = [UavAgent(i, context=ctx, parameter_overrides=_overrides(p, {"vehicle_id": i}))
                  for i in range(p.n_vehicles)]
        nodes = [sim, alloc, *agents]
        ex = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            ex.add_node(n)
        t0 = time.monotonic()
        while not sim.done:
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() - t0 > wall_timeout_s:
                sim._finish(interrupted=True)
                break
        wall = time.monotonic() - t0
        # let the agents and the allocator see the final status
        t1 = time.monotonic()
        while not all(a.done for a in agents) and time.monotonic() - t1 < 2.0:
            ex.spin_once(timeout_sec=0.02)
        summary = sim.summary(interrupted=not sim.world.finished)
        summary["wall_s"] = wall
        summary["solve_ms"] = [t for a in agents for t in a.core.solve_ms]
        summary["solve_cpu_ms"] = [t for a in agents for t in a.core.solve_cpu_ms]
        summary["refined_ticks"] = sum(a.core.refined for a in agents)
        if inspect is not None:
            inspect(sim, alloc, agents)
        return summary
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
