"""A finished mission as an animated GIF, the way the paper's Figs. 4-6 show it.

The exploration map fills up (replayed from ``trajectories.csv`` with the simulator's own grid,
:func:`fleet_sim.records.replay_map_by_tick`), the vehicles fly (triangles) leaving trails
coloured by the exit assigned at each tick, each with the path it has just planned (dashed, from
``agent_<i>.json``'s ``plans``), and the exits with their reference balls take the colour of
their exit when some vehicle is assigned to them (grey when none is).

The frames are computed first as plain data (:func:`load_mission`), then drawn
(:func:`write_gif`, matplotlib's PillowWriter), so that what a frame shows can be checked
without reading images.  Files only, no ROS.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fleet_core.palette import exit_colour
from fleet_sim.records import read_trajectories, replay_map_by_tick

from .figure import draw_exits, map_colours, pyplot, set_exit_colour

# at most this many frames by default: a 300-tick mission, every 2nd tick, renders in about
# 12 s of CPU into a 2.7 MB GIF (measured, 4 vehicles, 448 x 392 px)
MAX_FRAMES = 151
UNASSIGNED = (0.6, 0.6, 0.6)       # an exit no vehicle is assigned to (darker than the map's grey)
FRAME_PX, DPI = (448, 392), 72     # 72 dpi: tick labels are redrawn every frame and cost most


@dataclass
class Frame:
    """What one frame shows: the map after tick ``tick``'s update and the fleet at that tick.

    ``poses`` (x, y, psi) and ``exit_of`` are per vehicle recorded at the tick (the live ones);
    ``trail`` is how many of a vehicle's recorded rows its trail has reached (all vehicles
    that ever flew); ``plans`` holds the (Hp + 1, 2) path a vehicle planned at this tick,
    current position first (none at the final tick, or without agent files).
    """

    tick: int
    t: float
    G: np.ndarray
    expl_pct: float
    poses: dict[int, tuple[float, float, float]]
    exit_of: dict[int, int]
    trail: dict[int, int]
    occupancy: np.ndarray
    title: str
    plans: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class Mission:
    summary: dict
    exits: np.ndarray
    tracks: dict[int, dict[str, np.ndarray]]     # vehicle -> recorded columns, tick order
    frames: list[Frame]
    plans_missing: list[int]                    # vehicles without recorded plans


def default_every(last_tick: int, max_frames: int = MAX_FRAMES) -> int:
    """One frame per tick, subsampled so that there are at most ``max_frames`` frames."""
    return max(1, math.ceil(last_tick / max(max_frames - 1, 1)))


def frame_ticks(last_tick: int, every: int) -> list[int]:
    """Ticks 0, every, 2 every, ... and always the last one (it carries the final Expl)."""
    ticks = list(range(0, last_tick + 1, every))
    if ticks[-1] != last_tick:
        ticks.append(last_tick)
    return ticks


def load_plans(out_dir: str | os.PathLike, n_vehicles: int) -> tuple[dict[int, dict[int, np.ndarray]], list[int]]:
    """Each vehicle's plans by tick from ``agent_<i>.json``, and the vehicles that have none
    (no file: the agents ran without ``out_dir``; or a file from before plans were kept)."""
    plans, missing = {}, []
    for i in range(n_vehicles):
        try:
            got = json.loads((Path(out_dir) / f"agent_{i}.json").read_text())["plans"]
            plans[i] = {int(k): np.asarray(xy, dtype=float).reshape(-1, 2) for k, xy in got}
        except (OSError, ValueError, KeyError, TypeError):
            missing.append(i)
    return plans, missing


def frame_title(summary: dict, t: float, expl_pct: float) -> str:
    return f"config {summary['config']}, seed {summary['seed']}:  t = {t:g} s,  Expl {expl_pct:.1f} %"


def load_mission(out_dir: str | os.PathLike, every: int | None = None) -> Mission:
    """The frames of the mission in ``out_dir`` (summary.json, trajectories.csv and, if there,
    agent_<i>.json), one every ``every`` ticks (default :func:`default_every`)."""
    out_dir = Path(out_dir)
    summary = json.loads((out_dir / "summary.json").read_text())
    cols = read_trajectories(out_dir / "trajectories.csv")
    if cols["tick"].size == 0:
        raise ValueError(f"{out_dir / 'trajectories.csv'} holds no tick")
    exits = np.array([[e["x"], e["y"]] for e in summary["exits"]], dtype=float).reshape(-1, 2)
    last = int(cols["tick"].max())
    ticks = frame_ticks(last, every or default_every(last))
    want = set(ticks)
    n = int(summary["n_vehicles"])
    plans, missing = load_plans(out_dir, n)
    tracks = {}
    for v in np.unique(cols["vehicle"]).astype(int):
        sel = cols["vehicle"] == v
        tracks[int(v)] = {k: cols[k][sel] for k in ("tick", "x", "y", "psi", "exit")}
    dt = float(summary["dt_s"])
    frames = []
    for tick, grid in replay_map_by_tick(cols, summary):
        if tick not in want:
            continue
        poses, exit_of, trail = {}, {}, {}
        for v, tr in tracks.items():
            reached = int(np.searchsorted(tr["tick"], tick, side="right"))
            if reached:
                trail[v] = reached
            if reached and tr["tick"][reached - 1] == tick:
                r = reached - 1
                poses[v] = (float(tr["x"][r]), float(tr["y"][r]), float(tr["psi"][r]))
                exit_of[v] = int(tr["exit"][r])
        ex = np.array([e for e in exit_of.values() if e >= 0], dtype=np.int64)
        pct = grid.coverage_pct()
        frames.append(Frame(tick=tick, t=tick * dt, G=grid.G.copy(), expl_pct=pct, poses=poses,
                            exit_of=exit_of, trail=trail, occupancy=np.bincount(ex, minlength=len(exits)),
                            title=frame_title(summary, tick * dt, pct),
                            plans={v: plans[v][tick] for v in poses if tick in plans.get(v, {})}))
    return Mission(summary, exits, tracks, frames, missing)


def _triangle(x: float, y: float, psi: float, size: float) -> np.ndarray:
    """Vertices of a triangle centred on (x, y), its nose towards heading ``psi``."""
    ang = psi + np.array([0.0, 2.5, -2.5])
    r = size * np.array([1.0, 0.7, 0.7])
    return np.column_stack([x + r * np.cos(ang), y + r * np.sin(ang)])


def write_gif(mission: Mission, path: str | os.PathLike, fps: float = 10.0) -> Path:
    """Draw every frame of ``mission`` into the GIF ``path``."""
    plt = pyplot()
    from matplotlib.animation import PillowWriter
    from matplotlib.collections import LineCollection
    from matplotlib.layout_engine import TightLayoutEngine
    from matplotlib.patches import Polygon

    s = mission.summary
    L = float(s["field_size_m"][0])
    first = mission.frames[0]
    fig, ax = plt.subplots(figsize=(FRAME_PX[0] / DPI, FRAME_PX[1] / DPI))
    side = first.G.shape[0] * float(s["grid_spacing_m"])
    im = ax.imshow(first.G, origin="lower", extent=[0, side, 0, side], cmap=map_colours(), vmin=0.0, vmax=1.0,
                   interpolation="nearest")     # as mission.png: G = 1 is mid-grey
    fig.colorbar(im, ax=ax, shrink=0.7, label="exploration level G", ticks=[0, 0.25, 0.5, 0.75, 1.0])
    exit_art = draw_exits(ax, mission.exits, s.get("exit_ball_radius_m", 1.0),
                          [exit_colour(j) for j in range(len(mission.exits))])
    size = L / 45.0
    trails, plans, bodies, segs, seg_rgb = {}, {}, {}, {}, {}
    for v, tr in mission.tracks.items():
        pts = np.column_stack([tr["x"], tr["y"]])
        segs[v] = np.stack([pts[:-1], pts[1:]], axis=1) if len(pts) > 1 else np.zeros((0, 2, 2))
        # segment k -> k+1 is flown under the exit of tick k, as in mission.png
        seg_rgb[v] = [exit_colour(e, "k") for e in tr["exit"][:-1]]
        ax.plot(tr["x"][0], tr["y"][0], "o", color="k", ms=3)
        trails[v] = ax.add_collection(LineCollection([], linewidths=1.4))
        plans[v], = ax.plot([], [], "--", lw=1.0)
        bodies[v] = ax.add_patch(Polygon(_triangle(0, 0, 0, size), closed=True, ec="k", lw=0.6, zorder=5))
    ax.set_xlim(0, L)
    ax.set_ylim(0, L)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    ax.plot([], [], "k-", lw=1.4, label="trail (colour = assigned exit)")
    if not mission.plans_missing or len(mission.plans_missing) < len(mission.tracks):
        ax.plot([], [], "k--", lw=1.0, label="predicted path")
    ax.plot([], [], "ks", ms=8, mfc="none", label="exit, reference ball (grey: unassigned)")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    title = ax.set_title(first.title, fontsize=9)
    # lay out once; fig.tight_layout() would leave a layout engine that draws every frame twice
    TightLayoutEngine().execute(fig)

    def draw(fr: Frame) -> None:
        im.set_data(fr.G)
        title.set_text(fr.title)
        for j, art in enumerate(exit_art):
            set_exit_colour(art, exit_colour(j) if fr.occupancy[j] > 0 else UNASSIGNED)
        for v in mission.tracks:
            k = max(fr.trail.get(v, 0) - 1, 0)
            trails[v].set_segments(segs[v][:k])
            trails[v].set_color(seg_rgb[v][:k])
            if v in fr.poses:
                x, y, psi = fr.poses[v]
                rgb = exit_colour(fr.exit_of[v], "k")
                bodies[v].set_xy(_triangle(x, y, psi, size))
                bodies[v].set_facecolor(rgb)
                bodies[v].set_visible(True)
            else:
                bodies[v].set_visible(False)      # lost, or not yet recorded
            if v in fr.plans:
                plans[v].set_data(fr.plans[v][:, 0], fr.plans[v][:, 1])
                plans[v].set_color(exit_colour(fr.exit_of[v], "k"))
                plans[v].set_visible(True)
            else:
                plans[v].set_visible(False)

    path = Path(path)
    writer = PillowWriter(fps=fps)
    try:
        with writer.saving(fig, str(path), DPI):
            for fr in mission.frames:
                draw(fr)
                writer.grab_frame()
    finally:
        plt.close(fig)
    return path


def animate_mission(out_dir: str | os.PathLike, out: str | os.PathLike | None = None, fps: float = 10.0,
                    every: int | None = None) -> tuple[Path, Mission]:
    """Write the GIF of the mission in ``out_dir`` (default ``out_dir/mission.gif``)."""
    mission = load_mission(out_dir, every)
    path = write_gif(mission, out or Path(out_dir) / "mission.gif", fps)
    return path, mission
