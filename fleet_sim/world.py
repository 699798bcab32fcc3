"""The simulator's state without ROS: vehicles, ground-truth map, records and metrics.

Tick k holds the states at time ``k dt``; :meth:`FleetWorld.advance` applies the inputs of
tick k and moves to k + 1.  The ground-truth map observes every live vehicle's true
position at every tick (0 .. n_ticks), like the agents' own copies.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fleet_core.dynamics import step
from fleet_core.grid import ExplorationGrid
from fleet_core.params import MissionParams
from fleet_core.capacity import occupancy
from fleet_core.metrics import exit_distances, min_separation

from .scenario import Scenario

@dataclass
class FleetWorld:
    p: MissionParams
    scenario: Scenario
    states: np.ndarray = field(init=False)
    grid: ExplorationGrid = field(init=False)
    tick: int = 0
    live: set = field(init=False)
    lost: dict = field(default_factory=dict)           # vehicle -> tick it was declared lost
    exit_of: np.ndarray = field(init=False)
    rows: list = field(default_factory=list)           # CSV rows, one per vehicle per tick
    min_sep: float = float("inf")
    min_sep_tick: int = -1

    def __post_init__(self) -> None:
        self.states = np.array(self.scenario.states, dtype=float)
        self.grid = ExplorationGrid(self.p.field_size_m, self.p.d_grid, self.p.r_max)
        self.live = set(range(self.scenario.n_vehicles))
        self.exit_of = np.full(self.scenario.n_vehicles, -1, dtype=np.int64)
        self._observe()

    @property
    def finished(self) -> bool:
        return self.tick >= self.p.n_ticks

    def live_ids(self) -> list[int]:
        return sorted(self.live)

    def _observe(self) -> None:
        ids = self.live_ids()
        if ids:
            self.grid.observe(self.states[ids, :2])
            sep = min_separation(self.states[ids, :2])
            if sep < self.min_sep:
                self.min_sep, self.min_sep_tick = sep, self.tick

    def mark_lost(self, vehicle: int) -> None:
        """Declare ``vehicle`` lost at this tick: it flies this tick with zero input (it is
        recorded so), then leaves the mission at the next :meth:`advance`."""
        if vehicle in self.live and vehicle not in self.lost:
            self.lost[vehicle] = self.tick

    def advance(self, inputs: dict[int, np.ndarray]) -> None:
        """Apply tick k's inputs (vehicle -> (u_v, u_omega); missing ones fly with 0)."""
        u = np.zeros((self.scenario.n_vehicles, 2))
        for i, ui in inputs.items():
            u[i] = ui
        for i in self.lost:
            u[i] = 0.0
        ids = self.live_ids()
        self._record(u)
        if ids:
            self.states[ids] = step(self.states[ids], u[ids], self.p)
        self.live -= set(self.lost)
        self.tick += 1
        self._observe()
        if self.finished:
            self._record(np.zeros_like(u))

    def _record(self, u: np.ndarray) -> None:
        t = self.tick * self.p.dt_s
        for i in self.live_ids():
            x, y, v, psi, om = self.states[i]
            self.rows.append((self.tick, t, i, x, y, v, psi, om, u[i, 0], u[i, 1], int(self.exit_of[i])))

    def allocation_stats(self) -> dict:
        """Reassignments per vehicle and exit occupancy, from the recorded ``exit`` column."""
        n, m = self.scenario.n_vehicles, len(self.scenario.exits)
        last = np.full(n, -2)
        changes = np.zeros(n, dtype=int)
        occ_max = np.zeros(m, dtype=int)
        tick, counts = None, np.zeros(m, dtype=int)
        for r in self.rows:
            if r[0] != tick:
                occ_max = np.maximum(occ_max, counts)
                tick, counts = r[0], np.zeros(m, dtype=int)
            i, e = r[2], r[10]
            if last[i] != -2 and e != last[i]:
                changes[i] += 1
            last[i] = e
            if e >= 0:
                counts[e] += 1
        occ_max = np.maximum(occ_max, counts)
        final = occupancy(self.exit_of[self.live_ids()], m)
        return {
            "reassignments": changes.tolist(),
            "exit_occupancy_final": final.tolist(),
            "exit_occupancy_max": occ_max.tolist(),
            "capacity_exceeded": bool(np.any(occ_max > self.scenario.capacities)),
            "shares_exit": [bool(self.exit_of[i] >= 0 and final[self.exit_of[i]] > 1) for i in range(n)],
        }

    def metrics(self) -> dict:
        """Expl %, minimum separation and danger flag, d_exit per vehicle (survivors)."""
        ids = self.live_ids()
        d_exit = exit_distances(self.states[:, :2], self.scenario.exits, self.exit_of)
        alive = [float(d_exit[i]) if i in self.live else None for i in range(len(d_exit))]
        finite = [d for d in alive if d is not None and np.isfinite(d)]
        return {
            "expl_pct": self.grid.coverage_pct(),
            "min_separation_m": self.min_sep,
            "min_separation_tick": self.min_sep_tick,
            "danger": bool(self.min_sep < self.p.d_danger),
            "d_exit_m": alive,
            "d_exit_mean_m": float(np.mean(finite)) if finite else None,
            "lost_vehicles": [{"vehicle": i, "tick": t} for i, t in sorted(self.lost.items())],
            "ticks": self.tick,
            "survivors": ids,
            **self.allocation_stats(),
        }
