"""What a supervised child process needs: to die with its parent and to be stopped in order."""
from __future__ import annotations

import os
import signal
import time
from typing import Callable, Sequence

# after SIGINT, after SIGTERM, after SIGKILL (s)
STOP_GRACE_S = (2.0, 1.5, 1.0)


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
