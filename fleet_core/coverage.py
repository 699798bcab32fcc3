"""Time-budgeted coverage plans (configuration G) and the protocol's coverage ceiling.

The sensor model of §4.1 leaves a graded swath: a straight pass at distance d from a cell
raises it to f_expl(d).  Parallel lanes s apart therefore give every cell the level of its
nearest lane, and a mission's Expl (READING_NOTES) is the mean of those levels over the
grid.  Two questions follow, both answered here on the project's own grid metric:

* **The ceiling** (:func:`ceiling`): the best Expl that ``total_length`` metres of straight
  lanes can reach on the field, whatever their spacing, with no turns, no transit and no leg
  home.  For 4 vehicles x 300 s x v_max = 1 m/s on 78 m: 1200 m of lanes.
* **A plan per vehicle** (:func:`fleet_plans`): the field's lanes (along y or along x, at a
  spacing chosen per mission) are joined into one boustrophedon (:func:`snake`), and that path
  is cut into consecutive pieces, one per vehicle (:func:`split_snake`): each piece may begin
  and end in mid-lane and is flown in either direction, so a vehicle joins the lanes near where
  it is and leaves them near its exit, and the cuts are placed (dynamic programming) to cover
  the most path with every vehicle's legs, piece and turns within what it can fly by the end,
  ``plan_speed (T - reserve)`` metres.  Lanes are joined by half circles of diameter s, which at
  s >= 5 m the vehicle flies at 1 m/s within Table 2's turn rate (0.4 of 0.5 rad/s).  Spacing,
  orientation and the snake's starting end are chosen by the Expl the fleet's plans reach,
  estimated on the grid.

Where the paper is silent (it has no such plan): lanes are spread evenly over the field's
width, their ends s/2 inside the edge so that the turns stay inside the field; vehicles follow
one another along the snake in the order that matches them to equal pieces at least cost (all
orders were tried on seeds 1-10: 0.5 point more of planned Expl for four times the time); the
cuts lie on a grid of about 2 m along the snake.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .grid import ExplorationGrid

TURN_POINTS = 9            # samples of each half-circle turn
# The share of a plan's length that its vehicle flies in the plan's time, for the estimate that
# chooses spacing and orientation: vehicles planned at 1 m/s flew 0.90-0.94 m/s on average (the
# start, the MPC's weave about its lane, its wider turns).  With lanes joined where the vehicles
# are (split_snake), 0.93 chose 6 m lanes in 13 of seeds 1-20 and reached 69.6 %; 0.85 kept to
# 6.5 m and reached 69.2 %; 1.0 chose as 0.93 did.
PLAN_EFFICIENCY = 0.93


def _grid_coverage(points: np.ndarray, field: float, d_grid: float, r_max: float,
                   base: np.ndarray | None = None) -> float:
    """Expl (%) of a map that starts as ``base`` (empty by default) and sees a vehicle at each
    of ``points`` (N, 2)."""
    grid = ExplorationGrid(field, d_grid, r_max)
    if base is not None:
        grid.G[:] = np.asarray(base, float).reshape(grid.n, grid.n)
    grid.sweep(points)
    return grid.coverage_pct()


def lane_offsets(width: float, spacing: float) -> np.ndarray:
    """Positions across the field of lanes about ``spacing`` apart, spread evenly (m)."""
    m = max(int(round(width / spacing)), 1)
    return (np.arange(m) + 0.5) * width / m


def _arc_lengths(path: np.ndarray) -> np.ndarray:
    """Cumulative length (m) of a polyline at each of its points, 0 first."""
    seg = np.hypot(*np.diff(path, axis=0).T) if len(path) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _at(path: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (k, 2) of a polyline at arc lengths ``s`` (clamped to its ends)."""
    return np.column_stack([np.interp(s, cum, path[:, 0]), np.interp(s, cum, path[:, 1])])


def _sample(polyline: np.ndarray, step: float, length: float | None = None) -> np.ndarray:
    """Points every ``step`` m along a polyline, up to ``length`` m of it (all by default)."""
    pts = np.asarray(polyline, float)
    if len(pts) < 2:
        return pts.copy()
    cum = _arc_lengths(pts)
    end = cum[-1] if length is None else min(length, cum[-1])
    return _at(pts, cum, np.arange(0.0, end + 1e-9, step))


def ceiling(field: float, d_grid: float, r_max: float, total_length: float,
            spacings: np.ndarray | None = None) -> tuple[float, float]:
    """The protocol's ideal Expl (%) and the lane spacing (m) that reaches it.

    ``total_length`` metres of straight lanes across a square field of side ``field``, the
    lanes spread evenly at each candidate spacing and flown in order until the length runs out,
    no turns, no transit; the best spacing of ``spacings`` (default 1 m to 4 r_max by 0.25 m).
    """
    if spacings is None:
        spacings = np.arange(1.0, 4.0 * r_max + 1e-9, 0.25)
    best = (0.0, float(spacings[0]))
    for s in spacings:
        left = float(total_length)
        pts = []
        for x in lane_offsets(field, float(s)):
            if left <= 0.0:
                break
            run = min(left, field)
            ys = np.arange(0.0, run + 1e-9, 0.25 * d_grid)
            pts.append(np.column_stack([np.full(ys.size, x), ys]))
            left -= run
        cov = _grid_coverage(np.concatenate(pts) if pts else np.zeros((0, 2)), field, d_grid, r_max)
        if cov > best[0] + 1e-12:
            best = (cov, float(s))
    return best


@dataclass(frozen=True)
class PlanSettings:
    """What a plan needs of the mission (SI units): the field, the sensor, the plan's speed
    and the time kept in reserve before the end, and the spacings to try."""

    field: float
    d_grid: float
    r_max: float
    plan_speed: float
    reserve_s: float
    spacings: tuple[float, ...]
    turn_radius: float = 0.0      # what a change of heading costs, in metres per radian

    @staticmethod
    def from_params(p) -> "PlanSettings":
        """Configuration G's settings from the mission's parameters (fleet_core.params)."""
        spacings = tuple(float(s) for s in np.arange(p.g_spacing_min_m, p.g_spacing_max_m + 1e-9, 0.5))
        # a change of heading costs the arc it takes at the cruise speed and half the turn rate
        # (the rate ramps at domega_max): 4 m per radian with Table 2
        return PlanSettings(p.field_size_m, p.d_grid, p.r_max, p.g_plan_speed_factor * p.e_cruise_speed,
                            p.g_reserve_s, spacings, p.e_cruise_speed / (0.5 * p.omega_max))


def _angle(a, b):
    """Absolute difference of headings (rad), in [0, pi]."""
    return np.abs((np.asarray(a) - b + np.pi) % (2.0 * np.pi) - np.pi)


def snake(lanes: np.ndarray, vertical: bool, spacing: float, field: float, start_low: bool) -> np.ndarray:
    """Waypoints of the field's lanes flown one after the other, in the order of their offsets,
    from the low end (``start_low``) or the high end of the first: one boustrophedon over the
    whole field.  A lane runs from s/2 to ``field`` - s/2 (s = ``spacing``) and each pair is
    joined by a half circle between them, beyond the end just reached."""
    lo, hi = 0.5 * spacing, field - 0.5 * spacing
    order = np.sort(np.asarray(lanes, float))
    pts = []
    low = start_low
    for k, c in enumerate(order):
        a, b = (lo, hi) if low else (hi, lo)
        pts += [(c, a), (c, b)]
        if k + 1 < len(order):
            nxt = order[k + 1]
            mid, rad = 0.5 * (c + nxt), 0.5 * abs(nxt - c)
            sign = 1.0 if not low else -1.0          # bulge beyond the end just reached
            side = math.copysign(1.0, nxt - c)
            for th in np.linspace(0.0, math.pi, TURN_POINTS)[1:-1]:
                pts.append((mid - side * rad * math.cos(th), b - sign * rad * math.sin(th)))
        low = not low
    arr = np.array(pts, float)
    return arr if vertical else arr[:, ::-1]


def split_snake(path: np.ndarray, positions: np.ndarray, exits: np.ndarray, budget: float,
                radius: float, headings=None, step: float = 2.0) -> list[np.ndarray]:
    """One polyline per vehicle (its position first, its exit last): consecutive pieces of
    ``path``, one per vehicle, as long together as the budget allows.

    A piece may begin and end anywhere along the path, in mid-lane too, and is flown in either
    direction, so a vehicle joins the lanes where they pass near it and leaves them near its
    exit; a piece costs its length plus the legs from the vehicle onto it and from it to the exit,
    and the turns those take (``radius`` metres per radian: from the heading onto the leg, from
    the leg onto the path, and from the path onto the leg home).  Vehicles follow one another
    along the path in the order scipy's ``linear_sum_assignment`` gives for equal pieces; the cut
    points (every ``step`` m of the path) are then chosen by dynamic programming to cover the
    most path length with every vehicle's cost within ``budget`` metres.  Where the budgets cannot
    cover the path, pieces leave gaps between them; a vehicle that cannot afford any flies home.
    """
    from scipy.optimize import linear_sum_assignment
    n = len(positions)
    cum = _arc_lengths(path)
    sig = np.arange(0.0, cum[-1] + 1e-9, step)
    if cum[-1] - sig[-1] > 1e-9:
        sig = np.append(sig, cum[-1])
    k = len(sig)
    pts = _at(path, cum, sig)
    ahead = _at(path, cum, np.minimum(sig + 0.5, cum[-1])) - _at(path, cum, np.maximum(sig - 0.5, 0.0))
    tangent = np.arctan2(ahead[:, 1], ahead[:, 0])

    def entry(v, backwards):
        leg = pts - positions[v]
        dist = np.hypot(leg[:, 0], leg[:, 1])
        if radius <= 0.0:
            return dist
        bearing = np.arctan2(leg[:, 1], leg[:, 0])
        turn = _angle(tangent + (np.pi if backwards else 0.0), bearing)
        if headings is not None:
            turn = turn + _angle(bearing, float(headings[v]))
        return dist + radius * turn

    def leave(v, backwards):
        leg = exits[v] - pts
        dist = np.hypot(leg[:, 0], leg[:, 1])
        if radius <= 0.0:
            return dist
        # the turn off the path onto the leg home: a piece that ends past its exit and doubles
        # back pays for its hairpin (seed 64: counted as a quarter turn, it made a vehicle late)
        bearing = np.arctan2(leg[:, 1], leg[:, 0])
        return dist + radius * np.where(dist > 1e-9, _angle(tangent + (np.pi if backwards else 0.0), bearing), 0.0)

    costs = [(entry(v, False), entry(v, True), leave(v, False), leave(v, True)) for v in range(n)]
    edges = np.linspace(0, k - 1, n + 1).astype(int)
    equal = np.array([[min(f[edges[b]] + hf[edges[b + 1]], r[edges[b + 1]] + hb[edges[b]])
                       for b in range(n)] for f, r, hf, hb in costs])
    rows, cols = linear_sum_assignment(equal)
    order = np.empty(n, int)
    order[cols] = rows                      # piece b is flown by vehicle order[b]
    # a piece [a, c] is no longer than the budget, so only cuts a within a band behind c are
    # looked at: row j of the band is a = c - j (a quarter of the field's pairs on 78 m)
    width = min(int(budget // step) + 2, k)
    cut = np.arange(k)[None, :] - np.arange(width)[:, None]
    inside = cut >= 0
    cut = np.maximum(cut, 0)
    length = sig[None, :] - sig[cut]        # [a, c] -> the piece's length
    reach = np.zeros(k)                     # most length covered by the pieces so far ending by each cut
    back = []
    for b in range(n):
        fwd, rev, home_fwd, home_rev = costs[order[b]]
        forward = fwd[cut] + length + home_fwd[None, :]
        backward = rev[None, :] + length + home_rev[cut]
        ok = inside & (np.minimum(forward, backward) <= budget)
        value = np.where(ok, reach[cut] + length, -np.inf)
        # the smallest a (the last band row) among equals, as a search over all a would give
        row = width - 1 - np.argmax(value[::-1], axis=0)
        best = value[row, np.arange(k)]
        used = best > reach                 # else the vehicle flies no piece and goes home
        here = np.where(used, best, reach)
        reach = np.maximum.accumulate(here)
        where = np.maximum.accumulate(np.where(here == reach, np.arange(k), 0))
        back.append((row, used, where, forward <= backward))
    pieces = [None] * n
    c = int(back[-1][2][k - 1])
    for b in range(n - 1, -1, -1):
        row, used, _, forwards = back[b]
        a = c - int(row[c]) if used[c] else c
        if used[c]:
            pieces[b] = (a, c, bool(forwards[row[c], c]))
        if b:
            c = int(back[b - 1][2][a])
    paths: list[np.ndarray] = [None] * n
    for b, v in enumerate(order):
        if pieces[b] is None:
            paths[v] = np.array([positions[v], exits[v]], float)
            continue
        a, c, forwards = pieces[b]
        inner = (cum > sig[a] + 1e-9) & (cum < sig[c] - 1e-9)
        piece = np.vstack([pts[a], path[inner], pts[c]])
        paths[v] = np.vstack([positions[v], piece if forwards else piece[::-1], exits[v]])
    return paths


def fleet_plans(positions: np.ndarray, exits: np.ndarray, remaining: float, st: PlanSettings,
                open_lanes=None, base: np.ndarray | None = None,
                keep: dict | None = None, headings=None) -> tuple[list[np.ndarray], dict]:
    """Each vehicle's coverage plan and what was chosen (spacing, orientation, estimated Expl).

    ``positions`` (n, 2) where the vehicles are, ``exits`` (n, 2) where each must end,
    ``remaining`` the time left (s).  ``open_lanes(vertical, lanes)`` (optional) keeps only the
    lanes still worth flying (a replan in mid-mission); by default all are.  ``base``: the map so
    far, which the estimate of each choice starts from (an empty map by default); ``headings``
    (n,) the vehicles' headings (rad), whose turns onto the legs the pieces' costs count.  ``keep``: an
    earlier plan's choice (its ``spacing_m`` and ``lanes_along``), kept instead of searched, so
    that a replan re-divides the same lanes rather than crossing the ones flown.
    """
    positions = np.asarray(positions, float)[:, :2]
    exits = np.asarray(exits, float)[:, :2]
    best = None
    # a replan keeps the lanes, but may fly only every other open one: when the time left cannot
    # cover all of them, wider lanes spread it over every region still open (a lost vehicle's too)
    choices = [(s, v, 1) for s in st.spacings for v in (True, False)] if keep is None else \
        [(keep["spacing_m"], keep["lanes_along"] == "y", thin) for thin in (1, 2)]
    # a plan is flown slower than planned (the MPC weaves about its lanes and widens its
    # turns): the estimate counts only the share of each plan a vehicle gets through
    reach = PLAN_EFFICIENCY * st.plan_speed * max(remaining, 0.0)
    budget = st.plan_speed * max(remaining - st.reserve_s, 0.0)
    tried = set()
    for spacing, vertical, thin in choices:
        lanes = lane_offsets(st.field, spacing)
        if (len(lanes), vertical, thin) in tried:
            continue                                # two spacings round to one set of lanes
        tried.add((len(lanes), vertical, thin))
        actual = st.field / len(lanes)              # lanes are spread evenly over the field
        if open_lanes is not None:
            lanes = open_lanes(vertical, lanes)[::thin]
        for start_low in (True, False) if len(lanes) else (True,):
            if len(lanes):
                path = snake(lanes, vertical, actual, st.field, start_low)
                # a 2 m cut grid, coarser on large fields, keeps the programme to about 600 cuts
                step = max(2.0, float(_arc_lengths(path)[-1]) / 600.0)
                paths = split_snake(path, positions, exits, budget, st.turn_radius, headings, step)
            else:
                paths = [np.array([q, e]) for q, e in zip(positions, exits)]
            pts = np.concatenate([_sample(p, 0.25 * st.d_grid, reach) for p in paths])
            cov = _grid_coverage(pts, st.field, st.d_grid, st.r_max, base)
            if best is None or cov > best[0] + 1e-9:
                best = (cov, paths, {"spacing_m": float(spacing), "lanes_along": "y" if vertical else "x",
                                     "every_nth_lane": thin, "estimated_expl_pct": cov})
    return best[1], best[2]


class PlanTracker:
    """Progress along one vehicle's plan and the reference points ahead of it."""

    def __init__(self, path: np.ndarray):
        self.path = np.asarray(path, float)
        self.cum = _arc_lengths(self.path)
        self.s = 0.0
        # the plan's corners sharper than a sampled half-circle turn's (pi / (TURN_POINTS - 1)
        # a vertex): where a leg meets the lanes, which the vehicle flies round, not through
        seg = np.diff(self.path, axis=0)
        heading = np.arctan2(seg[:, 1], seg[:, 0]) if len(seg) else np.zeros(0)
        turn = _angle(heading[1:], heading[:-1]) if len(heading) > 1 else np.zeros(0)
        sharp = turn > 2.0 * math.pi / (TURN_POINTS - 1)
        self._corner_s = self.cum[1:-1][sharp]
        self._corner_rad = turn[sharp]

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    @property
    def left(self) -> float:
        """Length (m) of the plan still ahead of the progress."""
        return self.length - self.s

    def point(self, s: np.ndarray) -> np.ndarray:
        return _at(self.path, self.cum, np.clip(s, 0.0, self.length))

    def corners_ahead(self) -> float:
        """Sum of the sharp corners' angles (rad) still ahead of the progress."""
        return float(self._corner_rad[self._corner_s > self.s].sum())

    def advance(self, xy: np.ndarray, window: float) -> float:
        """Move the progress to the nearest point of the plan within ``window`` m ahead of it
        (never back: a vehicle pushed aside resumes where it left, it does not skip lanes)."""
        if len(self.path) < 2:
            return self.s
        s = np.arange(self.s, min(self.s + window, self.length) + 1e-9, 0.25)
        pts = self.point(s)
        self.s = float(s[int(np.argmin(np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1])))])
        return self.s
