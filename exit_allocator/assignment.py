"""Exit assignment (paper §5.2) on a cost matrix, without ROS.

``assign`` is the one entry point; capacities (n_t < n_v) reuse it by repeating each exit's
column up to its capacity, which turns the capacitated problem into one rectangular
assignment solved exactly by ``scipy.optimize.linear_sum_assignment``.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def assign(costs: np.ndarray, capacities: np.ndarray | None = None) -> np.ndarray:
    """Optimal assignment: ``exit_of[i]`` for each row (vehicle) of ``costs`` (n_v, n_t).

    Minimises the sum of the chosen costs with at most ``capacities[j]`` vehicles per exit
    (1 each by default, the paper's n_t = n_v case).  Raises ValueError when the matrix is
    not finite or the exits cannot take every vehicle.
    """
    r = np.asarray(costs, dtype=float)
    if r.ndim != 2 or not np.all(np.isfinite(r)):
        raise ValueError("cost matrix must be 2-D and finite")
    n_v, n_t = r.shape
    caps = np.ones(n_t, dtype=np.int64) if capacities is None else np.asarray(capacities, dtype=np.int64)
    if caps.shape != (n_t,) or np.any(caps < 0):
        raise ValueError("one non-negative capacity per exit is needed")
    if caps.sum() < n_v:
        raise ValueError(f"{n_t} exits with total capacity {int(caps.sum())} cannot take {n_v} vehicles")
    cols = np.repeat(np.arange(n_t), np.minimum(caps, n_v))
    rows, slot = linear_sum_assignment(r[:, cols])
    exit_of = np.full(n_v, -1, dtype=np.int64)
    exit_of[rows] = cols[slot]
    return exit_of


def total_cost(costs: np.ndarray, exit_of: np.ndarray) -> float:
    ok = np.asarray(exit_of) >= 0
    return float(np.asarray(costs)[np.flatnonzero(ok), np.asarray(exit_of)[ok]].sum())
