"""Run a whole mission in one process: the real node classes on one executor.

Used by the integration tests and the Table 3 campaign.  It differs from ``run_fleet.py``
only in deployment: the same nodes, parameters and topics (messages still go through the
middleware), the executor the node processes spin (``uav_msgs_py.node_main.make_executor``:
rclpy's EventsExecutor unless ``$FLEET_EXECUTOR=single``), and the same way out (each node's
``on_shutdown``, as ``run_node`` calls it); but one process and one ROS context, so the
agents' solves are serialised instead of running on separate processes (and cores), and, as
in a ``uav_agent.group`` process, the agents read the cooperation updates and the status through
one shared reader each (``uav_agent.group.SharedReaders``: each message taken and decoded once
instead of once per agent; the missions are byte-identical either way).
"""
from __future__ import annotations

import time
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from std_msgs.msg import Int32MultiArray

from exit_allocator.node import ExitAllocator
from fleet_core.params import MissionParams
from fleet_sim.node import FleetSim
from uav_agent.group import SharedReaders
from uav_agent.node import UavAgent
from uav_msgs_py import codec, qos, topics
from uav_msgs_py.fleet_node import NoQosEventsNode
from uav_msgs_py.node_main import make_executor

# after the simulator is done: how long the others get to read the final status (wall s)
FINAL_STATUS_S = 2.0
KILLED_STATUS = 128 + 9          # a process ended by SIGKILL, as a shell reports it


def _overrides(p: MissionParams, extra: dict[str, Any]) -> list[Parameter]:
    values = p.to_dict()
    values.update(extra)
    return [Parameter(k, value=v) for k, v in values.items()]


class Fleet:
    """The nodes of one in-process mission, with what fault tests need to break them.

    A node "killed" here falls silent at once, as a dead process does: every callback of
    its subscriptions and timers becomes a no-op and it leaves the executor.  It is destroyed
    only with the others at the end: the EventsExecutor may still hold events it queued for
    the node's entities, and running one for a destroyed entity raises ("cannot use
    Destroyable because destruction was requested", rclpy #1644); with no-op callbacks those
    events do nothing.  Unlike a dead process, its entities stay on the ROS graph until the
    end of the mission; nothing in the fleet reads the graph after start-up.  Its departure is
    announced as run_fleet.py announces a child's exit (SIGKILL's status, 137).
    """

    def __init__(self, p: MissionParams, ctx: Context, out_dir: str, wait_for_nodes: str = "",
                 shared_readers: bool = True):
        self.p, self.ctx, self.out_dir = p, ctx, out_dir
        self.executor = make_executor(context=ctx)
        self.sim = FleetSim(context=ctx, parameter_overrides=_overrides(
            p, {"out_dir": out_dir, "wait_for_nodes": wait_for_nodes}))
        self.allocator: ExitAllocator | None = None
        self.allocators: list[ExitAllocator] = []
        self.start_allocator()
        self.agents = [UavAgent(i, shared_readers=shared_readers, context=ctx, parameter_overrides=_overrides(
            p, {"vehicle_id": i, "out_dir": out_dir})) for i in range(p.n_vehicles)]
        # as uav_agent.group does for the agents of one process: one reader of the updates and one
        # of the status for all
        self.shared = SharedReaders(self.agents) if shared_readers else None
        self.dead: list = []
        # what run_fleet.py's Launcher is to a host: says which node's "process" is gone
        self.launcher = NoQosEventsNode("fleet_launcher", context=ctx, start_parameter_services=False)
        self._departures = self.launcher.create_publisher(Int32MultiArray, topics.DEPARTURES, qos.DEPARTURES)
        for n in [self.sim, *self.agents]:
            self.executor.add_node(n)

    @property
    def tick(self) -> int:
        return self.sim.world.tick

    def start_allocator(self) -> ExitAllocator:
        self.allocator = ExitAllocator(context=self.ctx, parameter_overrides=_overrides(self.p, {"out_dir": self.out_dir}))
        self.allocators.append(self.allocator)
        self.executor.add_node(self.allocator)
        return self.allocator

    def _kill(self, node, role: int, index: int) -> None:
        shared = self.shared.subs if self.shared is not None else []
        for entity in [*node.subscriptions, *node.timers]:
            if not any(entity is s for s in shared):      # the shared readers serve the live agents too
                entity.callback = _ignore
        if not any(s in node.subscriptions for s in shared):
            self.executor.remove_node(node)
        if role == codec.AGENT:
            # what the shared readers hand a failed agent of a group, it ignores (FleetNode._guarded)
            node.done, node.exit_code = True, KILLED_STATUS
        self.dead.append(node)
        self._departures.publish(codec.encode_departure(role, index, KILLED_STATUS))

    def kill_agent(self, i: int) -> None:
        """What a killed agent process looks like to the others: it vanishes."""
        self._kill(self.agents[i], codec.AGENT, i)

    def kill_allocator(self) -> None:
        self._kill(self.allocator, codec.ALLOCATOR, 0)
        self.allocator = None

    def live_nodes(self) -> list:
        return [n for n in [self.sim, *self.allocators, *self.agents] if n not in self.dead]

    def spin_once(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)


def _ignore(*_args) -> None:
    """A killed node's callbacks: nothing happens."""


def run_inprocess(p: MissionParams, out_dir: str = "", domain_id: int | None = None,
                  wall_timeout_s: float = 600.0, inspect: Callable | None = None,
                  during: Callable | None = None, extra_nodes: Callable | None = None,
                  wait_for_nodes: str = "", shared_readers: bool = True) -> dict:
    """Fly mission ``p``; returns the simulator's summary plus ``wall_s`` and solve times.

    With ``out_dir`` the nodes write what they write under run_fleet.py: the simulator
    ``trajectories.csv`` and ``summary.json``, each agent its ``agent_<i>.json``, the allocator its
    ``exit_allocator.json``.
    ``during(fleet)`` is called after every executor spin (fault injection);
    ``extra_nodes(ctx)`` returns more nodes to spin alongside (a stranger on the domain, a
    listener); ``inspect(sim, allocator, agents)`` is called before the nodes are destroyed;
    ``wait_for_nodes`` names extra nodes the simulator waits for before tick 0 (a recorder);
    ``shared_readers``: the agents read the cooperation updates and the status through one shared
    reader each, as the agents of one ``uav_agent.group`` process do (the default; False: readers
    per agent, as separate agent processes have).
    Past ``wall_timeout_s`` the mission is stopped the way a signal stops a node process
    (``on_shutdown``, which writes the partial results marked interrupted).
    """
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    fleet = None
    extras = []
    try:
        fleet = Fleet(p, ctx, out_dir, wait_for_nodes, shared_readers)
        extras = list(extra_nodes(ctx)) if extra_nodes else []
        for n in extras:
            fleet.executor.add_node(n)
        sim = fleet.sim
        t0 = time.monotonic()
        timed_out = False
        while not sim.done:
            fleet.spin_once(0.05)
            if during is not None:
                during(fleet)
            if time.monotonic() - t0 > wall_timeout_s:
                timed_out = True
                break
        wall = time.monotonic() - t0
        if not timed_out:
            # let the agents and the allocator see the final status
            t1 = time.monotonic()
            alive = [a for a in fleet.agents if a not in fleet.dead]
            while not all(a.done for a in alive) and time.monotonic() - t1 < FINAL_STATUS_S:
                fleet.spin_once(0.02)
        code = 124 if timed_out else 0            # timeout(1)'s status for a run cut short
        for n in fleet.live_nodes():
            n.on_shutdown(code if n is sim else n.exit_code)
        summary = sim.summary(interrupted=timed_out or not sim.world.finished)
        summary["wall_s"] = wall
        summary["sim_exit_code"] = sim.exit_code      # as run_fleet.py records its simulator's status
        summary["solve_ms"] = [t for a in fleet.agents for t in a.core.solve_ms]
        summary["solve_cpu_ms"] = [t for a in fleet.agents for t in a.core.solve_cpu_ms]
        summary["refined_ticks"] = sum(a.core.refined for a in fleet.agents)
        if inspect is not None:
            inspect(sim, fleet.allocator, fleet.agents)
        return summary
    finally:
        if fleet is not None:
            fleet.executor.shutdown(timeout_sec=1.0)
            for n in fleet.live_nodes() + fleet.dead + extras + [fleet.launcher]:
                n.destroy_node()
        rclpy.try_shutdown(context=ctx)
