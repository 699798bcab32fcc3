"""Where vehicles sharing an exit loiter at the end of the mission.

A vehicle cannot hover, and vehicles at one exit must stay out of each other's danger zone,
so they cannot all aim at its centre.  A vehicle alone at its exit aims at the exit (the
paper's reference ball around it).  The k > 1 vehicles assigned to one exit (a *group*) each
aim at their own loiter point: k points evenly spread on a circle of radius
``slot_spacing_m / (2 sin(pi / k))`` about the exit (3.1 m for a pair), with a reference
ball of ``slot_ball_m`` (0.5 m) around each.

* The points are fanned out a quarter turn either side of the direction in which the group
  lies (seen from the exit), so that vehicles arriving together from one side split to both
  sides instead of queueing, and are matched to the members by least total distance.
* They are fixed once, when the group's homing begins (the first tick at which some member's
  Algorithm 1 no longer gives exploration its full weight, counting the settling time), and
  kept while the group stays the same.
* Members plan (Algorithm 1 and phi_mt's reference) to arrive ``slot_settle_s`` (20 s) early.
* Once its point is fixed, a member weights Phi_mf by ``slot_pull`` (5).  At the last step,
  eq. 5's pull between two vehicles is at most 0.18 per m (its steepest, at 6 m); 5 x W_mf =
  0.24 per m exceeds it, so a partner can no longer push a vehicle off its point.

Each member evaluates this with its own state and its partners' positions predicted from
their paths of the previous tick (exact to 1e-7 m), so they agree without any message.

Measured on the way (6 vehicles, 3 exits of capacity 2, config D, seeds 1-4; worst distance to
the exit at the end): fixed points towards +x, 1 m ball: 4.3 m (the second to arrive was
pushed 2.2 m off its point); a ring anywhere on which they could sit: 5.5 m (pairs orbited
without settling); points fixed at the first approach (at tick 0, as many start near their
exit): 4.8 m; points fixed at homing, 0.5 m ball: 4.4 m; with a pull of 3: 4.2 m, and of 5
with points 3.1 m out: 3.66 m, no pair closer than 6.5 m.
"""
from __future__ import annotations

import math

import numpy as np

def slot_radius(k: int, spacing: float) -> float:
    """Radius of the circle of k loiter points (0 for a vehicle alone)."""
    if k <= 1:
        return 0.0
    return spacing / (2.0 * math.sin(math.pi / k))


def group_aims(exit_xy: np.ndarray, positions: np.ndarray, spacing: float) -> np.ndarray:
    """Loiter points (k, 2) of a group, row i for the member at ``positions[i]``.

    The k points are spread from a quarter turn off the direction in which the group lies;
    members are matched to them by least total distance (scipy's assignment; ties broken by
    order, i.e. vehicle id).
    """
    from scipy.optimize import linear_sum_assignment
    positions = np.asarray(positions, dtype=float)
    exit_xy = np.asarray(exit_xy, dtype=float)
    k = positions.shape[0]
    rho = slot_radius(k, spacing)
    d = positions.mean(axis=0) - exit_xy
    base = math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-6 else 0.0
    ang = base + 0.5 * math.pi + 2.0 * math.pi * np.arange(k) / k
    points = exit_xy + rho * np.column_stack([np.cos(ang), np.sin(ang)])
    cost = np.hypot(positions[:, None, 0] - points[None, :, 0], positions[:, None, 1] - points[None, :, 1])
    rows, cols = linear_sum_assignment(cost)
    out = np.empty_like(points)
    out[rows] = points[cols]
    return out
