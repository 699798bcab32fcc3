"""A stop asked for while a node process is still importing.

A node process spends its first second or two importing numpy, rclpy and the planner's
libraries before :func:`uav_msgs_py.node_main.run_nodes` installs its own handlers.  Until
then Python's default SIGINT handler raises KeyboardInterrupt wherever the main thread is,
and when that is inside code the interpreter runs for itself (an import lock's weakref
callback, a ``__del__``) the exception is printed as "Exception ignored in ..." and dropped:
the process carries on starting as if nobody had asked.  run_fleet.py then waits out its
SIGINT grace (2 s) for a child that is busy building its node, and stops it with SIGTERM.

Each node module imports this module before anything heavy.  Its handler raises
KeyboardInterrupt as the default one does (an import stops where it is) and also keeps the
signal, so that run_nodes, once it takes over, sees that the process was asked to stop.
"""
from __future__ import annotations

import signal
import threading

asked: int | None = None      # the first SIGINT received before run_nodes took over


def _on_signal(signum: int, _frame) -> None:
    global asked
    if asked is None:
        asked = signum
    raise KeyboardInterrupt


def take() -> int | None:
    """The signal received before now, if any (forgotten once taken)."""
    global asked
    got, asked = asked, None
    return got


# only over Python's own handler (not over a SIGINT the process was started ignoring, nor over
# a handler someone chose), and only from the main thread, the one signal.signal accepts.  A
# process that merely imports a node module (pytest, a benchmark) keeps its Ctrl-C: the
# handler raises as the default one does, and nothing but run_nodes reads what it kept.
if threading.current_thread() is threading.main_thread() and \
        signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _on_signal)
