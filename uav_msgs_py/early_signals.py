"""A stop asked for while a node process or a command is still importing.

A node process spends its first second or two importing numpy, rclpy and the planner's
libraries before :func:`uav_msgs_py.node_main.run_nodes` installs its own handlers.  Until
then Python's default SIGINT handler raises KeyboardInterrupt wherever the main thread is,
and when that is inside code the interpreter runs for itself (an import lock's weakref
callback, a ``__del__``) the exception is printed as "Exception ignored in ..." and dropped:
the process carries on starting as if nobody had asked.  run_fleet.py then waits out its
SIGINT grace (2 s) for a child that is busy building its node, and stops it with SIGTERM.

Each node module and each command's module imports this module before anything heavy.  Its
handler raises KeyboardInterrupt as the default one does (an import stops where it is) and
also keeps the signal, so that run_nodes (or run_fleet.py's main), once it takes over, sees
that the process was asked to stop.  A KeyboardInterrupt that nobody catches is printed as one line,
``<program>: interrupted``, instead of the traceback of the import it cut short; the process
still ends as Python ends an interrupted one, by SIGINT (status 130 in a shell).
"""
from __future__ import annotations

import os
import signal
import sys
import threading

asked: int | None = None      # the first SIGINT received before run_nodes (or a command) took over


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


def program() -> str:
    """The name the process was started by: the module of ``python -m uav_agent.node`` (its
    argv[0] is only the file, ``node.py``, which every node package has), else the script's or
    entry point's file name."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and spec.name and spec.name != "__main__":
        return spec.name
    return os.path.basename(sys.argv[0]) or "python"


def _one_line(kind, value, tb) -> None:
    """sys.excepthook: an uncaught KeyboardInterrupt as one line; anything else as before."""
    if issubclass(kind, KeyboardInterrupt):
        print(f"{program()}: interrupted", file=sys.stderr)
    else:
        sys.__excepthook__(kind, value, tb)


# only over Python's own handler (not over a SIGINT the process was started ignoring, nor over
# a handler someone chose), and only from the main thread, the one signal.signal accepts.  A
# process that merely imports a node module (pytest, a benchmark) keeps its Ctrl-C: the
# handler raises as the default one does, nothing but run_nodes and run_fleet.py's main reads
# what it kept, and only an uncaught KeyboardInterrupt loses its traceback.
if threading.current_thread() is threading.main_thread() and \
        signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _on_signal)
    if sys.excepthook is sys.__excepthook__:          # not over a hook someone chose
        sys.excepthook = _one_line
