"""Balancing coefficients C_expl, C_mt, C_mf (paper §6.2, Algorithm 1) per configuration."""
from __future__ import annotations

from dataclasses import dataclass
import math

from fleet_core.params import MissionParams


@dataclass(frozen=True)
class Balance:
    c_expl: float
    c_mt: float
    c_mf: float


def turn_time(heading_error: float, p: MissionParams) -> float:
    """Shortest time (s) to turn by ``heading_error`` (rad) from and back to omega = 0.

    Bang-bang on the turn rate under eq. 3: omega ramps at domega_max, capped at omega_max,
    then ramps down.  With Table 2, 11.3 s for a half turn.
    """
    a, w = p.domega_max, p.omega_max
    dpsi = abs(float(heading_error))
    if a <= 0.0 or w <= 0.0:
        return 0.0 if dpsi == 0.0 else math.inf
    if dpsi <= w * w / a:
        return 2.0 * math.sqrt(dpsi / a)
    return dpsi / w + w / a


def homing_distance(distance: float, heading_error: float, p: MissionParams) -> float:
    """The distance Algorithm 1 is given: in E (``e_turn_aware``), the distance to the exit plus
    what the turn to face it costs: ``v_opt t_turn (1 - cos(e / 2))``, e the heading error, i.e.
    the turn's time (:func:`turn_time`) less the progress made towards the exit meanwhile at the
    mean heading error e / 2 (the whole turn for a half turn, 29 % of it for a quarter turn).

    Algorithm 1's T_danger = d / v_opt assumes the vehicle already faces its exit.  An E vehicle
    cruising away from its exit at 1 m/s needs up to 11 s more to turn back, which T_margin
    (15 s) only just covers: on seed 20 a vehicle still exploring away from its exit 27 s before
    the end turned back too late and ended 1.8 m short.  Elsewhere: the distance, as printed.
    """
    if not p.turn_aware:
        return distance
    e = abs(float(heading_error))
    return distance + p.v_opt * turn_time(e, p) * (1.0 - math.cos(0.5 * e))


def algorithm1(distance: float, remaining: float, p: MissionParams) -> Balance:
    """Algorithm 1 step 3, read as READING_NOTES item 5 says (C_mt equals C_mf).

    ``distance`` is the vehicle's distance to its exit (m), ``remaining`` the remaining
    mission time T (s).
    """
    t_danger, t_safe = p.time_bounds(distance)
    if remaining <= t_danger:
        c_expl, c_m = 0.0, 1.0
    elif remaining <= t_safe:
        span = t_safe - t_danger
        c_expl = (remaining - t_danger) / span
        c_m = (p.c_min * (remaining - t_danger) + t_safe - remaining) / span
    else:
        c_expl, c_m = 1.0, p.c_min
    return Balance(c_expl, c_m, c_m)


def balance(distance: float, remaining: float, p: MissionParams) -> Balance:
    """Coefficients for a configuration of Table 3 (``p.weighting``).

    A: no exploration term, the exit terms at full weight (join the exit at once).
    B: constant weights: every coefficient 1, i.e. the plain Table 2 weights (our reading of
       "weightings ... fixed throughout the mission").
    C (and later configurations built on it): Algorithm 1.
    """
    if not (math.isfinite(distance) and math.isfinite(remaining)):
        raise ValueError("distance and remaining time must be finite")
    if p.weighting == "none":
        return Balance(0.0, 1.0, 1.0)
    if p.weighting == "constant":
        return Balance(1.0, 1.0, 1.0)
    return algorithm1(distance, remaining, p)
