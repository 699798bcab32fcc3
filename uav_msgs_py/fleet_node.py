"""What every fleet node shares: rate-limited warnings and decode-or-drop, exit bookkeeping."""
from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node

from . import codec

WARN_EVERY_S = 2.0


class FleetNode(Node):
    """A Node with ``done`` / ``exit_code`` for :func:`uav_msgs_py.node_main.run_node`."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.done = False
        self.exit_code = 0
        self._warned: dict[str, float] = {}
        self.last_tick = -1               # the latest simulator tick heard (heard_tick)
        self._heard_at: float | None = None    # when (monotonic s)

    def warn(self, key: str, text: str, every_s: float = WARN_EVERY_S) -> None:
        """Log a warning at most once per ``every_s`` for each ``key`` (per topic, per peer)."""
        now = time.monotonic()
        if now - self._warned.get(key, -1e9) >= every_s:
            self._warned[key] = now
            self.get_logger().warning(text)

    def decode(self, key: str, what: str, fn, *args):
        """``fn(*args)``, or None after a rate-limited warning if the message is malformed."""
        try:
            return fn(*args)
        except codec.MessageError as exc:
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

    def writers_among(self, topic: str, names: set[str]) -> set[str]:
        """The nodes of ``names`` that publish ``topic`` (from the ROS graph)."""
        return {e.node_name for e in self.get_publishers_info_by_topic(topic)} & names

    def watch_simulator(self, sim_timeout_s: float, startup_timeout_s: float) -> None:
        """Leave (exit code 4) when the simulator stops ticking: no status for ``sim_timeout_s``
        once the mission runs, or none at all within ``startup_timeout_s``."""
        self._sim_timeout = sim_timeout_s
        self._startup_timeout = startup_timeout_s
        self._born = time.monotonic()
        self.create_timer(0.25, self._check_simulator, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def heard_tick(self, tick: int) -> None:
        """The simulator's tick ``tick`` was heard (a legal status): the watchdog's evidence that
        the simulator lives, and the tick later messages are judged against."""
        self._heard_at = time.monotonic()
        self.last_tick = tick

    def _check_simulator(self) -> None:
        if self.done:
            return
        now = time.monotonic()
        if self._heard_at is None:
            if now - self._born > self._startup_timeout:
                self.get_logger().error(f"no tick from the simulator within {self._startup_timeout:.0f} s: leaving")
                self.exit_code, self.done = 4, True
        elif now - self._heard_at > self._sim_timeout:
            self.get_logger().error(f"the simulator's clock stopped: no tick for {self._sim_timeout:.0f} s "
                                    f"after tick {self.last_tick}; leaving")
            self.exit_code, self.done = 4, True

    def on_shutdown(self, code: int) -> None:
        """Called once by run_node before the node is destroyed."""
