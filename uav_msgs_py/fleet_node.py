"""What every fleet node shares: rate-limited warnings and decode-or-drop, exit bookkeeping,
departures (who left the mission, and saying so when leaving) and ``/diagnostics``."""
from __future__ import annotations

import os
import re
import socket
import time
import traceback

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message

from std_msgs.msg import Int32MultiArray, String

from . import codec, qos, topics

WARN_EVERY_S = 2.0
# after bytes in another representation failed to deserialise on a topic, the next ones are
# dropped unread for this long: rclpy's type support prints two lines on stderr for each
# failure, which no rate limit of ours reaches (a peer sending such garbage filled the logs)
OTHER_RETRY_S = WARN_EVERY_S
_AGENT_NAME = re.compile(topics.agent_node_name(0).replace("0", r"\d+"))
DIAGNOSTICS_EVERY_S = 1.0
# a wait for the next tick longer than this is reported as WARN on /diagnostics
SLOW_TICK_S = 2.0
# a gap longer than this between two readings of FleetNode.awake_time is a spell the node did not
# run; every fleet node reads it from a timer of its own at least twice as often
STALL_S = 0.5
# how long a process's leaving nodes wait, all together, for their departures' acknowledgements
# (node_main.run_nodes): a killed process's reader never gives one, its participant staying on the
# graph until its lease runs out
DEPARTURE_ACK_S = 1.0


def _refuse_sim_time(params) -> SetParametersResult:
    for prm in params:
        if prm.name == "use_sim_time" and prm.value:
            return SetParametersResult(successful=False, reason="use_sim_time stays false on fleet nodes: "
                                       "their times are the validated tick stamps of the fleet's messages")
    return SetParametersResult(successful=True)


class Undeserialisable(codec.MessageError):
    """Bytes in another representation that rclpy could not deserialise either."""


def decode_payload(fn, msg, *args, other: bool = True):
    """``fn(msg, *args)``, a decoder of uav_msgs_py.codec; for the bytes of a raw subscription in a
    representation the codec does not read (codec.OtherRepresentation), the message rclpy
    deserialises from them, decoded, unless ``other`` is false.  MessageError when either fails
    (Undeserialisable when rclpy does)."""
    try:
        return fn(msg, *args)
    except codec.OtherRepresentation as exc:
        if not other:
            raise codec.MessageError(f"{exc}, not tried: one failed to deserialise less than "
                                     f"{OTHER_RETRY_S:.0f} s ago") from exc
        try:
            typed = deserialize_message(msg, exc.msg_type)
        except Exception as err:          # noqa: BLE001 - whatever the type support raises on bad bytes
            raise Undeserialisable(f"{exc}, not deserialisable: {err}") from err
        return fn(typed, *args)


class NoQosEventsNode(Node):
    """A Node whose publishers and subscriptions (its own ``/parameter_events`` and rclpy's
    ``/clock`` one included) carry no QoS event handlers unless given some: what every fleet node, run_fleet.py's own and
    the in-process harness's are built on (why: :data:`uav_msgs_py.qos.NO_PUBLISHER_EVENTS`)."""

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        kwargs.setdefault("event_callbacks", qos.NO_PUBLISHER_EVENTS)
        return super().create_publisher(msg_type, topic, qos_profile, **kwargs)

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        kwargs.setdefault("event_callbacks", qos.NO_SUBSCRIPTION_EVENTS)
        return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)


class FleetNode(NoQosEventsNode):
    """A Node with ``done`` / ``exit_code`` for :func:`uav_msgs_py.node_main.run_node`.

    No fleet node uses rclpy's ``use_sim_time``: with it, rclpy subscribes to ``/clock`` itself
    and builds a ``Time`` from every message inside the executor, where a stamp with a negative
    ``sec`` raises and ends the node (any participant on the domain could send one).  The fleet
    never reads a node's ROS clock: its times are the tick stamps of its own messages, which
    the codec validates; timers run on the steady clock.  Setting ``use_sim_time`` to true (a
    parameter service call from anywhere on the domain) is refused with that reason.
    """

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        if self.get_parameter("use_sim_time").value:      # from a parameter file or -p
            self.get_logger().warning("use_sim_time:=true ignored: fleet nodes keep their clock off /clock")
            self.set_parameters([Parameter("use_sim_time", value=False)])
        self.add_on_set_parameters_callback(_refuse_sim_time)
        # called when the node becomes done (run_nodes: its loop looks at the nodes at once)
        self.when_done = None
        self.done = False
        self.exit_code = 0
        # set by run_nodes when this process gets SIGINT or SIGTERM: it is leaving with the rest of
        # its mission, so what it hears meanwhile (the others leaving too) is not news of a failure
        self.stop_requested = False
        self._warned: dict[str, float] = {}
        self._other_failed: dict[str, float] = {}     # key -> when rclpy last failed on its bytes
        self.last_tick = -1               # the latest simulator tick heard (heard_tick)
        self._heard_at: float | None = None    # when (awake_time s)
        self._awake_read: float | None = None  # awake_time's last reading (monotonic s)
        self._asleep_s = 0.0              # the spells this node did not run, in all (s)
        self.dropped = 0                  # messages dropped as malformed (decode)
        self.longest_wait_s = 0.0         # the longest wait between two ticks heard (awake_time s)
        # [first tick heard, the process's CPU s then, latest tick heard, CPU s then] (heard_tick)
        self._tick_cpu: list | None = None
        self.departed: dict[tuple[int, int], int] = {}   # (role, index) -> exit status, as heard
        self._me: tuple[int, int] | None = None
        self.mission_id: str | None = None                # this node's mission (join_departures)
        self._mission_param: str | None = None
        self._departure_pub = None
        self._diag_pub = None

    @property
    def done(self) -> bool:
        """Whether this node has finished its part (its exit status in ``exit_code``)."""
        return self._done

    @done.setter
    def done(self, value: bool) -> None:
        self._done = value
        if value and self.when_done is not None:
            self.when_done()

    def log_start(self, message: str) -> None:
        """The node's line at the end of its start-up.

        Usually also the process's first rclpy log call, which costs 30 ms where the fleet's
        imports are loaded: rclpy looks up each log call's caller with ``inspect.getframeinfo``,
        and the first lookup has ``inspect`` map every loaded module to its file (numpy, SciPy,
        CasADi, numba, rclpy: 31.8 ms, then 0.2 ms a call; AMD EPYC, calibration 10 ms).  Without it, the
        allocator's first line was its round 0 assignment: tick 0 of the quick start took 41 ms,
        of which the allocator spent 29 in that log call while every agent waited for the round."""
        self.get_logger().info(message)

    # -- callbacks that cannot take the process down ------------------------------------
    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        return super().create_subscription(msg_type, topic, self._guarded(callback), qos_profile, **kwargs)

    def create_timer(self, timer_period_sec, callback, **kwargs):
        return super().create_timer(timer_period_sec, self._guarded(callback), **kwargs)

    def _guarded(self, fn):
        """``fn`` as a callback of this node: an unexpected exception ends this node only (exit
        status 1, logged with its traceback), not the process and the other nodes it may share
        with (``run_nodes``); a failed node's callbacks do nothing afterwards."""
        def callback(*args):
            if self.done and self.exit_code != 0:
                return None
            try:
                return fn(*args)
            except Exception:                 # noqa: BLE001 - anything a bug can raise
                self.get_logger().error("callback failed, leaving:\n" + traceback.format_exc())
                self.exit_code, self.done = 1, True
                return None
        return callback

    def awake_time(self) -> float:
        """``time.monotonic()`` less every spell longer than STALL_S in which this node ran no
        callback: its process stopped (SIGSTOP, a debugger, a suspended VM), starved of CPU, or
        busy in one long callback.  The clock of every "silent for" judgement of the fleet
        (a vehicle declared lost, a peer or an allocator no longer waited for, the simulator
        given up): what arrived while the node could not read it is read before anyone is judged
        silent.  Measured: the simulator stopped 5 s with partition_timeout_s 3 declared lost,
        on waking, a vehicle whose command was waiting unread in its queue."""
        now = time.monotonic()
        if self._awake_read is not None and now - self._awake_read > STALL_S:
            self._asleep_s += now - self._awake_read
        self._awake_read = now
        return now - self._asleep_s

    def warn(self, key: str, text: str, every_s: float = WARN_EVERY_S) -> None:
        """Log a warning at most once per ``every_s`` for each ``key`` (per topic, per peer)."""
        now = time.monotonic()
        if now - self._warned.get(key, -1e9) >= every_s:
            self._warned[key] = now
            self.get_logger().warning(text)

    def unchanged(self, key: str, what: str, held, got) -> bool:
        """Whether ``got`` may be taken for the mission's ``what``, which a mission never changes
        (its exits, its vehicles' starts): yes for the first (``held`` None) and for the same
        again (a latched message read anew); a different one is dropped with a warning.  It can
        only come from another simulator on the domain (which the simulators report and end
        their missions for) or a stranger, and would redirect a fleet in flight."""
        if held is None or all(np.array_equal(a, b) for a, b in zip(held, got, strict=True)):
            return True
        self.warn(key, f"dropped {what} unlike the ones this mission started with (another simulator "
                  f"on the ROS domain?)")
        return False

    def decode(self, key: str, what: str, fn, *args):
        """``fn(*args)`` (:func:`decode_payload`), or None after a rate-limited warning if the
        message is malformed.  Bytes in another representation go to rclpy at most once per
        ``OTHER_RETRY_S`` for each ``key`` after one failed there."""
        # the clock is read only for a key whose bytes rclpy failed on: not for every message
        other = key not in self._other_failed or time.monotonic() - self._other_failed[key] >= OTHER_RETRY_S
        try:
            return decode_payload(fn, *args, other=other)
        except codec.MessageError as exc:
            if isinstance(exc, Undeserialisable):
                self._other_failed[key] = time.monotonic()
            self.dropped += 1
            self.warn(key, f"dropped {what}: {exc}")
            return None

    def drain(self, sub, handle, limit: int = 10_000) -> None:
        """Hand ``handle`` every message already queued on ``sub``, in arrival order.

        The executor takes one message per wake-up, and each wake-up rebuilds the wait set of
        every entity of the node (about 1 ms here); on a topic every vehicle writes each tick
        that made an agent's cost per tick grow with the fleet.  Called from the
        subscription's callback, this takes the rest of a burst at once, through the handle
        rclpy's own executor takes messages with (if that internal API is ever missing, the
        executor simply delivers them one by one, as before).
        """
        try:
            with sub.handle:
                for _ in range(limit):
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
                    if got is None:
                        return
                    handle(got[0])
        except (AttributeError, InvalidHandle):
            return

    def follow_status(self, msg, n_vehicles: int, n_ticks: int) -> tuple[int, int, list[int]] | None:
        """Decode a status of a node that may join a running mission (the allocator, a
        recorder): (tick, phase, live ids), or None after a warning if it is malformed or out of
        turn.  The simulator's status comes tick after tick: the first one believed must be a
        running tick of the mission, then only the same tick or the next."""
        got = self.decode("status", "status", codec.decode_status, msg, n_vehicles)
        if got is None:
            return None
        tick, phase, _ = got
        last = self.last_tick
        if not ((phase == codec.RUNNING and 0 <= tick < n_ticks) if last < 0 else last <= tick <= last + 1):
            self.warn("statustick", f"dropped status for tick {tick} (phase {phase}) after tick {last}")
            return None
        self.heard_tick(tick)
        return got

    def readers_among(self, topic: str, names: set[str]) -> set[str]:
        """The nodes of ``names`` that subscribe to ``topic`` (from the ROS graph).

        Start-up checks ask who reads a topic, not how many: a viewer, a recorder or
        ``ros2 topic echo`` subscribing early must not pass for a fleet node that is not
        there yet (tick 0's reliable volatile messages would then be lost to it).
        """
        return {e.node_name for e in self.get_subscriptions_info_by_topic(topic)} & names

    def group_readers(self, topic: str, names: set[str]) -> tuple[set[str], int]:
        """The agents of ``names`` that read ``topic``, and by how many readers.

        An agent reads ``/fleet/coop_update`` and ``/fleet/status`` with subscriptions of its
        own, or, in a process that runs several agents (``uav_agent.group``), through the one
        subscription a topic that process shares among them: an agent counts as a reader when
        some fleet agent's reader of the topic lives in its DDS participant (the first 12 bytes
        of an endpoint's GID), which its own writer of ``/fleet/coop_update`` names (every agent
        writes it).  Two graph queries whatever the fleet's size: asking for each agent's
        participant by its command topic instead took one query per agent, each building rclpy
        objects for every endpoint, and at n = 64 the agents' checks before tick 0 cost a second
        of CPU."""
        readers = self.get_subscriptions_info_by_topic(topic)
        own = {e.node_name: bytes(e.endpoint_gid) for e in readers}
        by_prefix = {bytes(e.endpoint_gid)[:12]: bytes(e.endpoint_gid) for e in readers
                     if _AGENT_NAME.fullmatch(e.node_name)}
        writers = None
        covered, used = set(), set()
        for name in names:
            if name in own:
                covered.add(name)
                used.add(own[name])
                continue
            if writers is None:
                writers = {e.node_name: bytes(e.endpoint_gid)[:12]
                           for e in self.get_publishers_info_by_topic(topics.COOP)}
            shared = by_prefix.get(writers.get(name))
            if shared is not None:
                covered.add(name)
                used.add(shared)
        return covered, len(used)

    def writers_among(self, topic: str, names: set[str]) -> set[str]:
        """The nodes of ``names`` that publish ``topic`` (from the ROS graph)."""
        return {e.node_name for e in self.get_publishers_info_by_topic(topic)} & names

    def watch_simulator(self, sim_timeout_s: float, startup_timeout_s: float) -> None:
        """Leave (exit code 4) when the simulator stops ticking: no status for ``sim_timeout_s``
        once the mission runs, or none at all within ``startup_timeout_s``."""
        self._sim_timeout = sim_timeout_s
        self._startup_timeout = startup_timeout_s
        self._born = self.awake_time()
        self.create_timer(0.25, self._check_simulator, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def heard_tick(self, tick: int) -> None:
        """The simulator's tick ``tick`` was heard (a legal status): the watchdog's evidence that
        the simulator lives, and the tick later messages are judged against."""
        now = self.awake_time()
        if tick != self.last_tick:
            if self._heard_at is not None:
                self.longest_wait_s = max(self.longest_wait_s, now - self._heard_at)
            cpu = time.process_time()
            if self._tick_cpu is None:
                self._tick_cpu = [tick, cpu, tick, cpu]
            else:
                self._tick_cpu[2:] = tick, cpu
        self._heard_at = now
        self.last_tick = tick

    def loop_cpu(self) -> dict | None:
        """The CPU seconds of this node's process (every thread: rclpy, Fast DDS, the node's own
        work, and any other node of the process) from the first simulator tick this node heard
        to the latest (:meth:`heard_tick`); None before any.  With the process's identity, so
        that nodes sharing a process (uav_agent.group, the in-process fleet) are counted once
        when the fleet's CPU is added up (fleet_launch.bench)."""
        if self._tick_cpu is None:
            return None
        first, cpu0, last, cpu1 = self._tick_cpu
        return {"first_tick": first, "last_tick": last, "process_cpu_s": cpu1 - cpu0,
                "host": socket.gethostname(), "pid": os.getpid()}

    def _check_simulator(self) -> None:
        now = self.awake_time()             # read every 0.25 s: what tells a stall from a quiet spell
        if self.done:
            return
        if self._heard_at is None:
            if now - self._born > self._startup_timeout:
                self.get_logger().error(f"no tick from the simulator within {self._startup_timeout:.0f} s: leaving")
                self.exit_code, self.done = 4, True
        elif now - self._heard_at > self._sim_timeout:
            self.get_logger().error(f"the simulator's clock stopped: no tick for {self._sim_timeout:.0f} s "
                                    f"after tick {self.last_tick}; leaving")
            self.exit_code, self.done = 4, True

    def accept_assignment(self, msg, p, upto_tick: int):
        """An allocator's broadcast as (round, exit of every vehicle), or None after a rate-limited
        warning: malformed, or not an allocation round up to ``upto_tick`` (``p``: the mission's
        MissionParams).  A legal one also means the allocator is there (:meth:`back`)."""
        got = self.decode("assignment", "assignment", codec.decode_assignment, msg, p.n_vehicles, p.exits_count)
        if got is None:
            return None
        rnd = got[0]
        if not p.is_round(rnd) or rnd > upto_tick:
            self.warn("assignround", f"dropped assignment for round {rnd}: not an allocation round up to "
                      f"tick {upto_tick}")
            return None
        self.back(codec.ALLOCATOR)
        return got

    # -- departures --------------------------------------------------------------------
    def mission_id_parameter(self) -> str:
        """The ``mission_id`` parameter ('' when not given), declared on first use.

        The orchestrator that starts the simulator draws the mission's id and hands it to every
        node it starts (run_fleet.py); the simulator announces it as its own id.  Nodes started
        without it (on another host, in-process) take the first simulator identity they hear."""
        if self._mission_param is None:
            value = self.declare_parameter("mission_id", "", ParameterDescriptor(
                description="the mission's id, 16 lowercase hex digits ('': the simulator draws one, the other "
                            "nodes take the simulator's from /fleet/simulator); departures of other missions "
                            "are ignored", read_only=True)).value
            if value and not codec.MISSION_ID.fullmatch(value):
                raise ValueError(f"mission_id={value!r}: 16 lowercase hex digits, or '' (the simulator's)")
            self._mission_param = value
        return self._mission_param

    def join_departures(self, n_vehicles: int, me: tuple[int, int] | None = None,
                        mission_id: str | None = None) -> None:
        """Hear who leaves the mission (``/fleet/departures``, latched: also those who left
        before this node came), and with ``me`` = (role, index) say so when this node leaves
        (:meth:`announce_departure`).  Each departure of this mission is handed once to
        :meth:`on_departure`.

        The mission is ``mission_id`` (the simulator's own), else the ``mission_id`` parameter,
        else the id of the first simulator identity heard on ``/fleet/simulator``.  A departure
        stamped with another mission's id is ignored: a second mission started on the domain
        ends at once (fleet_sim), and its orchestrator's news of its simulator's exit had reached
        this mission's agents, which left; their mission then ended with no vehicle left instead
        of naming the other mission.  An unstamped departure (from a sender that did not know its
        mission) counts for every mission, as before."""
        self._n_departures = n_vehicles
        self._me = me
        self.mission_id = mission_id or self.mission_id_parameter() or None
        if self.mission_id is None:
            self.create_subscription(String, topics.SIMULATOR, self._on_mission, qos.LATCHED_READER)
        self.create_subscription(Int32MultiArray, topics.DEPARTURES, self._on_departure_msg, qos.DEPARTURES)
        if me is not None:
            self._departure_pub = self.create_publisher(Int32MultiArray, topics.DEPARTURES, qos.DEPARTURES)

    def _on_mission(self, msg: String) -> None:
        got = self.decode("simulator", "simulator identity", codec.decode_simulator, msg)
        if got is not None and self.mission_id is None:
            self.mission_id = got["id"]

    def _on_departure_msg(self, msg: Int32MultiArray) -> None:
        got = self.decode("departure", "departure", codec.decode_departure, msg, self._n_departures)
        if got is None:
            return
        role, index, status, mission = got
        if mission is not None and self.mission_id is not None and mission != self.mission_id:
            self.warn("othermission", f"ignored the departure of {codec.departed_node(role, index)} (exit status "
                      f"{status}) of mission {mission}: this is mission {self.mission_id}")
            return
        if (role, index) == self._me or (role, index) in self.departed:
            return                         # an earlier incarnation of this node, or heard already
        self.departed[(role, index)] = status
        self.get_logger().info(f"{codec.departed_node(role, index)} left (exit status {status})")
        self.on_departure(role, index, status)

    def on_departure(self, role: int, index: int, status: int) -> None:
        """A node left the mission (its process exited, as its host's orchestrator saw, or it
        said so itself).  Nodes override this."""

    def gone(self, role: int, index: int = 0) -> bool:
        """Whether that node was reported gone (and has not been heard from since)."""
        return (role, index) in self.departed

    def back(self, role: int, index: int = 0) -> None:
        """A node reported gone is heard from again (a restarted allocator)."""
        self.departed.pop((role, index), None)

    def announce_departure(self, status: int) -> None:
        """Say that this node leaves, with its exit status.  A node leaving because the mission is
        over (done, status 0) has nothing to announce.

        It does not wait for the readers: run_nodes waits once for all of its nodes
        (:meth:`wait_departure_acked`) before the process leaves, and a node dropped while the
        others go on keeps its publisher, and the sample's repair, until then.  When each node
        waited here, a process of k agents after a simulator crash took k seconds to leave (the
        dead simulator's reader never answering), one agent after another."""
        if self._departure_pub is None or (self.done and status == 0):
            return
        try:
            self._departure_pub.publish(codec.encode_departure(*self._me, status, self.mission_id))
        except (InvalidHandle, RuntimeError):
            pass

    def wait_departure_acked(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` until every reader has acknowledged this node's departure (at
        once when it announced none: its publisher has nothing unacknowledged)."""
        if self._departure_pub is None or timeout_s <= 0.0:     # a Duration below 0 waits for ever
            return
        try:
            self._departure_pub.wait_for_all_acked(Duration(seconds=timeout_s))
        except (InvalidHandle, RuntimeError):
            pass

    # -- /diagnostics --------------------------------------------------------------------
    def start_diagnostics(self, hardware_id: str) -> None:
        """Publish this node's state on ``/diagnostics`` about once a second (wall time)."""
        self._hardware_id = hardware_id
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)
        self.create_timer(DIAGNOSTICS_EVERY_S, self.publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def diagnostic_values(self) -> dict[str, object]:
        """Node-specific figures for ``/diagnostics`` (nodes extend this)."""
        return {}

    def diagnostic_state(self) -> tuple[bytes, str]:
        """(level, message): ERROR once the node failed, WARN while a tick is overdue or a
        node was reported gone, OK otherwise."""
        if self.done and self.exit_code != 0:
            return DiagnosticStatus.ERROR, f"left with exit status {self.exit_code}"
        waiting = 0.0 if self._heard_at is None or self.done else self.awake_time() - self._heard_at
        if waiting > SLOW_TICK_S:
            return DiagnosticStatus.WARN, f"waiting {waiting:.1f} s for tick {self.last_tick + 1}"
        if self.departed:
            gone = ", ".join(codec.departed_node(r, i) for r, i in sorted(self.departed))
            return DiagnosticStatus.WARN, f"gone: {gone}"
        return DiagnosticStatus.OK, "done" if self.done else "running"

    def publish_diagnostics(self) -> None:
        level, message = self.diagnostic_state()
        values = {"tick": self.last_tick, "dropped_malformed": self.dropped,
                  "longest_tick_wait_s": round(self.longest_wait_s, 3), **self.diagnostic_values()}
        status = DiagnosticStatus(level=level, name=self.get_fully_qualified_name(), message=message,
                                  hardware_id=self._hardware_id,
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()      # wall time, as diagnostics are
        try:
            self._diag_pub.publish(msg)
        except InvalidHandle:
            pass

    def on_shutdown(self, code: int) -> None:
        """Called once by run_node before the node is destroyed."""
