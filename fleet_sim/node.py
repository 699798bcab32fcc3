"""``fleet_sim`` node: lockstep simulator, owner of ``/clock``, ground truth and metrics.

Tick k is published (``/clock``, every live vehicle's ``odom``, ``/fleet/status``); the
simulator then waits for tick k's command of every live agent and only then integrates to
k + 1, so a mission runs as fast as the slowest agent and a seed always gives the same
result, whatever the link loses or delays: the virtual time simply waits.

A vehicle is declared lost (it flies that tick with zero input, then leaves the mission: no
more odometry, dropped from the live set so nobody waits for it again) when its agent's
process is reported gone on ``/fleet/departures`` (by the orchestrator that ran it, at once),
or when its agent stays silent for ``partition_timeout_s`` (wall time; unreachable is not
dead, so this is long).  A mission with no live vehicle left ends at once (exit status 5).
An allocator reported gone is not waited for at allocation rounds; a silent one is, up to
``partition_timeout_s`` after the round's tick went out.  With ``realtime`` the ticks are also
paced to the wall clock.  The node uses wall-clock (steady) timers itself, since it is the one
producing sim time.

A mission is one simulator's: two on one ROS domain would mix their fleets' topics (the same
names, the same vehicle ids), each mission flying partly on the other's commands, exits and
departures.  So each simulator announces itself on the latched ``/fleet/simulator`` (a random id,
its host and pid) and ends its mission at once, with exit status 6 and the other's identity in
its log, when it hears another; both do, so a clash is reported by both, never as a complete
mission (a simulator leaving over a clash first waits, up to 2 s, until the other has
acknowledged its announcement: gone too soon, it was never heard, and the other mission's agents
left on the news of its exit).  Being latched and delivered only by a live writer, the
announcement of a simulator killed a moment ago (whose participant Fast DDS still lists for its
lease) does not count.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a SIGINT while importing is not lost

# isort: split

import collections
import os
import secrets
import socket
import statistics
import time
from pathlib import Path

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray, Int32MultiArray, String

from fleet_cli.ros_env import executor_choice
from fleet_cli.teardown import exit_now
from fleet_core.capacity import within_capacity
from uav_msgs_py import codec, qos, topics
from uav_msgs_py.fleet_node import FleetNode
from uav_msgs_py.node_main import run_node
from uav_msgs_py.ros_params import declare_mission_params

from .exit_status import ANOTHER_SIMULATOR, NO_VEHICLE_LEFT, START_UP_FAILED
from .records import TrajectoryWriter, mission_summary, write_json
from .scenario import make_scenario
from .world import FleetWorld

MAP_EVERY_TICKS = 10
# once the graph shows the whole fleet: how long a fleet spread over participants gets for the
# endpoints to be matched, unless the tick's writers say they are (FleetSim._tick_writers_matched)
SETTLE_S = 0.3
# a tick whose commands are not all in after this long (wall s) has its odometry and status sent
# again, and the agents that answered it answer again (uav_agent.node): a reliable KEEP_LAST
# reader whose history a burst overflowed loses the one sample of the tick for good, and lockstep
# would wait for it until partition_timeout_s declared the vehicle lost
RESEND_S = 1.0


class FleetSim(FleetNode):
    def __init__(self, **kwargs):
        super().__init__(topics.SIM_NODE, **kwargs)
        self.p = declare_mission_params(self)
        self.out_dir = self.declare_parameter(
            "out_dir", "", ParameterDescriptor(description="directory for trajectories.csv and "
                                               "summary.json ('' writes nothing)", read_only=True)).value
        self.wait_for_nodes = [x for x in self.declare_parameter(
            "wait_for_nodes", "", ParameterDescriptor(
                description="comma-separated names of nodes besides the fleet (a recorder) that must "
                            "read the status and every odometry before tick 0", read_only=True)
        ).value.split(",") if x.strip()]
        self.scenario = make_scenario(self.p)
        self.world = FleetWorld(self.p, self.scenario)
        n = self.p.n_vehicles
        self.phase = "startup"
        self._ready_since = None
        self._t_start = time.monotonic()
        self._tick_wall = None
        self._sent_at = None               # when the current tick's messages last went out (awake_time)
        self._tick_awake = None            # when the current tick went out (awake_time)
        self._tick_s: collections.deque = collections.deque(maxlen=9)   # wall s of the last ticks, all in
        self._cmds: dict[int, np.ndarray] = {}
        self.assignments: dict[int, np.ndarray] = {}      # allocation round -> exit of every vehicle
        # rounds whose first tick was recorded without their assignment: not waited for again
        self._late_rounds: set[int] = set()
        self._round_pending = False                        # tick k's commands all in, its round undecided
        self._pending_publish = False

        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, qos.CLOCK)
        self.status_pub = self.create_publisher(Int32MultiArray, topics.STATUS, qos.RELIABLE)
        self.exits_pub = self.create_publisher(Float64MultiArray, topics.EXITS, qos.LATCHED)
        self.initial_pub = self.create_publisher(Float64MultiArray, topics.INITIAL_STATES, qos.LATCHED)
        self.map_pub = self.create_publisher(OccupancyGrid, topics.MAP, qos.LATCHED)
        self.odom_pubs = [self.create_publisher(Odometry, topics.odom(i), qos.RELIABLE) for i in range(n)]
        # the per-tick topics travel as serialized bytes (uav_msgs_py.cdr: no message objects)
        self._drain_commands = executor_choice() == "single"
        self.cmd_subs = [self.create_subscription(AccelStamped, topics.cmd_accel(i),
                                                  lambda m, i=i: self._on_cmd(i, m), qos.RELIABLE, raw=True)
                         for i in range(n)]
        self.assign_sub = self.create_subscription(Int32MultiArray, topics.ASSIGNMENT,
                                                   self._on_assignment, qos.LATCHED_READER)
        self._csv = None
        self._rows_written = 0
        if self.out_dir:
            Path(self.out_dir).mkdir(parents=True, exist_ok=True)
            self._csv = TrajectoryWriter(Path(self.out_dir) / "trajectories.csv")
        self.sim_id = self.mission_id_parameter() or secrets.token_hex(8)      # the mission's id
        self.identity_pub = self.create_publisher(String, topics.SIMULATOR, qos.LATCHED)
        self.create_subscription(String, topics.SIMULATOR, self._on_simulator, qos.LATCHED_READER)
        self.identity_pub.publish(codec.encode_simulator(
            self.sim_id, socket.gethostname(), os.getpid(), time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())))
        self.exits_pub.publish(codec.encode_exits(self.scenario.exits, self.scenario.capacities))
        self.initial_pub.publish(codec.encode_states(self.scenario.states))
        self._publish_map()
        self.join_departures(n, mission_id=self.sim_id)
        self.start_diagnostics(topics.SIM_NODE)
        self.timer = self.create_timer(0.01, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.log_start(f"mission {self.sim_id}, scenario seed {self.p.seed}: {n} vehicles, {len(self.scenario.exits)} exits, "
                       f"{self.p.n_ticks} ticks of {self.p.dt_s} s; waiting for the fleet")

    # -- helpers -------------------------------------------------------------------------
    def _fleet_ready(self) -> list[str]:
        """What is still missing before tick 0 (empty when the fleet is ready).

        Reliable volatile topics only deliver to subscriptions matched before the publish, so
        every link tick 0 uses must exist first: each vehicle's odometry is read by its own
        agent; the cooperation updates by every agent;
        its cost row by the allocator; the status by everyone.  Readers are checked by node
        name (FleetNode.readers_among), so other subscribers cannot stand in for them.  The
        ``wait_for_nodes`` (a recorder) must read the clock, the status, the cooperation
        updates and every vehicle's odometry and commands.
        """
        n = self.p.n_vehicles
        agents = {topics.agent_node_name(i) for i in range(n)}
        alloc = {topics.ALLOCATOR_NODE}
        extra = set(self.wait_for_nodes)
        missing: set[str] = set()

        def need(topic: str, names: set[str]) -> None:
            missing.update(names - self.readers_among(topic, names))

        for i in range(n):
            me = topics.agent_node_name(i)
            if not self.writers_among(topics.cmd_accel(i), {me}):
                missing.add(me)
            need(topics.odom(i), {me} | extra)
            need(topics.cmd_accel(i), extra)
            need(topics.exit_costs(i), alloc)
        if not self.writers_among(topics.ASSIGNMENT, alloc):
            missing |= alloc
        for topic in (topics.COOP, topics.STATUS):            # own readers or their process's
            missing.update(agents - self.group_readers(topic, agents)[0])
        need(topics.COOP, extra)
        need(topics.STATUS, alloc | extra)
        need(topics.CLOCK, extra)
        return sorted(missing)

    def _tick_writers_matched(self) -> bool:
        """Whether each writer of tick 0 (the status, /clock, every live vehicle's odometry) is
        matched with every reader the ROS graph shows on its topic.  The graph can show a remote
        reader before the writer has matched it (SETTLE_S); a writer that has matched its reader
        delivers to it reliably from its first sample on, so once every one is matched tick 0 can
        go at once (0.3 s of a quick start spent settling).  Endpoints of one participant (the
        in-process fleet: one process, one context) are matched as they are created, so such a
        fleet starts at once (0.3 s of a 3 s Table 3 mission).  A reader that never matches (a
        viewer with incompatible QoS) leaves it to SETTLE_S."""
        writers = [self.status_pub, self.clock_pub, *(self.odom_pubs[i] for i in self.world.live_ids())]
        return all(w.get_subscription_count() >= self.count_subscribers(w.topic_name) for w in writers)

    def _publish_map(self) -> None:
        self.map_pub.publish(codec.encode_map(self.world.grid.G, self.p.d_grid,
                                              codec.tick_to_stamp(self.world.tick, self.p.dt_s)))

    def _publish_tick(self) -> None:
        self._send_state(clock=True)
        now = time.monotonic()
        if self._tick_wall is not None:
            self._tick_s.append(now - self._tick_wall)
        self._tick_wall = now
        self._tick_awake = self._sent_at = self.awake_time()
        self.heard_tick(self.world.tick)   # its own tick: the diagnostics' longest wait between ticks

    def _send_state(self, clock: bool = False) -> None:
        """The current tick's status and odometry of every live vehicle (``clock``: and /clock).

        The status goes first: an agent plans once it has the status and its own odometry, so
        with the status last every agent waited for all n odometries; first, the first agent can
        start after two messages.  /clock, which no fleet node reads, still comes before the
        stamped odometry, as ROS tools expect of a clock."""
        w, dt = self.world, self.p.dt_s
        phase = codec.ENDED if w.finished else codec.RUNNING
        self.status_pub.publish(codec.encode_status_cdr(w.tick, phase, w.live_ids()))
        if clock:
            self.clock_pub.publish(codec.encode_clock_cdr(w.tick, dt))
        for i in w.live_ids():
            self.odom_pubs[i].publish(codec.encode_odom_cdr(i, w.tick, w.states[i], dt))

    def _resend_tick(self, silent: list[int]) -> None:
        """The current tick's odometry and status once more (RESEND_S): what the agents that are
        silent wait for, and the question the others answer again."""
        self.warn("resend", f"tick {self.world.tick}: no command from {', '.join(f'uav_{i}' for i in silent)} "
                  f"after {RESEND_S:.0f} s; sending the tick again")
        self._send_state()
        self._sent_at = self.awake_time()

    # -- callbacks -----------------------------------------------------------------------
    def _on_assignment(self, msg: Int32MultiArray) -> None:
        got = self.accept_assignment(msg, self.p, self.world.tick)
        if got is None:
            return
        rnd, exit_of = got
        if not within_capacity(exit_of, self.scenario.capacities):
            self.warn("capacity", f"dropped assignment of round {rnd}: it exceeds a capacity")
            return
        self.assignments[rnd] = exit_of
        self._try_advance()

    @property
    def assignment(self) -> np.ndarray | None:
        """The latest assignment received (None before the first)."""
        return self.assignments[max(self.assignments)] if self.assignments else None

    def _on_simulator(self, msg: String) -> None:
        """Another simulator's identity: this mission cannot be told apart from its mission."""
        other = self.decode("simulator", "simulator identity", codec.decode_simulator, msg)
        if other is None or other["id"] == self.sim_id or self.phase == "done":
            return
        when = "during start-up" if self.phase == "startup" else f"at tick {self.world.tick}"
        self.get_logger().error(
            f"another simulator is on ROS_DOMAIN_ID={self.context.get_domain_id()} (host {other['host']}, pid "
            f"{other['pid']}, started {other['started']}): two missions on one domain mix their topics, so this "
            f"one ends {when}; give each mission its own ROS_DOMAIN_ID")
        self.exit_code = ANOTHER_SIMULATOR
        self._make_sure_the_other_knows()
        self._finish(interrupted=True)

    def _make_sure_the_other_knows(self, timeout_s: float = 2.0) -> None:
        """Before leaving over a clash: wait (up to ``timeout_s``) until every reader the graph
        shows on ``/fleet/simulator``, the other simulator's among them, has matched this one's
        announcement and acknowledged it, as long as the other is there.  A simulator that heard
        the other the moment its reader matched could otherwise be gone before the other's reader
        had matched it (the announcement is delivered by a live writer only), and its
        orchestrator's news of its exit then reached the other mission's agents, which left:
        that mission ended with no vehicle left instead of saying why (seen once in four runs of
        the suite)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            writers = [e for e in self.get_publishers_info_by_topic(topics.SIMULATOR) if e.node_name == topics.SIM_NODE]
            if len(writers) < 2:
                return                    # the other is gone: nobody left to tell
            readers = self.get_subscriptions_info_by_topic(topics.SIMULATOR)
            if (sum(e.node_name == topics.SIM_NODE for e in readers) >= 2
                    and self.identity_pub.get_subscription_count() >= len(readers)):
                self.identity_pub.wait_for_all_acked(Duration(seconds=max(deadline - time.monotonic(), 0.0)))
                return
            time.sleep(0.01)

    def _on_cmd(self, vehicle: int, msg: bytes) -> None:
        """A vehicle's command; then try the tick.  Under the SingleThreadedExecutor, whose every
        wake-up rebuilds the wait set, every command already queued is taken too (FleetNode.drain:
        one wake-up for a burst).  The EventsExecutor has an event per message anyway, and the
        commands come one by one as each process's agents finish: draining the n subscriptions at
        each of them took n takes a command, at n = 64 about 3200 a tick, 7 of the simulator's 13
        ms a tick."""
        self._take_cmd(vehicle, msg)
        if self._drain_commands:
            for j, sub in enumerate(self.cmd_subs):
                self.drain(sub, lambda m, j=j: self._take_cmd(j, m))
        self._try_advance()

    def _take_cmd(self, vehicle: int, msg: bytes) -> None:
        got = self.decode(f"cmd{vehicle}", f"command for uav_{vehicle}", codec.decode_cmd, msg, vehicle, self.p.dt_s)
        if got is None:
            return
        tick, u = got
        # a paced tick not sent yet (_pending_publish) has no command of its own: one stamped with
        # it is forged
        if self.phase != "running" or vehicle not in self.world.live or tick != self.world.tick \
                or self._pending_publish:
            return
        self._cmds[vehicle] = u

    def _try_advance(self, late_ok: bool = False) -> None:
        """Advance once every live command of this tick is in and the tick's round is decided.

        The agents solve a round tick only with that round's assignment, so the simulator
        waits for it too before recording the tick; if the allocator is silent it records
        the latest it has (``late_ok``, from the timer), and does not wait again at the round's
        later ticks, which the agents, past ``MissionParams.agent_wait_s``, solve with the last
        assignment they have (each tick of a silent allocator's round cost partition_timeout_s).
        """
        # paced (realtime), tick k + 1 waits for its wall time after k was advanced: whatever
        # calls this meanwhile (a command repeated, an assignment, a departure) has nothing to advance
        if self.phase != "running" or self.assignment is None or self._pending_publish:
            return
        w = self.world
        # fewer commands than live vehicles not lost (lost ones may have left live already): not
        # all in, without going through the fleet at each of the n commands of a tick
        if len(self._cmds) < len(w.live) - len(w.lost) or not all(i in self._cmds for i in w.live if i not in w.lost):
            return
        rnd = self.p.round_of(self.world.tick)
        if rnd not in self.assignments and rnd not in self._late_rounds and not late_ok \
                and not self.gone(codec.ALLOCATOR):
            self._round_pending = True
            return
        self._advance()

    def _advance(self) -> None:
        w = self.world
        rnd = self.p.round_of(w.tick)
        if rnd not in self.assignments:
            self._late_rounds.add(rnd)
        exit_of = self.assignments.get(rnd, self.assignment)
        w.exit_of = np.where(exit_of >= 0, exit_of, -1)
        self._round_pending = False
        w.advance(self._cmds)
        self._cmds = {}                    # used up: the next tick's are waited for from none
        self._stream_rows()
        if w.tick % MAP_EVERY_TICKS == 0 or w.finished:
            self._publish_map()
        if w.finished:
            self._publish_tick()
            self._finish(interrupted=False)
            return
        if not w.live:
            self.get_logger().error(f"no live vehicle left at tick {w.tick}: the mission ends")
            self.exit_code = NO_VEHICLE_LEFT
            self._finish(interrupted=True)
            return
        if self.p.realtime:
            self._pending_publish = True
        else:
            self._publish_tick()

    def _on_timer(self) -> None:
        now = time.monotonic()
        # the silences are judged on the clock that leaves out this process's own stalls
        awake = self.awake_time()
        if self.phase == "startup":
            missing = self._fleet_ready()
            if missing:
                self._ready_since = None
                if now - self._t_start > self.p.startup_timeout_s:
                    self.get_logger().error(f"startup timeout: still missing {', '.join(missing)}")
                    self._finish(interrupted=True)
                    self.exit_code = START_UP_FAILED
                return
            if self._ready_since is None:
                self._ready_since = now
            if now - self._ready_since >= SETTLE_S or self._tick_writers_matched():
                self.phase = "running"
                self._t_run = now
                self.get_logger().info("fleet ready: tick 0")
                self._publish_tick()
            return
        if self.phase != "running":
            return
        if self._pending_publish:
            if now - self._t_run >= self.world.tick * self.p.dt_s:
                self._pending_publish = False
                self._publish_tick()
            return
        waited = awake - self._sent_at if self._sent_at is not None else 0.0
        silent = [i for i in self.world.live_ids() if i not in self._cmds] if waited > RESEND_S else []
        # a fleet whose ticks take long anyway (hundreds of vehicles on a few cores) is not asked
        # again while it is still working on the tick; the median, so that one stalled tick does
        # not put the next resend off
        if silent and waited > 4.0 * statistics.median(self._tick_s or [0.0]):
            self._resend_tick(silent)
        # judged from the tick's sending, as the agents judge theirs (from their row's): they give
        # up after agent_wait_s, half of it, and their commands come then; counted from those, a
        # silent allocator's round had cost agent_wait_s + partition_timeout_s
        if self._round_pending and awake - self._tick_awake > self.p.partition_timeout_s:
            self.warn("lateround", f"tick {self.world.tick}: no assignment for round "
                       f"{self.p.round_of(self.world.tick)} within {self.p.partition_timeout_s} s; "
                       f"recording the latest one")
            self._try_advance(late_ok=True)
            return
        if self._tick_awake is not None and awake - self._tick_awake > self.p.partition_timeout_s:
            silent = [i for i in self.world.live_ids() if i not in self._cmds]
            if self.assignment is None:
                if now - self._t_run > self.p.startup_timeout_s:
                    self.get_logger().error(f"no assignment from {topics.ALLOCATOR_NODE} within "
                                            f"{self.p.startup_timeout_s} s: aborting the mission")
                    self.exit_code = START_UP_FAILED
                    self._finish(interrupted=True)
                else:
                    self.warn("noassign", "no assignment yet; waiting for the allocator")
                return
            for i in silent:
                self.get_logger().error(f"uav_{i} silent for {self.p.partition_timeout_s} s at tick "
                                        f"{self.world.tick} (no exit of its process reported): declared lost")
                self.world.mark_lost(i)
            self._advance()

    def on_departure(self, role: int, index: int, status: int) -> None:
        """A node's process exited (its host's orchestrator says so) or it left on its own.

        Not while this process is being stopped (``stop_requested``): run_fleet.py signals the
        simulator before the others, so a node leaving then leaves with the mission, and an agent
        would otherwise be named lost in the interrupted mission's summary (4 of 14 Ctrl-C or
        SIGTERM missions did)."""
        if self.stop_requested:
            return
        w = self.world
        if role == codec.AGENT:
            if self.phase == "startup":
                self.get_logger().error(f"{topics.agent_node_name(index)} left during start-up "
                                        f"(exit status {status}): aborting the mission")
                self.exit_code = START_UP_FAILED
                self._finish(interrupted=True)
            elif self.phase == "running" and index in w.live and index not in w.lost:
                self.get_logger().error(f"uav_{index}: its agent's process exited (status {status}) at tick "
                                        f"{w.tick}: declared lost")
                w.mark_lost(index)
                self._try_advance()
        elif role == codec.ALLOCATOR and self.phase == "running":
            self.get_logger().warning(f"the allocator left (exit status {status}): allocation rounds "
                                      f"are not waited for until an allocator is heard again")
            self._try_advance()

    def diagnostic_values(self) -> dict:
        w = self.world
        # a paced tick not sent yet waits for the wall clock, not for anyone
        waiting = self.phase == "running" and not self._pending_publish
        return {"ticks_done": w.tick, "live": len(w.live), "lost": len(w.lost),
                "waiting_for": ",".join(f"uav_{i}" for i in w.live_ids()
                                        if i not in self._cmds and i not in w.lost) if waiting else ""}

    # -- end of mission ------------------------------------------------------------------
    def summary(self, interrupted: bool) -> dict:
        out = mission_summary(self.p, self.scenario, self.world, interrupted)
        # the simulator's process CPU from tick 0 sent to the last (FleetNode.loop_cpu)
        out["loop_cpu"] = self.loop_cpu()
        return out

    def _finish(self, interrupted: bool) -> None:
        if self.phase == "done":
            return
        self.phase = "done"
        if not self.world.finished or interrupted:
            self.status_pub.publish(codec.encode_status_cdr(self.world.tick, codec.ABORTED, self.world.live_ids()))
        # the final status tells every node to leave: make sure it is delivered first
        self.status_pub.wait_for_all_acked(Duration(seconds=2.0))
        self.write_outputs(interrupted)
        m = self.world.metrics()
        self.get_logger().info(f"mission {'interrupted' if interrupted else 'complete'} at tick "
                               f"{self.world.tick}: Expl {m['expl_pct']:.1f} %, min separation "
                               f"{m['min_separation_m']:.2f} m, mean d_exit {m['d_exit_mean_m']}")
        self.done = True

    def _stream_rows(self) -> None:
        if self._csv is not None:
            self._csv.append(self.world.rows[self._rows_written:])
            self._rows_written = len(self.world.rows)

    def write_outputs(self, interrupted: bool) -> None:
        if not self.out_dir:
            return
        self._stream_rows()
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        write_json(self.summary(interrupted), Path(self.out_dir) / "summary.json")

    def on_shutdown(self, code: int) -> None:
        if self.phase != "done":
            self.phase = "done"
            self.write_outputs(interrupted=True)


def main(args=None) -> int:
    return run_node(lambda: FleetSim(), args)


if __name__ == "__main__":
    exit_now(main())
