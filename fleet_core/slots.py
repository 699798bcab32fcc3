"""Where vehicles sharing an exit loiter at the end of the mission.

A vehicle cannot hover, and vehicles at one exit must stay out of each other's danger zone,
so they cannot all aim at its centre.  A vehicle alone at its exit aims at the exit (the
paper's reference ball around it).  The k > 1 vehicles assigned to one exit (a *group*) each
aim at their own loiter point, with the same reference ball around it: k points evenly
spread on a circle of radius ``slot_spacing_m / (2 sin(pi / k))`` about the exit (2.9 m for
a pair: with the 1 m ball a vehicle may sit anywhere from 1.9 to 3.9 m from the exit, and a
pair at opposite points is pushed apart by eq. 5 only within that slack).

The points are fanned out a quarter turn either side of the direction in which the group
lies (seen from the exit), so that vehicles arriving together from one side split to both
sides instead of queueing for one point, and matched to the members by least total
distance.  They are fixed once, when the group's homing begins (the first tick at which some
member's Algorithm 1 no longer gives exploration its full weight, counting the settling
time below), and kept while the group stays the same: points that follow the vehicles let a
pair orbit the exit without settling, and points fixed at the start of the mission (many
vehicles start near their exit) bear no relation to the final approach.
Each member evaluates this with its own state and its partners' positions predicted from
their paths of the previous tick (exact to 1e-7 m), so they agree without any message.
Members also plan to arrive ``slot_settle_s`` (20 s) before the end, so that a late partner
does not push the first one outward in the last seconds.

What was measured before this design (6 vehicles, 3 exits of capacity 2, seeds 1-3): fixed
points towards +x: whoever arrived second was pushed 2.2 m off its point; a ring anywhere
on which they could sit: pairs orbited at different speeds and one ended 5.5 m out.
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
