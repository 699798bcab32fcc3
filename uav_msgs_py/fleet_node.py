"""What every fleet node shares: rate-limited warnings and decode-or-drop, exit bookkeeping."""
from __future__ import annotations

import time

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

    def on_shutdown(self, code: int) -> None:
        """Called once by run_node before the node is destroyed."""
