"""What a supervised child process needs: to die with its parent, to be stopped in order, and to
show its stacks on ``kill -USR1``."""
from __future__ import annotations

import faulthandler
import os
import signal
import time
from typing import Callable, Sequence

# after SIGINT, after SIGTERM, after SIGKILL (s)
STOP_GRACE_S = (2.0, 1.5, 1.0)


def stacks_on_sigusr1(file=None) -> None:
    """``kill -USR1`` prints every thread's stack (to ``file``, default stderr) and the process
    goes on, for as long as it lives.

    faulthandler puts back, when the interpreter finalizes, the disposition it found: had that
    been the default, a USR1 in the last moments of a process (a mission of 30 ticks is over in
    0.1 s, so a test's "mid-mission" signal can land there) ended it with signal 10 after all its
    work was done, and run_fleet.py reported its node failed.  Ignoring the signal first makes
    that disposition "ignore" (which Python's own finalization leaves alone)."""
    signal.signal(signal.SIGUSR1, signal.SIG_IGN)
    faulthandler.register(signal.SIGUSR1, **({} if file is None else {"file": file}), all_threads=True)


def die_with_parent(parent_pid: int | None = None) -> bool:
    """Get SIGTERM when the parent dies, even by SIGKILL (Linux ``PR_SET_PDEATHSIG``).

    Called in the child (before exec, or first thing in a worker).  A child in its own session
    (so that a terminal's Ctrl-C reaches only the parent, which stops the children in order)
    would otherwise outlive a parent killed outright.  Returns False if the parent
    ``parent_pid`` is already gone (the signal would never come).
    """
    try:
        import ctypes
        ctypes.CDLL(None).prctl(1, int(signal.SIGTERM))      # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    return parent_pid is None or os.getppid() == parent_pid


def stop_groups(pids: Sequence[int], alive: Callable[[int], bool],
                grace_s: Sequence[float] = STOP_GRACE_S) -> None:
    """SIGINT, then SIGTERM, then SIGKILL to the process group of each pid still ``alive``,
    each followed by its grace period; returns when none is alive or the last grace ends.

    The SIGKILL step is reached whenever something survived SIGTERM: it is the last of the
    three, not a branch that depends on the others having failed in a particular way.
    """
    for sig, grace in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), grace_s):
        left = [p for p in pids if alive(p)]
        if not left:
            return
        for pid in left:
            try:
                os.killpg(pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(alive(p) for p in left):
            time.sleep(0.02)
