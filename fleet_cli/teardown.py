"""A bound on tearing the middleware down, for a process whose outputs are already written.

Measured once in some hundreds of missions: the simulator spun for minutes inside Fast DDS's
participant destruction (``DomainParticipant::set_listener``, which waits without a timeout
for a discovery callback in progress to finish) after a complete mission, and run_fleet.py
waited for it.  rclpy (Jazzy) holds the GIL in its destroy and shutdown calls, so while such a
call hangs no Python thread can run: a ``threading.Timer`` bounds a teardown stuck in Python or
in a call that lets the GIL go, and only faulthandler's watchdog, a C thread that needs no
GIL, bounds one stuck in C with the GIL held.  That watchdog prints every thread's stack to
stderr (the node's log: where it hung) and ends the process with status 1, the status a
process that failed to leave cleanly deserves; it cannot choose another.

Once the teardown is done a node process leaves with :func:`exit_now`: what the interpreter would
still do on its way out (taking apart every module and object, then the C++ libraries' static
destructors) is work for a process that is about to vanish, and with the fleet's imports loaded
it took longer than most of a quick start's loop.
"""
from __future__ import annotations

import atexit
import ctypes
import faulthandler
import os
import sys
import threading
from collections.abc import Callable
from typing import NoReturn

# what a teardown may take before the process is ended (s); a clean one takes well under 1 s
TEARDOWN_GRACE_S = 5.0
# how much longer than the Python timer the GIL-free watchdog waits (s): the timer, which
# leaves with the process's own status, goes first whenever it can run at all
WATCHDOG_EXTRA_S = 2.0


def leave_if_stuck(code: int) -> Callable[[], None]:
    """From now on, if the process is still here after TEARDOWN_GRACE_S (read at the call, so
    a test can shorten it), end it: with ``code`` if Python can still run, else (the GIL held
    by a hung call) with status 1 after WATCHDOG_EXTRA_S more, every thread's stack printed to
    stderr.  Call it once everything the process owes is written, just before the teardown;
    the function returned takes the bound back (for a process that goes on after the
    teardown: run_fleet.py's main called from a test)."""
    grace_s = TEARDOWN_GRACE_S

    def leave():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    t = threading.Timer(grace_s, leave)
    t.daemon = True
    t.start()
    # the process's own stderr: sys.stderr may be a test's StringIO, which has no descriptor
    faulthandler.dump_traceback_later(grace_s + WATCHDOG_EXTRA_S, exit=True, file=sys.__stderr__)

    def cancel() -> None:
        t.cancel()
        faulthandler.cancel_dump_traceback_later()
    return cancel


def exit_now(code: int) -> NoReturn:
    """End the process with ``code`` once its work is over, without the interpreter's
    finalization: the ``atexit`` handlers run (a tracer's dump, coverage's data), Python's and C's
    output buffers are flushed, and ``os._exit`` leaves.

    Why: measured, a process that had imported an agent's stack (numba and its LLVM, CasADi,
    SciPy, rclpy) and built a planner took 0.53-0.66 s from its last atexit handler to its end,
    0.34 s of it CPU, against 0.02-0.03 s this way (a bare rclpy process: 0.17-0.18 against
    0.01); through run_fleet.py the agent processes ended 0.86 s after their atexit handlers, and
    run_fleet.py waits for the last.  Call it only where the process would return from its main:
    everything it owes is written and rclpy is shut down, so nothing else needs the teardown."""
    try:
        atexit._run_exitfuncs()       # the one way to run them ahead of the exit
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError, AttributeError):   # closed, or replaced by a caller
                pass
        ctypes.CDLL(None).fflush(None)                        # C stdio (and std::cout, synced to it)
        os._exit(code)
