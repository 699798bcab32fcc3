"""The lawnmower peer of configuration L: what a user would otherwise reach for.

The field is split into one strip per vehicle along x; each strip is flown boustrophedon
(lanes along y, ``lawnmower_spacing_m`` apart, spread evenly across the strip) by the same
vehicle model under the same limits (eq. 3), steered by a pure-pursuit law.  Strips are
matched to vehicles by least total distance from each start to its strip's nearest entry
corner (scipy's ``linear_sum_assignment``).  The pattern is not collision-aware and does not
look at the map; it leaves its strip when Algorithm 1's T_safe says it is time to go home,
and from then on flies the MPC with the exit terms at full weight (as configuration A),
so it ends at the same exits as every other configuration.

Choices (the paper has no such baseline): lane spacing 5 m, because a straight pass leaves a
graded swath whose integral is r_max = 5 m and the fastest 180-degree turn at 1 m/s under
Table 2's limits shifts the vehicle by about 5 m; cruise at v_max on lanes and turns alike;
lanes run from r_max / 2 inside the field edge, so that a turn starts before the edge.
"""
from __future__ import annotations

import math

import numpy as np

from fleet_core.dynamics import feasible_interval, step, wrap_angle
from fleet_core.params import MissionParams

STEER_MARGIN = 0.7          # of the time-optimal turn rate: one-second steps overshoot at 1


def strip_lanes(strip: int, n_strips: int, p: MissionParams) -> np.ndarray:
    """x of the lanes of strip ``strip`` (m): evenly spread, about lawnmower_spacing_m apart."""
    width = p.field_size_m / n_strips
    m = max(int(round(width / p.lawnmower_spacing_m)), 1)
    return strip * width + (np.arange(m) + 0.5) * width / m


def boustrophedon(lanes: np.ndarray, start_low: bool, p: MissionParams) -> np.ndarray:
    """Waypoints (2 per lane, shape (2 m, 2)) flying ``lanes`` in order, alternating direction."""
    lo, hi = 0.5 * p.r_max, p.field_size_m - 0.5 * p.r_max
    pts = []
    low = start_low
    for x in lanes:
        ends = (lo, hi) if low else (hi, lo)
        pts += [(x, ends[0]), (x, ends[1])]
        low = not low
    return np.array(pts, dtype=float)


def _entries(strip: int, n_strips: int, p: MissionParams) -> list[np.ndarray]:
    """The four ways into a strip: from either outer lane, at either end."""
    lanes = strip_lanes(strip, n_strips, p)
    return [boustrophedon(order, low, p) for order in (lanes, lanes[::-1]) for low in (True, False)]


def assign_patterns(starts: np.ndarray, p: MissionParams) -> list[np.ndarray]:
    """Each vehicle's waypoint pattern: strips matched to starts by least total entry distance."""
    # here, not at the top: only configuration L's agents need scipy (uav_agent.core.needs_scipy)
    from scipy.optimize import linear_sum_assignment

    starts = np.asarray(starts, float)[:, :2]
    n = starts.shape[0]
    options = [_entries(s, n, p) for s in range(n)]
    cost = np.array([[min(np.hypot(*(o[0] - x)) for o in options[s]) for s in range(n)] for x in starts])
    rows, cols = linear_sum_assignment(cost)
    out: list[np.ndarray] = [np.zeros((0, 2))] * n
    for v, s in zip(rows, cols):
        out[v] = min(options[s], key=lambda o: np.hypot(*(o[0] - starts[v])))
    return out


class PurePursuit:
    """Steers along a waypoint polyline; keeps its progress so it never turns back."""

    def __init__(self, waypoints: np.ndarray, p: MissionParams):
        self.wp = np.asarray(waypoints, float)
        self.p = p
        self.seg = 0                 # the segment being flown; the vehicle first flies to wp[0]
        self.entered = False

    def _carrot(self, xy: np.ndarray) -> np.ndarray:
        look = self.p.lawnmower_lookahead_m
        if not self.entered:
            if np.hypot(*(self.wp[0] - xy)) > look:
                return self.wp[0]
            self.entered = True
        while self.seg < len(self.wp) - 1:
            a, b = self.wp[self.seg], self.wp[self.seg + 1]
            ab = b - a
            t = float(np.clip(np.dot(xy - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
            along = (1.0 - t) * np.hypot(*ab)           # left on this segment from the projection
            if along > look or self.seg == len(self.wp) - 2:
                return a + ab * min(t + look / max(np.hypot(*ab), 1e-12), 1.0)
            self.seg += 1
        return self.wp[-1]

    def command(self, state: np.ndarray) -> np.ndarray:
        """Input (u_v, u_omega) for one tick: v to v_max, the turn rate to the carrot's bearing."""
        p = self.p
        carrot = self._carrot(state[:2])
        err = float(wrap_angle(math.atan2(carrot[1] - state[1], carrot[0] - state[0]) - state[3]))
        # the fastest turn rate from which the heading can still settle on the bearing: the
        # turn rate changes by at most domega_max per s, and a rate w takes w^2 / (2 domega_max)
        # rad to bring to 0 (a plain proportional law overshoots and loops, measured)
        w_des = math.copysign(min(p.omega_max, STEER_MARGIN * math.sqrt(2.0 * p.domega_max * abs(err))), err)
        av, bv = feasible_interval(np.array([state[2]]), p.v_min, p.v_max, p.dv_max, p.dt_s)
        aw, bw = feasible_interval(np.array([state[4]]), -p.omega_max, p.omega_max, p.domega_max, p.dt_s)
        u_v = float(np.clip((p.v_max - state[2]) / p.dt_s, av[0], bv[0]))
        u_w = float(np.clip((w_des - state[4]) / p.dt_s, aw[0], bw[0]))
        return np.array([u_v, u_w])

    def predict(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """This tick's input and the states (Hp + 1, 5) the law flies over the horizon
        (rolled out on a copy, so that predicting does not advance this pilot's progress)."""
        p = self.p
        u0 = self.command(state)
        ghost = PurePursuit(self.wp, p)
        ghost.seg, ghost.entered = self.seg, self.entered
        states = np.zeros((p.hp_steps + 1, 5))
        states[0] = state
        states[1] = step(state, u0, p)
        for k in range(1, p.hp_steps):
            states[k + 1] = step(states[k], ghost.command(states[k]), p)
        return u0, states
