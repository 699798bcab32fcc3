"""The one ``main()`` every node uses: init, spin until done, clean shutdown.

Handles KeyboardInterrupt and ExternalShutdownException as ros2/examples do, never calls
``rclpy.shutdown()`` or ``exit()`` from a callback (the node sets ``done`` instead), and
returns the node's exit code.
"""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


def run_node(factory, args=None) -> int:
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        try:
            node = factory()
        except ValueError as exc:          # invalid parameters: one readable line
            print(f"error: {exc}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not node.done:
            executor.spin_once(timeout_sec=0.1)
        code = node.exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        if node is not None:
            try:
                node.on_shutdown(code)
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return code
