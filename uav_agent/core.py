"""One agent's decision-making without ROS: its map copy, peers' predictions, MPC, eq. 10 row."""
from __future__ import annotations

import functools
import importlib
import math
import time

import numpy as np

from fleet_core.coverage import PlanSettings, PlanTracker, fleet_plans
from fleet_core.dynamics import rollout, wrap_angle
from fleet_core.grid import ExplorationGrid
from fleet_core.params import MissionParams
from fleet_core.slots import group_aims

from .cost_to_go import DoubleIntegratorRows
from .costs import Problem, allocation_row, k_d, mean_distance, neighbours_in_reach
from .lawnmower import PurePursuit, assign_patterns
from .mpc import MpcPlanner, Solution, candidate_inputs
from .weighting import Balance, balance, homing_distance


def needs_scipy(p: MissionParams) -> bool:
    """Whether an agent of mission ``p`` calls ``scipy.optimize``: for eq. 10's reallocation rows
    (uav_agent.cost_to_go, configurations D and E), the lawnmower's strips (L), the coverage
    plans (G) or the loiter points of an exit shared by several vehicles (fleet_core.slots)."""
    return p.reallocates or p.flies_pattern or p.tracks_plan or max(p.capacities) > 1


def predict_from_path(stamp_tick: int, xy: np.ndarray, tick: int, hp: int) -> np.ndarray:
    """A peer's positions at ticks tick+1 .. tick+hp from its path published at ``stamp_tick``.

    The path holds ticks stamp_tick .. stamp_tick + len - 1; ticks past its end are
    extrapolated at the last step's velocity (the MPC's inputs are 0 after Hc, so a
    predicted path ends on a steady arc and a straight continuation is a fair guess).
    """
    start = tick + 1 - stamp_tick
    if start >= 0:
        return _read_paths(xy[None], start, hp)[0]
    # ticks before the path's stamp hold its first point
    last = xy.shape[0] - 1
    vel = xy[last] - xy[last - 1] if last >= 1 else np.zeros(2)
    idx = np.arange(start, start + hp)
    over = np.maximum(idx - last, 0)
    return xy[np.clip(idx, 0, last)] + over[:, None] * vel[None, :]


def _read_paths(xy: np.ndarray, start: int, hp: int) -> np.ndarray:
    """:func:`predict_from_path` of paths (J, L, 2) of one stamp, ``start`` = tick + 1 - stamp
    >= 0, as slices: each path's own points, then its straight continuation."""
    last = xy.shape[1] - 1
    vel = xy[:, last] - xy[:, last - 1] if last >= 1 else np.zeros((xy.shape[0], 2))
    out = np.empty((xy.shape[0], hp, 2))
    inside = max(min(hp, last + 1 - start), 0)
    out[:, :inside] = xy[:, start:start + inside]
    if inside < hp:
        steps = np.arange(start + inside - last, start + hp - last)
        out[:, inside:] = xy[:, last][:, None, :] + steps[None, :, None] * vel[:, None, :]
    return out


def predict_peers(paths: list[tuple[int, np.ndarray]], tick: int, hp: int) -> np.ndarray:
    """(J, hp, 2): :func:`predict_from_path` of each ``(stamp_tick, xy)`` of ``paths``, in order.

    On a usual tick every peer's path is its update of tick - 1, all of one length: then the J
    paths are read together (:func:`_read_paths`, the same operations on the same numbers: the
    same bits; at n = 64, 31 us an agent a tick instead of 260); otherwise one by one."""
    if not paths:
        return np.empty((0, hp, 2))
    stamp, first = paths[0]
    start = tick + 1 - stamp
    if start < 0 or any(s != stamp or xy.shape[0] != first.shape[0] for s, xy in paths):
        return np.array([predict_from_path(s, xy, tick, hp) for s, xy in paths]).reshape(-1, hp, 2)
    return _read_paths(np.stack([path for _, path in paths]), start, hp)


def predict_from_state(state: np.ndarray, p: MissionParams) -> np.ndarray:
    """Positions (hp, 2) of a vehicle holding zero input (used before any path exists), read-only.

    At tick 0 every agent predicts every peer this way from the same initial states, so the
    agents of one process (uav_agent.group, the in-process fleet) share one computation of
    each: at n = 64 in one process, 4032 rollouts were 64 (the same bits: the same function
    of the same numbers)."""
    state = np.asarray(state, float)
    return _zero_input_path(state.tobytes(), state.shape, p.hc_steps, p.hp_steps, p.dt_s)


@functools.lru_cache(maxsize=1024)
def _zero_input_path(state: bytes, shape: tuple, hc: int, hp: int, dt: float) -> np.ndarray:
    px, py, _, _, _ = rollout(np.frombuffer(state).reshape(shape), np.zeros((hc, 2)), hp, dt)
    out = np.column_stack([px, py])
    out.setflags(write=False)          # shared by every caller: nobody may change it
    return out


# the fleet's last coverage plan and what it was made from: agents that share a process (the
# in-process fleet, uav_agent.group) make the same plan from the same inputs, and one of them
# computing it spares the others 0.1-0.5 s each at tick 0 (the map is part of the key, so an
# agent whose map differed would plan for itself)
_LAST_FLEET_PLAN: tuple | None = None


class AgentCore:
    """State and decisions of vehicle ``vehicle``; the node only feeds it messages."""

    def __init__(self, p: MissionParams, vehicle: int, kernel: str | None = None, codegen: str | None = None):
        """``kernel``: what scores the MPC's candidates, ``codegen``: whether its SQP may use
        compiled derivatives (uav_agent.mpc.MpcPlanner), defaults ``$FLEET_KERNEL`` and
        ``$FLEET_SQP_CODEGEN``."""
        self.p = p
        self.vehicle = vehicle
        if needs_scipy(p):
            # at start-up, not at its first call inside the loop (which the import would stall for
            # a few tenths of a second); and only then: without it an agent process is built on
            # about 0.2 s less CPU (scipy.linalg, the rest of its cost, numba loads for its BLAS)
            importlib.import_module("scipy.optimize")
        self.grid = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
        self.planner = MpcPlanner(p, kernel, codegen)
        self.kd: float | None = None
        self.di_rows: DoubleIntegratorRows | None = None
        self.solve_ms: list[float] = []
        self.solve_cpu_ms: list[float] = []
        self._aims_key = None
        self._aims: np.ndarray | None = None
        self.refined = 0
        self.pilot: PurePursuit | None = None         # configuration L until it heads home
        self.homing = False
        self.pattern_ticks = 0                         # ticks flown by the lawnmower pilot
        self.last_plan: tuple[int, np.ndarray] | None = None   # (tick, (Hp+1, 2)) last published path
        self.tracker: PlanTracker | None = None        # configuration G: this vehicle's coverage plan
        self.plan_key = None                           # (live ids, their exits) the plan was made for
        self.plan_info: list[dict] = []                # what each (re)plan chose, with its tick
        self.plan_settings = PlanSettings.from_params(p)

    def set_fleet_start(self, positions: np.ndarray, exits: np.ndarray, own: int | None = None) -> None:
        """Fix k_d from eq. 13 with every vehicle's start and every exit; in configuration L,
        take this vehicle's lawnmower strip (``own``: its row in ``positions``, default its id)."""
        self.kd = k_d(mean_distance(positions, exits), self.p)
        self.di_rows = DoubleIntegratorRows(self.p, self.kd)
        if self.p.flies_pattern:
            row = self.vehicle if own is None else own
            self.pilot = PurePursuit(assign_patterns(positions, self.p)[row], self.p)

    def make_plan(self, tick: int, ids: list[int], positions: np.ndarray, exits_xy: np.ndarray,
                  headings=None) -> None:
        """Configuration G: the coverage plans of the live vehicles ``ids`` (ascending, this one
        among them) from their ``positions`` to their exits ``exits_xy``, of which this vehicle
        keeps its own.  Every agent computes the same plans from the same inputs, so none is sent.
        After tick 0 only the lanes the map still shows open are planned (a lane is open while the
        mean level along it is below one half), over what has been explored already."""
        remaining = self.p.duration_s - tick * self.p.dt_s
        st = self.plan_settings
        open_lanes, base = None, None
        if tick > 0:
            base = self.grid.G

            def open_lanes(vertical, lanes):
                cols = np.minimum((np.asarray(lanes) // self.p.d_grid).astype(int), self.grid.n - 1)
                level = self.grid.G[:, cols].mean(axis=0) if vertical else self.grid.G[cols, :].mean(axis=1)
                return np.asarray(lanes, float)[level < 0.5]
        keep = self.plan_info[-1] if self.plan_info else None
        key = (tick, tuple(ids), np.asarray(positions, float).tobytes(), np.asarray(exits_xy, float).tobytes(),
               None if headings is None else np.asarray(headings, float).tobytes(),
               None if base is None else base.tobytes(), None if keep is None else repr(sorted(keep.items())), st)
        global _LAST_FLEET_PLAN
        if _LAST_FLEET_PLAN is not None and _LAST_FLEET_PLAN[0] == key:
            paths, info = _LAST_FLEET_PLAN[1]
        else:
            paths, info = fleet_plans(positions, exits_xy, remaining, st, open_lanes, base, keep, headings)
            _LAST_FLEET_PLAN = (key, (paths, info))
        self.tracker = PlanTracker(paths[ids.index(self.vehicle)])
        self.plan_info.append({"tick": tick, "vehicles": list(ids), **info})

    def final_leg(self) -> bool:
        """Whether what is left of this vehicle's plan is its final approach: no more than two
        horizons' flight at the cruise speed (42 m with Table 2), long enough that the reserve is
        spent at a speed the vehicle holds (over one horizon, a vehicle 12 s early came in at
        0.5 m/s and circled 0.9 m off its exit)."""
        p = self.p
        return self.tracker.left <= 2 * p.e_cruise_speed * p.dt_s * p.hp_steps

    def plan_on_time(self, remaining: float) -> bool:
        """Whether the rest of this vehicle's coverage plan, flown at the plan's speed, ends
        g_reserve_s before the mission does; on the final approach (:meth:`final_leg`), before
        the mission does: the reserve is kept for it, to be spent there."""
        p = self.p
        reserve = 0.0 if self.final_leg() else p.g_reserve_s
        return self.tracker.left / (p.g_plan_speed_factor * p.e_cruise_speed) <= remaining - reserve

    def observe(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Own map update at the current position; returns the delta to publish."""
        return self.grid.observe(np.asarray(state)[None, :2])

    def merge(self, idx: np.ndarray, levels: np.ndarray) -> None:
        self.grid.apply_delta(idx, levels)

    def merge_all(self, deltas: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Merge several peers' deltas ``(idx, levels)`` in one update: G = max(G, levels) is the
        same map in any order and grouping (at n = 64, 16 us an agent a tick instead of 69)."""
        if deltas:
            self.grid.apply_delta(np.concatenate([d[0] for d in deltas]), np.concatenate([d[1] for d in deltas]))

    def cost_row(self, state: np.ndarray, exits: np.ndarray, tick: int = 0) -> np.ndarray:
        """This vehicle's row r_i of the assignment matrix (eq. 10).

        The initial round minimises eq. 10 with the MPC's own model (the coarse lattice);
        reallocation rounds use the double-integrator approximation (§5.3).
        """
        if self.kd is None:
            raise RuntimeError("set_fleet_start must come before cost_row")
        if tick == 0:
            return allocation_row(candidate_inputs(state, self.p), state, exits, self.kd, self.p)
        return self.di_rows.row(state, exits)

    def shelter_target(self, tick: int, exit_id: int, exit_xy: np.ndarray, mates: list[int],
                       positions: list) -> tuple[np.ndarray, bool, bool]:
        """Where this vehicle shelters, whether it shares the exit, whether its point is fixed.

        ``mates`` are the live vehicles assigned to exit ``exit_id`` (ascending id, this one
        included), ``positions`` their positions now (None where unknown).  Alone: the exit.
        Sharing: the exit until the group's homing begins, then the group's loiter point, fixed
        while the group stays the same (fleet_core.slots).
        """
        exit_xy = np.asarray(exit_xy, dtype=float)
        if len(mates) < 2:
            return exit_xy, False, False
        key = (exit_id, tuple(mates))
        if self._aims_key != key:
            self._aims_key, self._aims = key, None
        if self._aims is None:
            if any(q is None for q in positions):
                return exit_xy, True, False
            pos = np.array(positions, dtype=float)
            remaining = self.p.duration_s - tick * self.p.dt_s - self.p.slot_settle_s
            dists = np.hypot(*(pos - exit_xy).T)
            if remaining > max(self.p.time_bounds(float(d))[1] for d in dists):
                # still exploring: the group's points are not fixed yet, all lie around the exit
                return exit_xy, True, False
            self._aims = group_aims(exit_xy, pos, self.p.slot_spacing_m)
        return self._aims[mates.index(self.vehicle)], True, True

    def plan(self, tick: int, state: np.ndarray, others: np.ndarray, target_xy: np.ndarray,
             shared: bool = False, loiter: bool = False) -> Solution:
        """Solve tick ``tick`` towards ``target_xy``: the exit, or (``loiter``) the fixed loiter
        point of a vehicle sharing its exit (``shared``; fleet_core.slots)."""
        remaining = self.p.duration_s - tick * self.p.dt_s
        dist = float(np.hypot(*(np.asarray(target_xy) - state[:2])))
        # a vehicle sharing its exit plans to be there slot_settle_s early, so that the group
        # has settled before the end (fleet_core.slots); the end itself stays where it is
        plan_t = max(remaining - self.p.slot_settle_s, self.p.dt_s) if shared else remaining
        state = np.asarray(state, float)
        if self.p.flies_pattern and not self.homing:
            self.homing = self.pilot is None or remaining <= self.p.time_bounds(dist)[1]
            if not self.homing:
                return self._fly_pattern(tick, state)
        p = self.p
        home_dist = dist
        tracking = self.tracker is not None
        settle = False
        if tracking:
            # progress is looked for as far ahead as the horizon reaches, so a vehicle pushed
            # off its plan (or slower than it) picks it up again where it rejoins it
            self.tracker.advance(state[:2], p.hp_steps * p.v_max * p.dt_s)
            # a plan flown with time to spare hands the rest of the mission to E's exploration;
            # the final approach is tracked to the exit: handed to E 21 m out, a vehicle still
            # cruising (Algorithm 1 keeps C_expl up until T_danger) came in 10 s early at 0.55 m/s,
            # could not turn back at v_min and ended 1.8 m past its exit (seed 63)
            tracking = self.tracker.left > p.e_cruise_speed * p.dt_s
            # a plan flown less than T_margin before the end: the vehicle holds its exit with the
            # exit terms at full weight, as A does (A's vehicles end within 1.0 m); handed to E,
            # one 9 s early went exploring and circled back 2.1 m off (seed 17)
            settle = not tracking and remaining <= p.t_margin_s
        track_speed = p.e_cruise_speed
        if tracking:
            if self.plan_on_time(remaining):
                if self.final_leg():
                    # the approach is timed to end at the exit at T_end, neither before (a vehicle
                    # cannot hover) nor after: g_reserve_s, kept until here, absorbs the detours
                    # that peers homing across it force (seed 28: 2.9 m short with no reserve;
                    # seeds 1-20: 2.5 s cost 0.4 point of Expl, 5 s cost 0.7 and circled more)
                    # sharp corners (onto the leg home) are flown round: they cost the
                    # plan's turn allowance (seed 64: a hairpin 40 m out left a vehicle 4.1 m short)
                    left = self.tracker.left + self.plan_settings.turn_radius * self.tracker.corners_ahead()
                    track_speed = min(track_speed, left / max(remaining, p.dt_s))
                # G: the plan ends at the exit in time, so Algorithm 1 need not call the vehicle
                # home before: it sees the exit as reached (T_danger 0, T_safe = T_margin).  A
                # plan running late falls back to the exit's distance, and to Algorithm 1's homing.
                home_dist = 0.0
        if self.homing or settle:   # as configuration A: the exit terms at full weight (L going home, G settling)
            bal = Balance(0.0, 1.0, 1.0)
        else:
            bearing = math.atan2(target_xy[1] - state[1], target_xy[0] - state[0])
            bal = balance(homing_distance(home_dist, wrap_angle(bearing - state[3]), p), plan_t, p)
        track = None
        near = neighbours_in_reach(state, others, p)
        nominal = self.nominal(tick, state) if p.barrier_weight > 0.0 or tracking else None
        if tracking and near.shape[0]:
            # the plan gives way while a neighbour is predicted closer than where eq. 5 is half
            # its maximum, (d_danger + d_safe) / 2: safety is then E's alone (on seed 12 two plans'
            # legs crossed at the start and their vehicles met at 2.1 m).  Lanes 6.5 m apart stay
            # clear of it; with d_safe, vehicles on neighbouring lanes lost their plans (seed 12:
            # 60.6 % against 65.7 %)
            gap = 0.5 * (p.d_danger + p.d_safe)
            tracking = bool(np.hypot(*(near - nominal[None]).transpose(2, 0, 1)).min() >= gap)
        if tracking and bal.c_expl > 0.0:
            track = self.tracker.point(self.tracker.s + track_speed * p.dt_s * np.arange(1, p.hp_steps + 1))
        prob = Problem(state, np.asarray(target_xy, float), near, self.grid.G,
                       remaining, bal, plan_t, self.p.slot_ball_m if loiter else None,
                       self.p.slot_pull if loiter else 1.0,
                       nominal if p.barrier_weight > 0.0 else None, track)
        sol = self.planner.solve(prob)
        self.last_plan = (tick, sol.states[:, :2].copy())
        self.solve_ms.append(sol.solve_ms)
        self.solve_cpu_ms.append(sol.solve_cpu_ms)
        self.refined += int(sol.refined)
        return sol

    def nominal(self, tick: int, state: np.ndarray) -> np.ndarray:
        """What the peers predict for this vehicle at ticks tick+1 .. tick+Hp: its last
        published path read as they read it (:func:`predict_from_path`), or before any path,
        its state held with zero input (:func:`predict_from_state`), as at tick 0."""
        if self.last_plan is None:
            return predict_from_state(state, self.p)
        stamp, xy = self.last_plan
        return predict_from_path(stamp, xy, tick, self.p.hp_steps)

    def _fly_pattern(self, tick: int, state: np.ndarray) -> Solution:
        """Configuration L before homing: the pure-pursuit lawnmower (uav_agent.lawnmower)."""
        t0, c0 = time.perf_counter(), time.thread_time()
        u0, states = self.pilot.predict(state)
        self.pattern_ticks += 1
        u = np.zeros((self.p.hc_steps, 2))
        u[0] = u0
        sol = Solution(u, states, 0.0, 0.0, False, 1000.0 * (time.perf_counter() - t0),
                       1000.0 * (time.thread_time() - c0))
        self.last_plan = (tick, states[:, :2].copy())
        self.solve_ms.append(sol.solve_ms)
        self.solve_cpu_ms.append(sol.solve_cpu_ms)
        return sol
