"""``uav_agent`` node: one UAV's MPC, talking to the fleet over topics.

Tick k is solved once the agent holds, for every vehicle the simulator lists as live: its
own state of tick k, and each peer's cooperation update of tick k-1 (its predicted
positions and grid delta, on the fleet-wide ``/fleet/coop_update``; at tick 0: every peer's
initial state, latched on ``/fleet/initial_states``, and the first assignment).  Data is buffered by tick and only what
belongs to the tick being solved is used, so the outcome does not depend on message
arrival order, nor on how long the link takes to deliver it: a peer's late update is waited
for (it exists: the simulator only lists a peer whose previous command it has), for up to
``MissionParams.agent_wait_s`` (half of ``partition_timeout_s``, after which the simulator
declares the silent ones lost), and a peer reported gone on ``/fleet/departures`` is not waited for;
either way it is then planned around with its last known prediction.  The same holds for the
allocator at an allocation round.  The simulator's departure ends the agent at once.  After solving, the agent publishes its cooperation update (its predicted
positions and its own map update of tick k), its command, and its predicted path as a
``nav_msgs/Path`` when something (RViz, a recorder) subscribes to it.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a SIGINT while importing is not lost

# isort: split

import json
import time
from pathlib import Path

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry, Path as PathMsg
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from fleet_cli.teardown import exit_now
from uav_msgs_py import codec, qos, topics
from uav_msgs_py.fleet_node import FleetNode
from uav_msgs_py.node_main import run_node
from uav_msgs_py.ros_params import declare_mission_params

from .core import AgentCore, predict_from_path, predict_from_state, predict_peers

# the fewest wall seconds between two of an agent's re-sends (_on_status): the simulator asks
# again at most once a second (fleet_sim.node.RESEND_S), and a stranger repeating the status
# faster gets no more out of the agent than that
RESEND_EVERY_S = 0.25


class UavAgent(FleetNode):
    def __init__(self, vehicle_id: int | None = None, shared_readers: bool = False, **kwargs):
        """``shared_readers``: the process reads the cooperation updates and the status once for
        all its agents (:class:`uav_agent.group.SharedReaders` hands them to :meth:`take_updates`
        and :meth:`take_status`), so this node makes no subscription of its own to them."""
        name = topics.agent_node_name(vehicle_id) if vehicle_id is not None else "uav_agent"
        super().__init__(name, **kwargs)
        self.p = declare_mission_params(self)
        vid = self.declare_parameter(
            "vehicle_id", -1 if vehicle_id is None else vehicle_id,
            ParameterDescriptor(description="index i of this UAV (topics /uav_<i>/...)", read_only=True)).value
        if not 0 <= vid < self.p.n_vehicles:
            raise ValueError(f"vehicle_id={vid}: allowed range is [0, {self.p.n_vehicles - 1}]")
        self.out_dir = self.declare_parameter(
            "out_dir", "", ParameterDescriptor(description="directory for agent_<i>.json solve "
                                               "statistics ('' writes nothing)", read_only=True)).value
        self.i = vid
        self.process_agents = 1             # set by uav_agent.group for the nodes it runs together
        self.core = AgentCore(self.p, vid)
        self.next_tick = 0
        self.plans: list = []          # what agent_<i>.json keeps of each solve, for figures
        self.exits: np.ndarray | None = None
        self.assignments: dict[int, np.ndarray] = {}           # round -> exit of every vehicle
        self.exit_of: np.ndarray | None = None                  # the assignment in force
        self.own: dict[int, np.ndarray] = {}
        self.status: dict[int, list[int]] = {}
        self.peer_states: dict[int, np.ndarray] = {}
        self._starts: tuple[np.ndarray] | None = None           # the initial states as received
        # tick -> peer -> (xy, idx, levels): by tick first, so that a solved tick's go at once, not
        # peer by peer (at n = 64 that pass over the peers was most of a solve's own Python)
        self.updates: dict[int, dict[int, tuple]] = {}
        self.last_path: dict[int, tuple[int, np.ndarray]] = {}
        self.row_sent: set[int] = set()                         # rounds whose row was sent
        self._wait_since: float | None = None
        self._links_since: float | None = None
        self._linked = False                                    # tick 0's links checked (_round_prepare)
        self._round_since = 0.0
        # tick -> (cooperation update, command) as sent, for the last two ticks answered
        self._sent: dict[int, tuple[bytes, bytes]] = {}
        self._resent_at = float("-inf")                         # when it last sent some again
        n = self.p.n_vehicles

        self.cmd_pub = self.create_publisher(AccelStamped, topics.cmd_accel(vid), qos.RELIABLE)
        # for people and tools (RViz, a recorder); the fleet itself reads the coop updates
        self.path_pub = self.create_publisher(PathMsg, topics.predicted_path(vid), qos.RELIABLE)
        self.coop_pub = self.create_publisher(Float64MultiArray, topics.COOP, qos.fleet_reliable(n))
        # latched: an allocator that (re)starts late still finds every agent's latest row
        self.row_pub = self.create_publisher(Float64MultiArray, topics.exit_costs(vid), qos.LATCHED)
        # the per-tick topics travel as serialized bytes (uav_msgs_py.cdr: no message objects)
        self.create_subscription(Odometry, topics.odom(vid), lambda m: self._on_odom(vid, m), qos.RELIABLE, raw=True)
        if not shared_readers:
            self.create_subscription(Int32MultiArray, topics.STATUS, self._on_status, qos.RELIABLE, raw=True)
        self.create_subscription(Float64MultiArray, topics.EXITS, self._on_exits, qos.LATCHED_READER)
        self.create_subscription(Int32MultiArray, topics.ASSIGNMENT, self._on_assignment, qos.LATCHED_READER)
        # the peers' start, for tick 0 (before any of their plans exists)
        self.create_subscription(Float64MultiArray, topics.INITIAL_STATES, self._on_initial_states,
                                 qos.LATCHED_READER)
        self.coop_sub = None if shared_readers else self.create_subscription(
            Float64MultiArray, topics.COOP, self._on_updates, qos.fleet_reliable(n), raw=True)
        self.timer = self.create_timer(0.05, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.watch_simulator(self.p.sim_timeout_s, self.p.startup_timeout_s)
        self.join_departures(n, me=(codec.AGENT, vid))
        self.start_diagnostics(f"uav_{vid}")
        self.log_start(f"vehicle {vid} of {n}: candidates scored by {self.core.planner.kernel}, SQP derivatives "
                       f"{self.core.planner.sqp_code}; waiting for tick 0")

    # -- inputs --------------------------------------------------------------------------
    def _on_odom(self, vehicle: int, msg: bytes) -> None:
        got = self.decode(f"odom{vehicle}", f"odometry of uav_{vehicle}", codec.decode_odom, msg, vehicle, self.p.dt_s)
        if got is None:
            return
        tick, state = got
        # the simulator publishes tick k only once tick k-1 is done: any other stamp is stale
        # or forged: every topic accepts only the ticks it can legally carry now
        if tick != self.next_tick:
            if tick > self.next_tick:
                self.warn(f"odomfuture{vehicle}", f"dropped odometry of uav_{vehicle} for tick {tick}: "
                          f"expected {self.next_tick}")
            return
        if vehicle == self.i:
            self.own[tick] = state
        self._try_solve()

    def _on_status(self, msg: bytes) -> None:
        got = self.decode("status", "status", codec.decode_status, msg, self.p.n_vehicles)
        if got is not None:
            self.take_status(got)

    def take_status(self, got: tuple[int, int, list[int]]) -> None:
        """A decoded status (codec.decode_status): the tick to plan, a re-send asked for, or the end."""
        tick, phase, live = got
        if phase == codec.RUNNING and tick == self.next_tick - 1 and tick in self._sent:
            # the simulator asks again for a tick this agent answered (fleet_sim.node.RESEND_S): the
            # answer, or what a peer needed for the tick (this agent's update of the tick before),
            # went missing
            self.heard_tick(tick)
            self._send_again(tick)
            return
        if phase == codec.RUNNING and tick >= self.next_tick and self.i not in live:
            # declared lost while unreachable (partition_timeout_s), maybe ticks ago while this
            # agent was stopped or cut off: out of the mission for good
            self.heard_tick(tick)
            self.get_logger().error(f"tick {tick}: the simulator no longer counts uav_{self.i} (declared lost): "
                                    f"leaving")
            self.exit_code, self.done = 4, True
            return
        if tick != self.next_tick:
            if tick > self.next_tick:
                self.warn("statusfuture", f"dropped status for tick {tick}: expected {self.next_tick}")
            return
        self.heard_tick(tick)
        if phase != codec.RUNNING:
            self.get_logger().info(f"mission {'ended' if phase == codec.ENDED else 'aborted'} at tick {tick}")
            self.done = True
            return
        if tick in self.status:
            # asked again for a tick this agent still waits for: a peer may be waiting for the same
            # tick for want of this agent's last update (lost to its reader, as above)
            self._send_again(tick)
        self.status[tick] = live
        self._try_solve()

    def _send_again(self, tick: int) -> None:
        """For the simulator asking for ``tick`` again: this agent's update of the tick before
        (what a peer needs to plan ``tick``) and, if it answered ``tick``, its update and command,
        once more; nothing if the last re-send was under RESEND_EVERY_S ago."""
        sends = []
        if tick - 1 in self._sent:
            sends.append((self.coop_pub, self._sent[tick - 1][0]))
        if tick in self._sent:
            sends += [(self.coop_pub, self._sent[tick][0]), (self.cmd_pub, self._sent[tick][1])]
        now = time.monotonic()
        if not sends or now - self._resent_at < RESEND_EVERY_S:
            return
        self._resent_at = now
        for pub, payload in sends:
            pub.publish(payload)

    def _on_exits(self, msg: Float64MultiArray) -> None:
        got = self.decode("exits", "exits", codec.decode_exits, msg, self.p.exits_count)
        if got is None:
            return
        exits, _ = got
        if not self.unchanged("exitschanged", "exits", None if self.exits is None else (self.exits,), (exits,)):
            return
        self.exits = exits
        self._try_solve()

    def _on_assignment(self, msg: Int32MultiArray) -> None:
        got = self.accept_assignment(msg, self.p, self.next_tick)
        if got is None:
            return
        rnd, exit_of = got
        self.assignments[rnd] = exit_of
        self._try_solve()

    def _on_initial_states(self, msg: Float64MultiArray) -> None:
        got = self.decode("initial", "initial states", codec.decode_states, msg, self.p.n_vehicles)
        if got is None or not self.unchanged("startschanged", "initial states", self._starts, (got,)):
            return
        self._starts = (got,)
        self.peer_states = {j: got[j] for j in range(self.p.n_vehicles) if j != self.i}
        self._try_solve()

    def _on_updates(self, msg: bytes) -> None:
        """The peers' updates of a tick arrive together: take them all, then try the tick."""
        self._take_update(msg)
        self.drain(self.coop_sub, self._take_update)
        self._try_solve()

    def _take_update(self, msg: bytes) -> None:
        got = self.decode("update", "cooperation update", codec.decode_coop_update,
                          msg, self.p.n_vehicles, self.p.hp_steps + 1, self.core.grid.n_cells)
        if got is not None:
            self.take_update(got)

    def take_updates(self, burst: list[tuple]) -> None:
        """Decoded cooperation updates, in the order they came (:meth:`take_update` each)."""
        for got in burst:
            self.take_update(got)

    def take_update(self, got: tuple) -> None:
        """A decoded cooperation update (codec.decode_coop_update), kept if its tick can be used."""
        peer, tick, xy, idx, levels = got
        if peer == self.i:
            return                            # its own, looped back by the shared topic
        # a peer publishes tick k's update while this agent is at tick k or k+1
        if self.next_tick - 1 <= tick <= self.next_tick:
            self.updates.setdefault(tick, {})[peer] = (xy, idx, levels)
        elif tick > self.next_tick:
            self.warn(f"updatefuture{peer}", f"dropped cooperation update of uav_{peer} for tick {tick}: "
                      f"expected {self.next_tick - 1} or {self.next_tick}")

    # -- the tick ------------------------------------------------------------------------
    def _missing(self, k: int) -> tuple[list[str], list[int]]:
        """What tick k still waits for: (blocking items, peers whose tick k-1 data is late)."""
        if k not in self.own or k not in self.status or self.exits is None:
            return ["own state/status/exits"], []
        peers = [j for j in self.status[k] if j != self.i]
        if k == 0:
            return (["peers' initial states"] if not self.peer_states and peers else []), []
        heard = self.updates.get(k - 1, {})
        late = [j for j in peers if j not in heard and not self.gone(codec.AGENT, j)]
        return [], late

    def _try_solve(self, force: bool = False) -> None:
        while not self.done:
            k = self.next_tick
            blocking, late = self._missing(k)
            if blocking:
                return
            if late and not force:
                if self._wait_since is None:
                    self._wait_since = self.awake_time()
                return
            if not self._round_prepare(k):
                return
            self._solve(k, late)
            force = False

    def _links_ready(self, peers: list[int]) -> bool:
        """Whether the simulator and every live peer read this agent's first messages: named in
        the graph (not just counted, see fleet_sim) and matched by the publishers."""
        names = {topics.agent_node_name(j) for j in peers}
        covered, readers = self.group_readers(topics.COOP, names)
        return (self.readers_among(topics.cmd_accel(self.i), {topics.SIM_NODE}) == {topics.SIM_NODE}
                and covered == names
                and self.cmd_pub.get_subscription_count() >= 1
                and self.coop_pub.get_subscription_count() >= readers)

    def _round_prepare(self, k: int) -> bool:
        """At an allocation round: send this vehicle's eq. 10 row once, then wait for the round's
        assignment (``MissionParams.is_round``).  Returns whether tick k can be solved.

        Before its first publication the agent also waits (up to ``peer_timeout_s``) until the
        simulator and its live peers are matched, so that none of tick 0's messages is lost.
        After tick 0, an allocator reported gone, or silent for ``MissionParams.agent_wait_s``, is
        not waited for: the agent keeps the assignment it has.
        """
        if k == 0 and not self._linked:
            # checked until it holds, then never again: each check reads the ROS graph, and a
            # tick 0 waiting for its assignment comes back here at every message and timer
            if not self._links_ready([j for j in self.status[0] if j != self.i]):
                if self._links_since is None:
                    self._links_since = self.awake_time()
                if self.awake_time() - self._links_since < self.p.peer_timeout_s:
                    return False
                self.warn("links", "tick 0: not every peer is matched yet; starting anyway")
            self._linked = True
        if self.p.is_round(k) and k not in self.row_sent:
            if k == 0:
                live = self.status[0]
                known = [j for j in live if j == self.i or j in self.peer_states]
                pos = np.array([self.own[0][:2] if j == self.i else self.peer_states[j][:2] for j in known])
                self.core.set_fleet_start(pos, self.exits, known.index(self.i))
            row = self.core.cost_row(self.own[k], self.exits, k)
            self.row_pub.publish(codec.encode_cost_row(self.i, k, self.own[k][:2], row))
            self.row_sent.add(k)
            self._round_since = self.awake_time()
        rnd = self.p.round_of(k)
        if rnd in self.assignments:
            self.exit_of = self.assignments[rnd]
        elif k > 0 and self.exit_of is not None and (
                self.gone(codec.ALLOCATOR) or self.awake_time() - self._round_since > self.p.agent_wait_s):
            self.warn("noassign", f"tick {k}: no assignment for round {rnd}; keeping the last one")
        else:
            return False
        return self.exit_of is not None and self.exit_of[self.i] >= 0

    def _solve(self, k: int, late: list[int]) -> None:
        self._wait_since = None
        if late:
            self.warn("late", f"tick {k}: planning without fresh data from {['uav_%d' % j for j in late]}")
        state = self.own.pop(k)
        live = self.status.pop(k)
        peers = [j for j in live if j != self.i]
        fresh = []
        heard = self.updates.get(k - 1, {})
        for j in peers:
            got = heard.get(j)
            if got is not None:
                self.last_path[j] = (k - 1, got[0])
                fresh.append((got[1], got[2]))
        self.core.merge_all(fresh)
        delta = self.core.observe(state)
        hp = self.p.hp_steps
        known = [j for j in peers if j in self.last_path or j in self.peer_states]
        if all(j in self.last_path for j in known):
            others_arr = predict_peers([self.last_path[j] for j in known], k, hp)
        else:                             # tick 0, or a peer not heard from yet: its initial state
            others_arr = np.array([predict_from_path(*self.last_path[j], k, hp) if j in self.last_path
                                   else predict_from_state(self.peer_states[j], self.p) for j in known]
                                  ).reshape(-1, hp, 2)
        if self.p.tracks_plan:
            self._keep_plan(k, state, live)
        target, shared, loiter = self._target(k, state, live)
        sol = self.core.plan(k, state, others_arr, target, shared, loiter)
        dt = self.p.dt_s
        # the command first: the simulator's next tick waits for it, while the peers need this
        # update only once that tick is out (the simulator's step and sending come between)
        cmd = codec.encode_cmd_cdr(self.i, k, sol.u[0], dt)
        self.cmd_pub.publish(cmd)
        update = codec.encode_coop_update_cdr(self.i, k, sol.states[:, :2], *delta)
        self.coop_pub.publish(update)
        # sent again if the simulator asks again (_on_status)
        self._sent = {t: sent for t, sent in self._sent.items() if t == k - 1}
        self._sent[k] = (update, cmd)
        if self.path_pub.get_subscription_count():       # building a Path costs 0.16 ms: only for a reader
            self.path_pub.publish(codec.encode_path(k, sol.states, dt))
        # full precision (what the peers received), so that a replay gets exactly their inputs;
        # kept as an array (not lists of floats) until stats(): a mission's lists were tens of
        # thousands of objects for the garbage collector to go through, in the loop
        self.plans.append((k, sol.states[:, :2].copy()))
        self.next_tick = k + 1
        for rnd in [r for r in self.assignments if r < self.p.round_of(k)]:
            del self.assignments[rnd]
        # drop anything older than what tick k+1 can use
        for t in [t for t in self.updates if t < k]:
            del self.updates[t]

    def _keep_plan(self, k: int, state: np.ndarray, live: list[int]) -> None:
        """Configuration G: (re)plan when the live vehicles or their exits differ from the plan's
        (tick 0, a reallocation that moved someone, a vehicle lost)."""
        ids = sorted(j for j in live if self.exit_of[j] >= 0)
        key = (tuple(ids), tuple(int(self.exit_of[j]) for j in ids))
        if key == self.core.plan_key or self.i not in ids:
            return
        positions = [state[:2] if j == self.i else self._position_of(j, k) for j in ids]
        if any(q is None for q in positions):
            return
        headings = [float(state[3]) if j == self.i else self._heading_of(j) for j in ids]
        self.core.make_plan(k, ids, np.array(positions, float), self.exits[[int(self.exit_of[j]) for j in ids]],
                            headings)
        self.core.plan_key = key
        info = self.core.plan_info[-1]
        self.get_logger().info(f"tick {k}: coverage plan for {len(ids)} vehicles: lanes along "
                               f"{info['lanes_along']} {info['spacing_m']:.1f} m apart, estimated Expl "
                               f"{info['estimated_expl_pct']:.1f} %")

    def _target(self, k: int, state: np.ndarray, live: list[int]) -> tuple[np.ndarray, bool, bool]:
        """The core's shelter target, fed with the exit's live mates and their positions."""
        e = int(self.exit_of[self.i])
        mates = [int(j) for j in np.flatnonzero(self.exit_of == e) if j in live]
        positions = [state[:2] if j == self.i else self._position_of(j, k) for j in mates]
        return self.core.shelter_target(k, e, self.exits[e], mates, positions)

    def _heading_of(self, peer: int) -> float:
        """A peer's heading: along its latest predicted path, else its initial state's."""
        if peer in self.last_path:
            xy = self.last_path[peer][1]
            if len(xy) >= 2 and np.hypot(*(xy[1] - xy[0])) > 1e-9:
                return float(np.arctan2(xy[1][1] - xy[0][1], xy[1][0] - xy[0][0]))
        return float(self.peer_states[peer][3]) if peer in self.peer_states else 0.0

    def _position_of(self, peer: int, k: int):
        """A peer's position at tick k from its latest predicted path (None if unknown)."""
        if peer in self.last_path:
            stamp, xy = self.last_path[peer]
            return predict_from_path(stamp, xy, k - 1, 1)[0]
        if peer in self.peer_states:
            return self.peer_states[peer][:2]
        return None

    def _on_timer(self) -> None:
        # waits that only time can end: links at tick 0, a silent allocator at a round
        if (self.next_tick == 0 and self._links_since is not None) or self.next_tick in self.row_sent:
            self._try_solve()
        if self._wait_since is not None and self.awake_time() - self._wait_since > self.p.agent_wait_s:
            self._try_solve(force=True)

    def on_departure(self, role: int, index: int, status: int) -> None:
        if role == codec.SIMULATOR:
            if not self.done:
                self.get_logger().error(f"the simulator's process exited (status {status}): leaving")
                self.exit_code, self.done = (0 if status == 0 else 4), True
            return
        self._try_solve()                 # nobody waits for a peer or an allocator that is gone

    def diagnostic_values(self) -> dict:
        solve = self.core.solve_cpu_ms
        waiting = [] if self.done else self._missing(self.next_tick)[1]
        return {"ticks_solved": len(solve), "solve_cpu_ms_last": round(solve[-1], 3) if solve else "",
                "solve_cpu_ms_median": round(float(np.median(solve)), 3) if solve else "",
                "waiting_for_peers": ",".join(f"uav_{j}" for j in waiting)}

    def stats(self) -> dict:
        return {"vehicle": self.i, "ticks_solved": len(self.core.solve_ms), "refined": self.core.refined,
                "solve_ms": np.round(self.core.solve_ms, 4).tolist(),
                "solve_cpu_ms": np.round(self.core.solve_cpu_ms, 4).tolist(),
                # the process's CPU from tick 0 heard to the last (FleetNode.loop_cpu): what this
                # vehicle's computer pays per tick, and the fleet's CPU outside the solves, are
                # worked out from it (fleet_launch.bench)
                "loop_cpu": self.loop_cpu(),
                # the agents sharing that process (uav_agent.group): its loop_cpu is theirs together
                "process_agents": self.process_agents,
                # what scored the candidates, and what evaluated the SQP's derivatives (c, vm, none)
                "kernel": self.core.planner.kernel, "sqp_code": self.core.planner.sqp_code,
                # [tick, [[x, y] per predicted step, current position first]] per solved tick
                "plans": [[k, xy.tolist()] for k, xy in self.plans],
                # configuration G: each coverage plan's choice, and this vehicle's plan polyline
                "coverage_plans": self.core.plan_info,
                "coverage_path": [] if self.core.tracker is None else self.core.tracker.path.tolist()}

    def on_shutdown(self, code: int) -> None:
        self.announce_departure(code)
        if self.out_dir:
            out = Path(self.out_dir)
            out.mkdir(parents=True, exist_ok=True)
            (out / f"agent_{self.i}.json").write_text(json.dumps(self.stats()))


def main(args=None) -> int:
    return run_node(lambda: UavAgent(), args)


if __name__ == "__main__":
    exit_now(main())
