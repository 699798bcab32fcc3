"""Exit assignment (paper §5.2) on a cost matrix, without ROS.

``assign`` is the one entry point; capacities (n_t < n_v) reuse it by repeating each exit's
column up to its capacity, which turns the capacitated problem into one rectangular
assignment solved exactly by ``scipy.optimize.linear_sum_assignment``.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from fleet_core.capacity import within_capacity
from fleet_core.homing import time_bounds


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


def wishlist_assign(costs: np.ndarray, capacities: np.ndarray) -> np.ndarray:
    """The paper's heuristic for n_t < n_v (§5.2).

    Every vehicle wishes for its cheapest exit.  While some exit is over capacity, the
    vehicles wishing for it keep it in the order of their cost for it (cheapest first) up to
    its capacity; each of the others, one after the other, takes its cheapest exit among those
    that still have room (an admissible alternative).  Not optimal in general:
    :func:`assign` is the exact answer.
    """
    r = np.asarray(costs, dtype=float)
    caps = np.asarray(capacities, dtype=np.int64)
    n_v, n_t = r.shape
    if caps.sum() < n_v:
        raise ValueError(f"{n_t} exits with total capacity {int(caps.sum())} cannot take {n_v} vehicles")
    exit_of = r.argmin(axis=1)
    fixed = np.zeros(n_v, dtype=bool)
    while True:
        load = np.bincount(exit_of, minlength=n_t)
        over = np.flatnonzero(load > caps)
        if over.size == 0:
            return exit_of
        j = int(over[0])
        wanting = np.flatnonzero(exit_of == j)
        # the vehicles already placed at j keep it; the rest queue by their cost for it
        queue = sorted(wanting, key=lambda i: (not fixed[i], r[i, j], i))
        keep, move = queue[:caps[j]], queue[caps[j]:]
        fixed[keep] = True
        for i in move:
            load = np.bincount(np.delete(exit_of, i), minlength=n_t)
            room = np.flatnonzero(load < caps)
            exit_of[i] = int(room[np.argmin(r[i, room])])
            fixed[i] = True


def solve(costs: np.ndarray, capacities: np.ndarray, method: str = "exact") -> np.ndarray:
    """The assignment by ``method``: ``exact`` (:func:`assign`) or ``wishlist``."""
    if method == "wishlist":
        return wishlist_assign(costs, capacities)
    return assign(costs, capacities)


def reachability_penalty(distances: np.ndarray, remaining: float, v_opt: float, f_safe: float,
                         t_margin: float) -> np.ndarray:
    """Eq. 11: ``s_ij = ((T_safe - T) / (T_safe - T_danger))^2`` where T < T_safe, else 0.

    T_danger = d_ij / v_opt, T_safe = f_safe T_danger + T_margin, T the remaining time (s).
    """
    t_danger, t_safe = time_bounds(np.asarray(distances, dtype=float), v_opt, f_safe, t_margin)
    s = ((t_safe - remaining) / np.maximum(t_safe - t_danger, 1e-9)) ** 2
    return np.where(remaining >= t_safe, 0.0, s)


# an exit no vehicle can reach in the time left is priced out rather than removed, so that
# the assignment stays feasible when every option is bad
UNREACHABLE = 1e6


def reallocate(rows: np.ndarray, distances: np.ndarray, remaining: float, current: np.ndarray | None,
               capacities: np.ndarray, v_opt: float, v_max: float, f_safe: float, t_margin: float,
               hysteresis: float, method: str = "exact", comfortable_only: bool = False) -> tuple[np.ndarray, dict]:
    """One reallocation round (§5.3) for the vehicles of ``rows`` (n, n_t).

    ``R' = R + S`` (eq. 11).  On top of the paper:

    * an exit farther than ``v_max T`` (out of reach even at full speed) costs UNREACHABLE
      for every vehicle but the one already assigned to it, so no vehicle is ever sent to an
      exit it cannot reach while a reachable one is free;
    * ``comfortable_only`` (configuration E): an exit the vehicle cannot reach within T_safe
      (where eq. 11's s_ij > 0) is priced the same way, its current exit excepted.  A vehicle
      moved late to an exit it can only just reach arrives with no time to settle: 7 of 70
      E missions (seeds 1-70) ended with a vehicle 1.0-2.3 m from its exit, on seed 2 after a
      swap 30 s before the end to an exit 12 m away (s_ij = 0.06, too little to stop it);
    * hysteresis against chatter: the new assignment replaces the current one only if it
      lowers the total of R' by more than ``hysteresis`` times the current total (and the
      current one is still admissible); two near-equal options never alternate.

    Returns the assignment and a dict with the totals, for logs and tests.
    """
    r = np.asarray(rows, dtype=float)
    d = np.asarray(distances, dtype=float)
    caps = np.asarray(capacities, dtype=np.int64)
    cost = r + reachability_penalty(d, remaining, v_opt, f_safe, t_margin)
    out_of_reach = d > v_max * max(remaining, 0.0)
    if comfortable_only:
        out_of_reach |= remaining < time_bounds(d, v_opt, f_safe, t_margin)[1]
    if current is not None:
        out_of_reach[np.arange(len(current)), current] = False
    cost = np.where(out_of_reach, cost + UNREACHABLE, cost)
    best = solve(cost, caps, method)
    info = {"best_total": total_cost(cost, best)}
    if current is None:
        return best, info
    cur = np.asarray(current)
    admissible = np.all(cur >= 0) and within_capacity(cur, caps)
    if admissible:
        cur_total = total_cost(cost, cur)
        info["current_total"] = cur_total
        if info["best_total"] >= cur_total - hysteresis * abs(cur_total):
            return cur.copy(), info
    return best, info
