"""The middleware's share of a mission tick: the tick's messages in lockstep, with no work.

Per tick the simulator sends the status, ``/clock`` and every vehicle's odometry; each group of
agents (one OS process), once it has the status, its vehicles' odometry and, after tick 0, every
vehicle's cooperation update of the tick before, sends each of its vehicles' command and
cooperation update; the simulator sends the next tick once it has every command.  Those are the
topics, message types, QoS, encoders, raw subscriptions and executor of the fleet's nodes
(``uav_msgs_py``), with payloads of a quick-start tick's size (a cooperation update carries the
predicted path and, measured over the quick start, about 5 newly seen cells: 0.5 kB) -- and
nothing else: no decoding, no planning, no world.  What a mission loop's tick costs beyond its
solves and this floor is the fleet's own Python.

Two layouts, as the fleet is deployed: ``one`` process and one ROS context (the in-process
fleet: one executor, the agents reading through one shared reader per topic) and ``processes``
(what ``run_fleet.py`` starts on one host: the simulator in one process, the agents grouped per
process by ``--agents-per-process auto``), each a spawned process with its own context.  Used by
``bench_perf.py``'s fleet section, which prints both beside the mission loops.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

# measured from this tick on: DDS's first exchanges (discovery's last matches, buffers growing)
WARM_TICKS = 50
# how long a layout may take before it is called stuck (wall s): 1000 ticks take about 1 s
LIMIT_S = 120.0
DELTA_CELLS = 5            # newly seen cells per cooperation update, the quick start's median


@dataclass
class RoleResult:
    """One node's measured loop: ticks from ``WARM_TICKS`` on, their wall and process CPU
    (every thread: rclpy's, Fast DDS's) in seconds."""
    role: str
    ticks: int
    wall_s: float
    cpu_s: float
    ok: bool


class _StandIn:
    """What both sides count: the ticks done, and the loop from WARM_TICKS on (``result``)."""
    role = ""

    def __init__(self, ticks: int):
        self.ticks, self.tick = ticks, 0
        self.t0 = self.c0 = None
        self.result: RoleResult | None = None

    def _tick_done(self) -> bool:
        """Count a tick; whether it was the last."""
        self.tick += 1
        if self.tick == WARM_TICKS:
            self.t0, self.c0 = time.monotonic(), time.process_time()
        if self.tick >= self.ticks:
            self.result = RoleResult(self.role, self.ticks - WARM_TICKS, time.monotonic() - self.t0,
                                     time.process_time() - self.c0, True)
        return self.result is not None


class _SimStandIn(_StandIn):
    """The simulator's side of a tick: status, /clock and odometry out, commands in."""
    role = "simulator"

    def __init__(self, node, n: int, ticks: int, dt: float):
        import numpy as np
        from geometry_msgs.msg import AccelStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Int32MultiArray

        from uav_msgs_py import codec, qos, topics
        super().__init__(ticks)
        self.n = n
        self.status_pub = node.create_publisher(Int32MultiArray, topics.STATUS, qos.RELIABLE)
        self.clock_pub = node.create_publisher(Clock, topics.CLOCK, qos.CLOCK)
        self.odom_pubs = [node.create_publisher(Odometry, topics.odom(i), qos.RELIABLE) for i in range(n)]
        self.cmd_subs = [node.create_subscription(AccelStamped, topics.cmd_accel(i), self._on_cmd, qos.RELIABLE,
                                                  raw=True) for i in range(n)]
        self._status = codec.encode_status_cdr(0, codec.RUNNING, list(range(n)))
        self._clock = codec.encode_clock_cdr(0, dt)
        self._odom = [codec.encode_odom_cdr(i, 0, np.zeros(5), dt) for i in range(n)]
        self._cmds = 0

    def matched(self, groups: int) -> bool:
        return (self.status_pub.get_subscription_count() >= groups
                and all(p.get_subscription_count() >= 1 for p in self.odom_pubs)
                and all(s.get_publisher_count() >= 1 for s in self.cmd_subs))

    def send(self) -> None:
        self.status_pub.publish(self._status)
        self.clock_pub.publish(self._clock)
        for pub, msg in zip(self.odom_pubs, self._odom):
            pub.publish(msg)

    def _on_cmd(self, _msg) -> None:
        self._cmds += 1
        if self._cmds < self.n:
            return
        self._cmds = 0
        if not self._tick_done():
            self.send()


class _AgentsStandIn(_StandIn):
    """One agent process's side: it reads the status and the updates once for its agents, as
    ``uav_agent.group.SharedReaders`` does, and each of its vehicles' odometry."""

    def __init__(self, node, ids: list[int], n: int, ticks: int, dt: float, hp: int):
        import numpy as np
        from geometry_msgs.msg import AccelStamped
        from nav_msgs.msg import Odometry
        from std_msgs.msg import Float64MultiArray, Int32MultiArray

        from uav_msgs_py import codec, qos, topics
        super().__init__(ticks)
        self.ids, self.n = ids, n
        self.role = f"agents {ids[0]}-{ids[-1]}"
        self.cmd_pubs = [node.create_publisher(AccelStamped, topics.cmd_accel(i), qos.RELIABLE) for i in ids]
        self.coop_pubs = [node.create_publisher(Float64MultiArray, topics.COOP, qos.fleet_reliable(n)) for _ in ids]
        for i in ids:
            node.create_subscription(Odometry, topics.odom(i), self._on_odom, qos.RELIABLE, raw=True)
        node.create_subscription(Int32MultiArray, topics.STATUS, self._on_status, qos.RELIABLE, raw=True)
        self.coop_sub = node.create_subscription(Float64MultiArray, topics.COOP, self._on_coop,
                                                 qos.fleet_reliable(n), raw=True)
        plan = np.zeros((hp + 1, 2))
        cells = np.arange(DELTA_CELLS, dtype=np.int64)
        self._cmd = [codec.encode_cmd_cdr(i, 0, np.zeros(2), dt) for i in ids]
        self._coop = [codec.encode_coop_update_cdr(i, 0, plan, cells, np.ones(DELTA_CELLS)) for i in ids]
        self._odom = self._status = self._updates = 0

    def matched(self, groups: int) -> bool:
        return (all(p.get_subscription_count() >= 1 for p in self.cmd_pubs)
                and all(p.get_subscription_count() >= groups for p in self.coop_pubs)
                and self.coop_sub.get_publisher_count() >= self.n)

    def _try(self) -> None:
        if self._odom < len(self.ids) or not self._status or (self.tick > 0 and self._updates < self.n):
            return
        self._odom, self._status = 0, 0
        if self.tick > 0:
            self._updates -= self.n
        for cmd_pub, cmd, coop_pub, coop in zip(self.cmd_pubs, self._cmd, self.coop_pubs, self._coop):
            cmd_pub.publish(cmd)
            coop_pub.publish(coop)
        self._tick_done()

    def _on_odom(self, _msg) -> None:
        self._odom += 1
        self._try()

    def _on_status(self, _msg) -> None:
        self._status += 1
        self._try()

    def _on_coop(self, _msg) -> None:
        self._updates += 1
        self._try()


def _fly(roles: list[tuple[str, list[int]]], n: int, ticks: int, domain: int, groups: int,
         ready=None, start=None, finish=None, out=None) -> list[RoleResult]:
    """Build ``roles`` (("sim", []) or ("agents", ids)) in one context and spin them until each
    is done; ``ready``/``start``/``finish`` (multiprocessing events) line up separate processes,
    which put their results on ``out`` and go on spinning until ``finish``: an agent process
    that left at once could take its last commands' repairs with it, and the simulator would
    wait for them in vain."""
    import rclpy
    from rclpy.context import Context

    from fleet_core.params import MissionParams
    from uav_msgs_py.fleet_node import NoQosEventsNode
    from uav_msgs_py.node_main import make_executor
    p = MissionParams(n_vehicles=n)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    nodes, parts = [], []
    executor = make_executor(context=ctx)
    try:
        for role, ids in roles:
            name = "floor_sim" if role == "sim" else f"floor_agents_{ids[0]}"
            node = NoQosEventsNode(name, context=ctx, start_parameter_services=False)
            nodes.append(node)
            executor.add_node(node)
            parts.append(_SimStandIn(node, n, ticks, p.dt_s) if role == "sim"
                         else _AgentsStandIn(node, ids, n, ticks, p.dt_s, p.hp_steps))
        t_end = time.monotonic() + LIMIT_S
        while not all(x.matched(groups) for x in parts) and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.02)
        settle = time.monotonic() + 0.5          # the last matches' acknowledgements
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.02)
        if ready is not None:
            ready.set()
            while not start.is_set() and time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.01)
        for x in parts:
            if isinstance(x, _SimStandIn):
                x.send()
        while any(x.result is None for x in parts) and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.1)
        results = [x.result or RoleResult(x.role, x.tick, 0.0, 0.0, False) for x in parts]
        if out is not None:
            out.put([r.__dict__ for r in results])
            while not finish.is_set() and time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.05)
        return results
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _child(roles, n, ticks, domain, groups, ready, start, finish, out) -> None:
    _fly(roles, n, ticks, domain, groups, ready, start, finish, out)


def floor(n: int, ticks: int, domain: int, layout: str, per_process: int | None = None) -> dict:
    """The lockstep floor of ``n`` vehicles over ``ticks`` ticks on ROS domain ``domain``.

    ``layout``: ``one`` (one context) or ``processes`` (a spawned process for the simulator and
    one per agent group of ``per_process`` vehicles, by default run_fleet.py's ``auto``).
    Returns ``ms_per_tick`` (the simulator's wall time per tick), ``cpu_ms_per_tick`` (every
    process's CPU per tick, added up), ``roles`` (each one's RoleResult) and ``ok``.  The caller
    must not have initialised rclpy in this process for ``processes`` (the children are spawned);
    ``one`` builds its context here.
    """
    from .run_fleet import agent_groups, agents_per_process
    if ticks <= WARM_TICKS:
        raise ValueError(f"ticks {ticks}: more than {WARM_TICKS} needed (the first {WARM_TICKS} are not measured)")
    if layout == "one":
        groups = [list(range(n))]
        results = [r.__dict__ for r in _fly([("sim", []), ("agents", groups[0])], n, ticks, domain, 1)]
    elif layout == "processes":
        import multiprocessing as mp
        ctx = mp.get_context("spawn")          # rclpy and fork do not mix
        groups = agent_groups(list(range(n)), per_process or agents_per_process("auto", n))
        roles = [[("sim", [])]] + [[("agents", g)] for g in groups]
        start, finish, out = ctx.Event(), ctx.Event(), ctx.Queue()
        readies = [ctx.Event() for _ in roles]
        procs = [ctx.Process(target=_child, args=(r, n, ticks, domain, len(groups), e, start, finish, out),
                             daemon=True) for r, e in zip(roles, readies)]
        for pr in procs:
            pr.start()
        t_end = time.monotonic() + LIMIT_S
        while not all(e.is_set() for e in readies) and time.monotonic() < t_end \
                and all(pr.is_alive() for pr in procs):
            time.sleep(0.02)
        start.set()
        results = []
        for _ in procs:
            try:
                results += out.get(timeout=max(1.0, t_end - time.monotonic()))
            except Exception:                # noqa: BLE001 - queue.Empty: a process stuck or gone
                break
        finish.set()
        for pr in procs:
            pr.join(timeout=5.0)
            if pr.is_alive():
                pr.kill()
    else:
        raise ValueError(f"layout {layout!r}: expected one or processes")
    sim = next((r for r in results if r["role"] == "simulator"), None)
    ok = len(results) == len(groups) + 1 and all(r["ok"] for r in results)
    measured = ticks - WARM_TICKS
    return {"layout": layout, "n_vehicles": n, "ticks": measured, "agent_processes": len(groups) if layout != "one" else 0,
            "ok": ok, "roles": results,
            "ms_per_tick": 1000.0 * sim["wall_s"] / measured if ok else None,
            # one process: each role's CPU figure is that process's, counted once
            "cpu_ms_per_tick": 1000.0 * (sim["cpu_s"] if layout == "one" else sum(r["cpu_s"] for r in results))
            / measured if ok else None}


def floor_line(f: dict) -> str:
    where = "one process" if f["layout"] == "one" else f"1 + {f['agent_processes']} processes"
    if not f["ok"]:
        done = ", ".join(f"{r['role']} done" if r["ok"] else f"{r['role']} stopped at tick {r['ticks']}"
                         for r in f["roles"])
        return f"middleware floor, {where}: did not complete ({done or 'no process reported'})"
    return (f"middleware floor, {where} ({f['n_vehicles']} vehicles, {f['ticks']} ticks): "
            f"{f['ms_per_tick']:.3f} ms a tick, CPU {f['cpu_ms_per_tick']:.3f} ms a tick in all")

