"""Cost terms of the agent's MPC (paper eq. 5, 7, 8-9, 10) and their normalisation.

Each elementwise formula is written once with an ``ops`` backend (numpy or CasADi).  The
numpy evaluator :func:`evaluate` scores a batch of candidate input sequences at once.

Normalisation (§6.1, Table 1 missing; READING_NOTES item 6).  Each weight is
``W = k w`` with ``k`` chosen so the unweighted worst case of its term is about 1:

* ``k_coll = 1 / Hp``: the worst case of eq. 5 for one neighbour is a penalty of ~1 at each
  of the Hp steps.  Per neighbour rather than per fleet, so avoidance does not weaken as the
  fleet grows (``k_coll_norm = fleet``, the paper preset, divides by n_v - 1 as well).
* ``k_expl = d_grid^2 / (v_max Hp dt r_max + r_max^2 (pi/2 - 2/pi))``: the best possible
  gain of eq. 7 is a straight pass at v_max over fresh ground.  A pass leaves a graded swath
  whose integral across the path is r_max, plus the integral of f_expl over one disc,
  r_max^2 (pi/2 - 2/pi), for the two half-disc caps; divided by the cell area to count in
  cells.
* ``k_mv = 1 / (Hp max(v_max - v_opt, v_opt - v_min)^2)``, ``k_momega = 1 / (Hp omega_max^2)``:
  the largest speed error and turn rate held over the horizon.
* ``k_mt = 1 / (Hp (v_max + v_opt) dt)``: at step t the vehicle is at most
  (v_max + v_opt) t dt from the reference, and eq. 9 divides by t.
* ``k_mf = 1 / (v_max Hp dt)``: the largest change of the distance to the ball that one
  horizon's inputs can make.  The literal worst case, the field diagonal (1 / 110 m with
  Table 2), was measured too weak: on seed 1 in configuration C two of four vehicles reached
  their exit on time but overshot it, ending 2.1 m and 3.9 m away, because the speed and
  turn-rate terms outweighed the terminal pull near the exit; with the horizon's reach
  every vehicle ends within 1 m.  ``k_mf_norm = diagonal`` (the paper preset) takes the literal one.
* ``k_track = 1 / (Hp r_max^2)`` (G): the plan-tracking term, squared distance to the plan's
  reference point at each step, is 1 when the whole horizon runs r_max off the plan (a swath's
  half width: the lane is then not covered).
* ``k_d = 1 / (Hp dist^2)`` with dist the eq. 13 mean vehicle-to-exit distance at the start,
  and ``k_u = 1 / (Hc (dv_max^2 + domega_max^2))`` (eq. 10).

Choices where the paper is silent: sums over the horizon run over steps 1..Hp (step 0 is
fixed by the current state and would only add a constant); phi_mt's 1/t uses the step
index t = 1..Hp (item 4); the reference trajectory stops at the exit instead of flying
through it.  When the mission ends inside the horizon, the steps after T_end are not
counted in any term and Phi_mf is taken at the step of T_end: what happens after the end
does not matter, and where the vehicle is at T_end is what the mission is judged on.
Counting them was measured to fling vehicles out of their exit in the last seconds (the
speed and turn-rate terms of 16 post-mission steps outweighed loitering at the exit).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from fleet_core.dynamics import rollout
from fleet_core.grid import f_expl, footprint_reach
from fleet_core.ops import NUMPY
from fleet_core.params import MissionParams

from .weighting import Balance


@dataclass(frozen=True)
class Weights:
    """W = k w of §6.1 for each term (k derived in this module's docstring)."""

    coll: float
    expl: float
    mv: float
    momega: float
    mt: float
    mf: float
    u: float
    track: float

    @staticmethod
    def from_params(p: MissionParams) -> "Weights":
        hp, dt = p.hp_steps, p.dt_s
        swath = p.v_max * hp * dt * p.r_max + p.r_max**2 * (math.pi / 2 - 2 / math.pi)
        k_expl = p.d_grid**2 / swath
        dv = max(p.v_max - p.v_opt, p.v_opt - p.v_min)
        coll_terms = hp * max(p.n_vehicles - 1, 1) if p.k_coll_norm == "fleet" else hp
        mf_reach = math.hypot(p.field_size_m, p.field_size_m) if p.k_mf_norm == "diagonal" else p.v_max * hp * dt
        return Weights(
            coll=p.w_coll / coll_terms,
            expl=p.w_expl * k_expl,
            mv=p.w_mv / (hp * dv**2),
            momega=p.w_momega / (hp * p.omega_max**2),
            mt=p.w_mt / (hp * (p.v_max + p.v_opt) * dt),
            mf=p.w_mf / mf_reach,
            u=p.w_u / (p.hc_steps * (p.dv_max**2 + p.domega_max**2)),
            track=p.g_track_weight / (hp * p.r_max**2) if p.tracks_plan else 0.0,
        )


def k_d(mean_distance: float, p: MissionParams) -> float:
    """Normalisation of eq. 10's distance term from eq. 13's mean distance (m)."""
    return 1.0 / (p.hp_steps * max(mean_distance, 1.0) ** 2)


def mean_distance(positions: np.ndarray, exits: np.ndarray) -> float:
    """Eq. 13: mean distance between every vehicle and every exit."""
    d = np.linalg.norm(np.asarray(positions)[:, None, :2] - np.asarray(exits)[None, :, :2], axis=-1)
    return float(d.mean())


def speed_reference(c_expl, p: MissionParams, v_home: float | None = None):
    """Reference speed of phi_mv (eq. 8): v_opt; in configuration E, ``e_cruise_speed`` while
    exploring, blended back to v_opt as Algorithm 1's C_expl falls.

    Why E flies faster: a pass explores a swath of about r_max per metre flown, so coverage
    per second grows with speed, and v_opt = 0.7 m/s leaves 30 % of v_max unused.  Back to v_opt
    for homing, because a vehicle that comes in at 1 m/s overshoots its exit: with the cruise
    speed held to the end (and used for Algorithm 1's and eq. 11's T_danger), seed 1 left two
    vehicles 3.6 and 4.4 m from their exits; blended, every vehicle of seeds 1-7 ended within
    0.7 m.  Also tried for E and dropped, no gain beyond the seed-to-seed spread on seeds 1-7:
    counting cells under peers' predicted paths as explored, a pull of the horizon's end toward
    the nearest unexplored cell, Hp = 30, T_margin = 5 s (which also cost 2.7-5.1 m misses).

    ``v_home`` (E with ``e_timed_homing``): the speed homing blends back to instead of v_opt,
    the speed of phi_mt's reference trajectory (:func:`reference_speed`).  Homing at v_opt, a
    vehicle that turned home with time to spare arrived early at 0.7 m/s, could not hold the
    1 m ball with Hc = 2 and circled out of it (seed 60: at its exit 9 s early, 2.3 m off at
    the end).
    """
    if not p.cruises:
        return p.v_opt
    home = p.v_opt if v_home is None else v_home
    return home + (p.e_cruise_speed - home) * c_expl


def collision_penalty(d, p: MissionParams, ops=NUMPY):
    """Eq. 5 summand with READING_NOTES items 1-2: ``(1 - tanh((d - beta) alpha)) / 2``.

    alpha = 6 / (d_safe - d_danger), beta = (d_danger + d_safe) / 2; exactly 0 beyond d_safe.
    """
    alpha = 6.0 / (p.d_safe - p.d_danger)
    beta = 0.5 * (p.d_danger + p.d_safe)
    return ops.where(d > p.d_safe, 0.0, 0.5 * (1.0 - ops.tanh((d - beta) * alpha)))


def barrier_penalty(d, p: MissionParams, ops=NUMPY):
    """Configuration E's addition to eq. 5: ``e_barrier_weight max(e_barrier_m - d, 0)^2``.

    Eq. 5 saturates inside d_danger (0.997 of its maximum at 4 m, 0.99995 at 2.7 m), so once
    every candidate enters the danger zone it no longer tells a near miss from a collision and
    the other terms choose.  The barrier keeps a slope there: the candidate that stays farthest
    away wins.  It is taken at the reciprocal distance (:func:`effective_path`), eq. 5 at the
    plain one.  0 outside E (``MissionParams.barrier_weight``).
    """
    return p.barrier_weight * ops.fmax(p.e_barrier_m - d, 0.0) ** 2


def effective_path(px, py, nominal_x, nominal_y, p: MissionParams):
    """Where a candidate puts this vehicle relative to its neighbours, under reciprocity.

    Configuration E.  Each neighbour planned against ``nominal``, the path it predicts for
    this vehicle (this vehicle's last published plan).  If the candidate deviates from it by
    delta, we expect each neighbour to deviate by ``-r delta`` (r = ``e_reciprocity``), as the
    neighbour expects of us: the separation then changes by ``(1 + r) delta``, which is the
    same as this vehicle flying ``nominal + (1 + r) delta`` against the neighbour's published
    plan.  Why: facing a vehicle head-on 8.3 m away (seed 52), the pair stays 4.9 m apart only
    if both brake and turn right at once, but against a neighbour that holds its course the
    best single manoeuvre is to speed up and turn (3.0 m apart), and two vehicles each doing
    that came within 2.4 m.  With the reciprocal model (and the barrier) both brake and turn
    and pass 4.7 m apart.  r = 0 (every configuration but E) is the paper's model: the
    neighbour flies its published plan.

    Only the barrier uses it.  Applied to eq. 5 as well, it made plans flip-flop: ``nominal``
    is this vehicle's own last plan, so whichever manoeuvre it did not publish last looked 1.5
    times as effective; on seed 50 two vehicles 5-6 m apart alternated between two manoeuvres
    every tick for 40 s and ended 14 and 19 m from their exits.  ``nominal_x, nominal_y`` broadcast against ``px, py``
    (numpy arrays, or CasADi rows in the local solve); None before any plan was published.
    """
    r = p.reciprocity
    if r <= 0.0 or nominal_x is None:
        return px, py
    return (1.0 + r) * px - r * nominal_x, (1.0 + r) * py - r * nominal_y


def smooth_norm(dx, dy, ops=NUMPY):
    """Euclidean norm with a 1 mm floor inside the root so its gradient exists at 0."""
    return ops.sqrt(dx * dx + dy * dy + 1e-6)


def ball_distance(dx, dy, radius: float, ops=NUMPY):
    """D(p - B) of eq. 9: distance from a point (dx, dy from the ball's centre) to the ball."""
    return ops.fmax(smooth_norm(dx, dy, ops) - radius, 0.0)


def reference_speed(distance: float, remaining: float, p: MissionParams) -> float:
    """Speed of the reference trajectory p-hat (eq. 9): ``clip(d / T, v_min, v_max)``.

    The paper flies p-hat at v_opt.  We fly it at the constant speed that reaches the exit
    exactly at T_end, within the vehicle's speed limits.  A vehicle cannot hover, and with
    Hc = 2 it cannot plan the tight turn it needs on arrival, so a v_opt reference that
    reaches the exit early and waits there drew vehicles in up to 12 s early, to overshoot
    and end 2-3 m away; and a vehicle that turned home late was held back to v_opt and
    arrived 2-4 m short (both measured on seeds 1-4 in C).
    """
    if remaining <= 0.0 or p.ref_speed == "v_opt":
        return p.v_opt
    return float(min(max(distance / remaining, p.v_min), p.v_max))


def reference_path(pos: np.ndarray, exit_xy: np.ndarray, p: MissionParams,
                   remaining: float = math.inf) -> np.ndarray:
    """p-hat of eq. 9: straight line to the exit at :func:`reference_speed`, stopping there; (Hp, 2)."""
    delta = np.asarray(exit_xy, float) - np.asarray(pos, float)[:2]
    dist = float(np.hypot(*delta))
    unit = delta / dist if dist > 1e-9 else np.zeros(2)
    speed = reference_speed(dist, remaining, p)
    s = np.minimum(speed * p.dt_s * np.arange(1, p.hp_steps + 1), dist)
    return pos[None, :2] + s[:, None] * unit[None, :]


def home_speed(prob: "Problem", p: MissionParams) -> float | None:
    """E's homing speed (:func:`speed_reference`): phi_mt's reference speed; None elsewhere."""
    if not p.timed_homing:
        return None
    dist = float(np.hypot(*(np.asarray(prob.exit_xy, float) - prob.state[:2])))
    return reference_speed(dist, prob.arrival_time, p)


def terminal_step(remaining: float, p: MissionParams) -> int:
    """Index (1..Hp) of the step at which Phi_mf is evaluated (see module docstring)."""
    steps = int(math.ceil(remaining / p.dt_s - 1e-9))
    return int(min(max(steps, 1), p.hp_steps))


def step_mask(remaining: float, p: MissionParams) -> np.ndarray:
    """(Hp,) weights of the horizon's steps: 1 up to T_end (see module docstring), else 0."""
    return (np.arange(1, p.hp_steps + 1) <= terminal_step(remaining, p)).astype(float)


@dataclass
class Problem:
    """One vehicle's MPC problem at one tick (all SI, map frame).

    ``others`` holds the neighbours' predicted positions at steps 1..Hp, shape (J, Hp, 2).
    ``grid`` is the agent's copy of the exploration map G (n x n).  ``nominal`` is what the
    neighbours predict for this vehicle (its last published plan), used in E only.  ``exit_xy`` is the point
    the vehicle shelters at: its exit, or its loiter point when it shares the exit
    (fleet_core.slots).  ``arrive_in`` is the time phi_mt's reference takes to get there
    (default: the remaining time).
    """

    state: np.ndarray
    exit_xy: np.ndarray
    others: np.ndarray
    grid: np.ndarray
    remaining: float
    balance: Balance
    arrive_in: float | None = None
    ball: float | None = None          # reference ball radius (default: exit_ball_radius_m)
    pull: float = 1.0                  # factor on Phi_mf (vehicles sharing an exit, fleet_core.slots)
    nominal: np.ndarray | None = None  # (Hp, 2) what the neighbours predict for us (E: effective_path)
    track: np.ndarray | None = None    # (Hp, 2) the coverage plan's points at steps 1..Hp (G)

    @property
    def nominal_xy(self):
        """``nominal``'s x and y rows for :func:`effective_path` (None, None without one)."""
        return (None, None) if self.nominal is None else (self.nominal[:, 0], self.nominal[:, 1])

    @property
    def arrival_time(self) -> float:
        return self.remaining if self.arrive_in is None else self.arrive_in


@dataclass(frozen=True)
class TickTerms:
    """The per-problem terms of eq. 8-9 that the lattice's scoring, the local solve's parameters
    and the refined answer's scoring all use: made once per tick (:func:`tick_terms`)."""

    ref: np.ndarray              # (Hp, 2) p-hat of eq. 9 (reference_path)
    mask: np.ndarray             # (Hp,) step_mask
    k_term: int                  # terminal_step, 1..Hp
    v_home: float | None         # home_speed (E), else None


def tick_terms(prob: Problem, p: MissionParams) -> TickTerms:
    """:class:`TickTerms` of ``prob``."""
    return TickTerms(reference_path(prob.state, prob.exit_xy, p, prob.arrival_time), step_mask(prob.remaining, p),
                     terminal_step(prob.remaining, p), home_speed(prob, p))


def neighbours_in_reach(state: np.ndarray, others: np.ndarray, p: MissionParams) -> np.ndarray:
    """The rows of ``others`` (J, Hp, 2) that eq. 5 can see from ``state`` over the horizon.

    Whatever its inputs, the vehicle is within ``v_max t dt`` of where it is now at step t,
    and eq. 5 is exactly 0 beyond d_safe, so a neighbour whose predicted position at every
    step t is farther than ``v_max t dt + d_safe`` from here adds nothing to any candidate.
    Dropping those keeps the collision term's cost local: it depends on the vehicles nearby,
    not on the size of the fleet.  E's barrier sees ``e_barrier_m`` around the reciprocal
    position (:func:`effective_path`), which can be ``(1 + 2 r) v_max t dt`` away: the reach is
    the larger of the two.
    """
    if others.shape[0] == 0:
        return others
    t = p.v_max * p.dt_s * np.arange(1, others.shape[1] + 1)
    reach = t + p.d_safe
    if p.barrier_weight > 0.0:
        reach = np.maximum(reach, (1.0 + 2.0 * p.reciprocity) * t + p.e_barrier_m)
    dist = np.hypot(others[:, :, 0] - state[0], others[:, :, 1] - state[1])
    return others[(dist <= reach).any(axis=1)]


def cell_margin(p: MissionParams) -> float:
    """How far from the seed path the local solve takes its map cells, r_max + d_grid / 2 [m]
    (uav_agent.mpc.select_cells and its kernel twin): the cells of eq. 7 that the SQP sees."""
    return p.r_max + 0.5 * p.d_grid


@functools.lru_cache(maxsize=8)
def footprint_offsets(r_max: float, d_grid: float) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) offsets from a vehicle's cell to every cell whose centre can be within r_max.

    Cached (read-only arrays): every evaluation of the exploration gain needs them.

    A cell (dr, dc) away has its centre at least ``max(|dr| - 1/2, 0) d_grid`` away along
    rows (likewise columns) from any point of the vehicle's cell; corner cells of the
    bounding square that can never be reached are left out.
    """
    reach = footprint_reach(r_max, d_grid)
    offs = np.arange(-reach, reach + 1)
    orow, ocol = (a.ravel() for a in np.meshgrid(offs, offs, indexing="ij"))
    gap = np.hypot(np.maximum(np.abs(orow) - 0.5, 0.0), np.maximum(np.abs(ocol) - 0.5, 0.0)) * d_grid
    keep = gap < r_max
    orow, ocol = orow[keep], ocol[keep]
    orow.setflags(write=False)
    ocol.setflags(write=False)
    return orow, ocol


def exploration_gain(px: np.ndarray, py: np.ndarray, grid: np.ndarray, p: MissionParams) -> np.ndarray:
    """Eq. 7's ``1^T (G^{t0+Hp} - G^{t0}) 1`` for each candidate trajectory.

    ``px, py`` are (C, Hp).  Only a window of cells around the trajectories is touched,
    padded by the footprint's reach so that no index needs clipping (padding cells count as
    fully explored).  f_expl decreases with distance, so the predicted level of a cell,
    ``max_t f_expl(d_t)``, is ``f_expl(min_t d_t)``: the squared distances of every step's
    footprint are min-merged per candidate with one ``np.minimum.at``, and f_expl is then
    evaluated once per cell that can still rise (seen, and below 1), instead of once per
    footprint entry (a third of the time, measured on a mission's problems).
    """
    n = grid.shape[0]
    d = p.d_grid
    orow, ocol = footprint_offsets(p.r_max, d)
    reach = int(np.abs(orow).max())
    cx = np.floor(px / d).astype(np.int64)
    cy = np.floor(py / d).astype(np.int64)
    c0, c1 = int(cx.min()) - reach, int(cx.max()) + reach + 1
    r0, r1 = int(cy.min()) - reach, int(cy.max()) + reach + 1
    ncand = px.shape[0]
    wc, wr = c1 - c0, r1 - r0
    g_win = np.ones((wr, wc))
    gr0, gr1, gc0, gc1 = max(r0, 0), min(r1, n), max(c0, 0), min(c1, n)
    if gr0 < gr1 and gc0 < gc1:
        g_win[gr0 - r0:gr1 - r0, gc0 - c0:gc1 - c0] = grid[gr0:gr1, gc0:gc1]
    width = wr * wc
    base = (cy - r0) * wc + (cx - c0) + (np.arange(ncand) * width)[:, None]
    flat = (base[:, :, None] + (orow * wc + ocol)).ravel()
    # squared distances per axis for each distinct offset (2 reach + 1 of them), then gathered:
    # a third of the arithmetic of squaring every footprint entry's dx and dy
    span = np.arange(-reach, reach + 1) * d
    dx2 = (((cx + 0.5) * d - px)[:, :, None] + span) ** 2
    dy2 = (((cy + 0.5) * d - py)[:, :, None] + span) ** 2
    r2 = p.r_max * p.r_max
    dmin2 = np.full(ncand * width, r2)
    np.minimum.at(dmin2, flat, (dx2[:, :, ocol + reach] + dy2[:, :, orow + reach]).ravel())
    g_all = np.broadcast_to(g_win.reshape(1, -1), (ncand, width)).reshape(-1)
    live = np.flatnonzero((dmin2 < r2) & (g_all < 1.0))
    rise = np.maximum(f_expl(np.sqrt(dmin2[live]), p.r_max) - g_all[live], 0.0)
    return np.bincount(live // width, weights=rise, minlength=ncand)[:ncand]


def evaluate(u: np.ndarray, prob: Problem, p: MissionParams, w: Weights,
             with_parts: bool = False):
    """Total cost J = J_coll + J_expl + J_m (eq. 12) of candidate inputs ``u`` (C, Hc, 2).

    Returns the costs (C,) and, with ``with_parts``, a dict of each term's values and the
    predicted trajectories.
    """
    px, py, v, psi, om = rollout(prob.state, u, p.hp_steps, p.dt_s)
    ncand = px.shape[0]
    bal = prob.balance
    mask = step_mask(prob.remaining, p)
    # eq. 5 (in E plus the barrier, at the reciprocal distance)
    if prob.others.shape[0]:
        ox, oy = prob.others[None, :, :, 0], prob.others[None, :, :, 1]
        pen = collision_penalty(np.hypot(px[:, None, :] - ox, py[:, None, :] - oy), p)
        if p.barrier_weight > 0.0:
            ex, ey = effective_path(px, py, *prob.nominal_xy, p)
            pen = pen + barrier_penalty(np.hypot(ex[:, None, :] - ox, ey[:, None, :] - oy), p)
        j_coll = w.coll * (pen.sum(axis=1) * mask).sum(axis=1)
    else:
        j_coll = np.zeros(ncand)
    # eq. 7 (the steps after T_end see nothing: truncate the trajectory)
    if bal.c_expl > 0.0 and w.expl > 0.0:
        k_end = int(mask.sum())
        j_expl = -w.expl * bal.c_expl * exploration_gain(px[:, :k_end], py[:, :k_end], prob.grid, p)
    else:
        j_expl = np.zeros(ncand)
    # eq. 8-9
    j_mv = w.mv * (((v - speed_reference(bal.c_expl, p, home_speed(prob, p))) ** 2) * mask).sum(axis=1)
    j_mom = w.momega * ((om**2) * mask).sum(axis=1)
    ref = reference_path(prob.state, prob.exit_xy, p, prob.arrival_time)
    steps = np.arange(1, p.hp_steps + 1)
    j_mt = w.mt * bal.c_mt * (smooth_norm(px - ref[:, 0], py - ref[:, 1]) * (mask / steps)).sum(axis=1)
    k = terminal_step(prob.remaining, p) - 1
    j_mf = prob.pull * w.mf * bal.c_mf * ball_distance(px[:, k] - prob.exit_xy[0], py[:, k] - prob.exit_xy[1],
                                            p.exit_ball_radius_m if prob.ball is None else prob.ball)
    # G: the coverage plan, tracked while exploring (fades with C_expl as Algorithm 1 sends it home)
    if prob.track is not None and w.track > 0.0:
        j_track = (w.track * bal.c_expl) * ((((px - prob.track[:, 0]) ** 2 + (py - prob.track[:, 1]) ** 2)
                                             * mask).sum(axis=1))
    else:
        j_track = np.zeros(ncand)
    total = j_coll + j_expl + j_mv + j_mom + j_mt + j_mf + j_track
    if not with_parts:
        return total
    parts = dict(coll=j_coll, expl=j_expl, mv=j_mv, momega=j_mom, mt=j_mt, mf=j_mf, track=j_track,
                 px=px, py=py, v=v, psi=psi, omega=om)
    return total, parts


def allocation_row(u: np.ndarray, state: np.ndarray, exits: np.ndarray, kd: float,
                   p: MissionParams) -> np.ndarray:
    """Eq. 10: ``r_ij = min_U sum_{t=t0}^{t0+Hp-1} W_d |p_t - c_j|^2 + W_u |U|^2`` for each exit.

    The minimum is taken over the candidate set ``u`` (C, Hc, 2) of the coarse search; the
    distance term is smooth and nearly linear in U over the small reachable set, so the
    coarse minimum is within a few per cent of the exact one (measured in the tests).
    """
    px, py, _, _, _ = rollout(state, u, p.hp_steps - 1, p.dt_s)
    px = np.concatenate([np.full((px.shape[0], 1), state[0]), px], axis=1)
    py = np.concatenate([np.full((py.shape[0], 1), state[1]), py], axis=1)
    ex = np.asarray(exits, float)
    d2 = (px[:, None, :] - ex[None, :, 0, None]) ** 2 + (py[:, None, :] - ex[None, :, 1, None]) ** 2
    w_d = p.w_d * kd
    w_u = Weights.from_params(p).u
    cost = w_d * d2.sum(axis=2) + w_u * (u**2).sum(axis=(1, 2))[:, None]
    return cost.min(axis=0)
