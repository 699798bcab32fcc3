"""Algorithm 1's time bounds (paper §6.2 step 2, and eq. 11 which prices reallocation by them).

One formula for the agents' weighting, the lawnmower's departure and the allocator's
reachability penalty and comfortable-only rule.
"""
from __future__ import annotations


def time_bounds(distance, v_opt: float, f_safe: float, t_margin: float):
    """``(T_danger, T_safe)`` in s for a distance (m, a number or a numpy array):
    T_danger = d / v_opt, the time to fly there at the preferred speed, and
    T_safe = f_safe T_danger + T_margin, from when on the vehicle must head home."""
    t_danger = distance / v_opt
    return t_danger, f_safe * t_danger + t_margin
