"""One agent's decision-making without ROS: its map copy, peers' predictions, MPC, eq. 10 row."""
from __future__ import annotations

import numpy as np

from fleet_core.dynamics import rollout
from fleet_core.grid import ExplorationGrid
from fleet_core.params import MissionParams

from .costs import Problem, allocation_row, k_d, mean_distance
from .mpc import MpcPlanner, Solution, candidate_inputs
from .weighting import balance


def predict_from_path(stamp_tick: int, xy: np.ndarray, tick: int, hp: int) -> np.ndarray:
    """A peer's positions at ticks tick+1 .. tick+hp from its path published at ``stamp_tick``.

    The path holds ticks stamp_tick .. stamp_tick + len - 1; ticks past its end are
    extrapolated at the last step's velocity (the MPC's inputs are 0 after Hc, so a
    predicted path ends on a steady arc and a straight continuation is a fair guess).
    """
    idx = np.arange(tick + 1, tick + hp + 1) - stamp_tick
    last = xy.shape[0] - 1
    vel = xy[last] - xy[last - 1] if last >= 1 else np.zeros(2)
    over = np.maximum(idx - last, 0)
    return xy[np.clip(idx, 0, last)] + over[:, None] * vel[None, :]


def predict_from_state(state: np.ndarray, p: MissionParams) -> np.ndarray:
    """Positions (hp, 2) of a vehicle holding zero input (used before any path exists)."""
    px, py, _, _, _ = rollout(np.asarray(state, float), np.zeros((p.hc_steps, 2)), p.hp_steps, p.dt_s)
    return np.column_stack([px, py])


class AgentCore:
    """State and decisions of vehicle ``vehicle``; the node only feeds it messages."""

    def __init__(self, p: MissionParams, vehicle: int):
        self.p = p
        self.vehicle = vehicle
        self.grid = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
        self.planner = MpcPlanner(p)
        self.kd: float | None = None
        self.solve_ms: list[float] = []
        self.solve_cpu_ms: list[float] = []
        self.refined = 0

    def set_fleet_start(self, positions: np.ndarray, exits: np.ndarray) -> None:
        """Fix k_d from eq. 13 with every vehicle's start and every exit."""
        self.kd = k_d(mean_distance(positions, exits), self.p)

    def observe(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Own map update at the current position; returns the delta to publish."""
        return self.grid.observe(np.asarray(state)[None, :2])

    def merge(self, idx: np.ndarray, levels: np.ndarray) -> None:
        self.grid.apply_delta(idx, levels)

    def cost_row(self, state: np.ndarray, exits: np.ndarray) -> np.ndarray:
        """This vehicle's row r_i of the assignment matrix (eq. 10)."""
        if self.kd is None:
            raise RuntimeError("set_fleet_start must come before cost_row")
        return allocation_row(candidate_inputs(state, self.p), state, exits, self.kd, self.p)

    def plan(self, tick: int, state: np.ndarray, others: np.ndarray, exit_xy: np.ndarray) -> Solution:
        remaining = self.p.duration_s - tick * self.p.dt_s
        dist = float(np.hypot(*(np.asarray(exit_xy) - state[:2])))
        prob = Problem(np.asarray(state, float), np.asarray(exit_xy, float), others, self.grid.G,
                       remaining, balance(self.p.config, dist, remaining, self.p))
        sol = self.planner.solve(prob)
        self.solve_ms.append(sol.solve_ms)
        self.solve_cpu_ms.append(sol.solve_cpu_ms)
        self.refined += int(sol.refined)
        return sol
