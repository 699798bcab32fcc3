"""The simulator's records: ``trajectories.csv`` (its schema), ``summary.json``, and the
replay of a mission from them.

Everything here reads or writes files only.  The map is replayed from the recorded
positions, which gives the ground truth exactly because the map update is a deterministic
max; a summary can be rebuilt from the CSV alone (after a simulator death).
"""
from __future__ import annotations

import csv
import json
import math
import os
import re
from pathlib import Path

import numpy as np

from fleet_core.grid import ExplorationGrid
from fleet_core.metrics import min_separation

from .scenario import make_scenario
from .world import FleetWorld

CSV_HEADER = "tick,t,vehicle,x,y,v,psi,omega,u_v,u_omega,exit"
# the simulator's log lines at tick 0 and at the mission's end, with their wall-clock stamps
_LOOP_STAMP = re.compile(r"\[(\d+\.\d+)\] \[fleet_sim\]: (fleet ready: tick 0|mission complete)")


class TrajectoryWriter:
    """``trajectories.csv``, appended and flushed tick by tick, so that whatever happens to the
    simulator the file holds every tick it finished."""

    def __init__(self, path: str | os.PathLike):
        self._fh = open(path, "w", newline="")
        self._fh.write(CSV_HEADER + "\n")
        self._csv = csv.writer(self._fh, lineterminator="\n")

    def append(self, rows) -> None:
        for r in rows:
            self._csv.writerow([r[0], f"{r[1]:.6f}", r[2]] + [repr(float(v)) for v in r[3:10]] + [r[10]])
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def write_trajectories(rows, path: str | os.PathLike) -> None:
    w = TrajectoryWriter(path)
    w.append(rows)
    w.close()


def last_recorded_tick(path: str | os.PathLike) -> int | None:
    """The tick of the last complete row of a ``trajectories.csv`` being streamed (None while it
    has none, or does not exist yet): cheap enough to poll, it reads only the file's tail."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            tail = fh.read()
    except OSError:
        return None
    lines = tail.split(b"\n")[:-1]           # the part after the last newline may be half written
    for line in reversed(lines):
        head = line.split(b",", 1)[0]
        if head.isdigit():
            return int(head)
    return None


def loop_stamps(path: str | os.PathLike) -> tuple[float, float] | None:
    """The wall-clock stamps (s since the epoch, as the log prints them) of tick 0 and of the
    mission's end in the simulator's log ``path``; None when either line or the file is missing."""
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return None
    stamps = {m.group(2): float(m.group(1)) for m in _LOOP_STAMP.finditer(text)}
    if "fleet ready: tick 0" in stamps and "mission complete" in stamps:
        return stamps["fleet ready: tick 0"], stamps["mission complete"]
    return None


def read_trajectories(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Columns of a trajectories.csv as arrays keyed by header name."""
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float)
    data = np.atleast_1d(data)
    return {name: data[name] for name in data.dtype.names}


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        return _clean(value.item())
    return value


def write_json(data: dict, path: str | os.PathLike) -> None:
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(_clean(data), indent=2) + "\n")
    tmp.replace(path)


def mission_summary(p, scenario, world, interrupted: bool) -> dict:
    """The ``summary.json`` content for mission ``p`` in the state ``world`` (a FleetWorld)."""
    out = {
        "config": p.config, "seed": p.seed, "scenario": p.scenario,
        "n_vehicles": p.n_vehicles, "duration_s": p.duration_s, "dt_s": p.dt_s,
        "field_size_m": [p.field_size_m, p.field_size_m], "grid_spacing_m": p.d_grid,
        "r_max_m": p.r_max, "d_danger_m": p.d_danger, "d_safe_m": p.d_safe,
        "exit_ball_radius_m": p.exit_ball_radius_m,
        "exits": [{"x": float(x), "y": float(y), "capacity": int(c)}
                  for (x, y), c in zip(scenario.exits, scenario.capacities)],
        "starts": [{"x": float(s[0]), "y": float(s[1]), "psi": float(s[3])} for s in scenario.states],
        "interrupted": interrupted,
        "final_assignment": [int(e) for e in world.exit_of],
        "params": p.to_dict(),
    }
    out.update(world.metrics())
    return out


def summary_from_trajectories(p, path: str | os.PathLike) -> dict:
    """Rebuild the summary of mission ``p`` from its ``trajectories.csv`` alone.

    Used when the simulator died before writing one: every metric follows from the recorded
    rows (the map is replayed, the scenario is the seed's), and the result says
    ``interrupted``.
    """
    scenario = make_scenario(p)
    world = FleetWorld(p, scenario)
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            rows.append((int(r["tick"]), float(r["t"]), int(r["vehicle"]), *(float(r[k]) for k in
                         ("x", "y", "v", "psi", "omega", "u_v", "u_omega")), int(r["exit"])))
    world.rows = rows
    if rows:
        last = rows[-1][0]
        # as the simulator counts: rows of tick k are written when k is integrated, so k + 1
        # ticks were flown (the final tick's rows, at n_ticks, are the end state)
        world.tick = last if last >= p.n_ticks else last + 1
        world.grid = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
        world.min_sep, world.min_sep_tick = float("inf"), -1
        by_tick: dict[int, list] = {}
        for r in rows:
            by_tick.setdefault(r[0], []).append(r)
        for t in sorted(by_tick):
            at = by_tick[t]
            pos = np.array([[r[3], r[4]] for r in at])
            world.grid.observe(pos)
            sep = min_separation(pos)
            if sep < world.min_sep:
                world.min_sep, world.min_sep_tick = sep, t
            for r in at:
                world.states[r[2]] = r[3:8]
                world.exit_of[r[2]] = r[10]
        seen_last = {r[2] for r in by_tick[last]}
        last_of = {r[2]: r[0] for r in rows}           # rows are in tick order
        for i in range(p.n_vehicles):
            if i not in seen_last:
                world.lost[i] = last_of.get(i, 0)
        world.live = seen_last
    return mission_summary(p, scenario, world, interrupted=True)


def replay_map_by_tick(cols: dict[str, np.ndarray], summary: dict):
    """Yield ``(tick, grid)`` after each recorded tick's map update, as the simulator made it:
    every vehicle recorded at tick k observes from its position at k (the same grid object,
    updated in place)."""
    grid = ExplorationGrid(summary["field_size_m"][0], summary["grid_spacing_m"], summary["r_max_m"])
    ticks = cols["tick"]
    for tick in np.unique(ticks):
        sel = ticks == tick
        grid.observe(np.column_stack([cols["x"][sel], cols["y"][sel]]))
        yield int(tick), grid


def replay_map(cols: dict[str, np.ndarray], summary: dict) -> ExplorationGrid:
    """The final map of a mission, replayed from its recorded positions."""
    grid = ExplorationGrid(summary["field_size_m"][0], summary["grid_spacing_m"], summary["r_max_m"])
    for _, grid in replay_map_by_tick(cols, summary):
        pass
    return grid
