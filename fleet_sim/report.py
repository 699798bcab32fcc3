"""Mission outputs: ``trajectories.csv``, ``summary.json`` and the Fig. 5-style PNG.

Everything here reads or writes files only; the figure is rebuilt from the CSV and the
summary (the final map is replayed from the recorded positions, which gives the ground
truth exactly because the map update is a deterministic max).
"""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

from fleet_core.grid import ExplorationGrid

from .markers import exit_colour
from .world import CSV_HEADER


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
    from .scenario import make_scenario
    from .world import FleetWorld
    from .metrics import min_separation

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


def draw_exits(ax, exits: np.ndarray, ball_radius: float, colours) -> list:
    """Each exit as a hollow square with its reference ball (a circle of ``ball_radius``).

    Returns the (square, ball) artists of each exit, so that an animation can recolour them
    (:func:`set_exit_colour`)."""
    from matplotlib.patches import Circle
    artists = []
    for (x, y), c in zip(exits, colours):
        square, = ax.plot(x, y, "s", ms=11, mfc="none", mec=c, mew=2)
        ball = ax.add_patch(Circle((x, y), ball_radius, fill=False, color=c, lw=0.8))
        artists.append((square, ball))
    return artists


def set_exit_colour(artist: tuple, colour) -> None:
    square, ball = artist
    square.set_markeredgecolor(colour)
    ball.set_edgecolor(colour)


def agent_solve_times(out_dir: str | os.PathLike) -> tuple[list[float], list[float]]:
    """Every vehicle-step's solve time (wall ms, CPU ms) from the agent_<i>.json files of a
    mission's directory; a file an interrupted agent left unreadable is skipped."""
    wall: list[float] = []
    cpu: list[float] = []
    for f in sorted(Path(out_dir).glob("agent_*.json")):
        try:
            stats = json.loads(f.read_text())
            wall += stats["solve_ms"]
            cpu += stats["solve_cpu_ms"]
        except (ValueError, KeyError):
            pass
    return wall, cpu


def _or_none(value, digits: int) -> str:
    """A figure for a title or a line; 'n/a' where there is none (one vehicle has no separation)."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def plot_mission(out_dir: str | os.PathLike, filename: str = "mission.png") -> Path:
    """Final exploration map, trajectories coloured by assigned exit, starts and exits."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    summary = json.loads((out_dir / "summary.json").read_text())
    cols = read_trajectories(out_dir / "trajectories.csv")
    grid = replay_map(cols, summary)
    L = summary["field_size_m"][0]
    exits = np.array([[e["x"], e["y"]] for e in summary["exits"]])
    fig, ax = plt.subplots(figsize=(8, 7))
    im = ax.imshow(grid.G, origin="lower", extent=[0, grid.n * grid.d_grid, 0, grid.n * grid.d_grid],
                   cmap="Greys", vmin=0.0, vmax=1.8)   # G = 1 is mid-grey: every path colour stays visible
    fig.colorbar(im, ax=ax, shrink=0.7, label="exploration level G", ticks=[0, 0.25, 0.5, 0.75, 1.0])
    for v in np.unique(cols["vehicle"]).astype(int):
        sel = cols["vehicle"] == v
        x, y, ex = cols["x"][sel], cols["y"][sel], cols["exit"][sel].astype(int)
        # colour by the exit assigned at each tick; a segment joins ticks k and k+1
        for e in np.unique(ex):
            seg = ex == e
            seg = seg | np.concatenate([[False], seg[:-1]])
            ax.plot(np.where(seg, x, np.nan), np.where(seg, y, np.nan), "-", lw=1.4,
                    color=exit_colour(e, "k"))
        switch = np.flatnonzero(np.diff(ex) != 0) + 1
        ax.plot(x[switch], y[switch], "x", color="k", ms=8, mew=2)
        ax.plot(x[0], y[0], "o", color="k", ms=5)
        ax.plot(x[-1], y[-1], "^", color=exit_colour(ex[-1], "k"), ms=7, mec="k")
        ax.annotate(str(v), (x[0], y[0]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    draw_exits(ax, exits, summary.get("exit_ball_radius_m", 1.0), [exit_colour(j) for j in range(len(exits))])
    ax.set_xlim(0, L)
    ax.set_ylim(0, L)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    dex = summary.get("d_exit_mean_m")
    ax.plot([], [], "ko", ms=5, label="start")
    ax.plot([], [], "k^", ms=7, mfc="none", label="end")
    ax.plot([], [], "ks", ms=9, mfc="none", label="exit (colour = assigned vehicles' paths)")
    if cols["exit"].size and np.any(np.diff(cols["exit"][np.argsort(cols["vehicle"], kind="stable")]) != 0):
        ax.plot([], [], "kx", ms=8, mew=2, label="reassignment")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_title(f"config {summary['config']}, seed {summary['seed']}: Expl {summary['expl_pct']:.1f} %, "
                 f"min sep {_or_none(summary['min_separation_m'], 1)} m, mean d_exit "
                 f"{_or_none(dex, 2)} m", fontsize=9)
    path = out_dir / filename
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
