"""Exit capacities (paper §5.2, n_max): how many vehicles an assignment puts at each exit.

One definition for the allocator (never broadcast an over-capacity assignment), the
simulator (refuse one) and the world's records (occupancy per tick).
"""
from __future__ import annotations

import numpy as np


def occupancy(exit_of: np.ndarray, n_exits: int) -> np.ndarray:
    """Vehicles assigned to each exit (vehicles with -1, lost ones, are not counted)."""
    e = np.asarray(exit_of)
    return np.bincount(e[e >= 0], minlength=n_exits)


def within_capacity(exit_of: np.ndarray, capacities: np.ndarray) -> bool:
    """Whether no exit holds more vehicles than its capacity."""
    caps = np.asarray(capacities)
    return bool(np.all(occupancy(exit_of, len(caps)) <= caps))
