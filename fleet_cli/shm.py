"""Fast DDS's shared-memory segments that dead processes left behind, and their removal.

Each Fast DDS participant on a host puts its outgoing samples in a segment of its own,
``/dev/shm/fastrtps_<16 characters>``, and holds a lock on ``<that name>_el`` (or ``_sl``) for as
long as it lives.  A process that ends without tearing its participant down (SIGKILL, a crash;
the fault tests kill agents on purpose) leaves both files behind, and nothing in Fast DDS 2.14
removes them: 74 such segments of 0.5 MiB, 48 MB of the host's memory, after a few runs of the
test suite here.  eProsima's ``fastdds shm clean`` (not among the PyPI wheels) removes the
segments whose lock nobody holds; :func:`remove_zombie_segments` does the same for
``run_fleet.py``, before a mission starts.  The ports (``fastrtps_port<N>``), a few dozen at the
most, are reused by number and judged by Fast DDS itself: they are left alone.
"""
from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path

SHM_DIR = Path("/dev/shm")
_SEGMENT_LOCK = re.compile(r"fastrtps_[0-9a-z]{16}_(el|sl)")


def _held(lock: Path) -> bool:
    """Whether a live process holds the lock file ``lock`` (flock, as Fast DDS takes it); True
    too for a file that cannot be opened or locked for any other reason: what cannot be judged
    is nobody's to remove."""
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def remove_zombie_segments(shm_dir: Path = SHM_DIR) -> tuple[int, int]:
    """Remove every Fast DDS segment in ``shm_dir`` whose lock file no process holds; returns
    (segments removed, bytes freed).  A participant locks a segment's name before it makes the
    segment: a lock file met in the instant before its lock is taken has no segment yet, and
    only that name goes (the participant keeps its lock and its segment).  Anything that cannot
    be listed or removed is left as it is."""
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return 0, 0
    removed = freed = 0
    for name in names:
        if not _SEGMENT_LOCK.fullmatch(name):
            continue
        lock = shm_dir / name
        if _held(lock):
            continue
        segment = shm_dir / name[:-3]
        try:
            size = segment.stat().st_size
            segment.unlink()
        except OSError:
            size = None
        try:
            lock.unlink()
        except OSError:
            pass
        if size is not None:
            removed += 1
            freed += size
    return removed, freed
