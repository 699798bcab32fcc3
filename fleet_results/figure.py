"""The mission figure (Figs. 5 and 6 style), rebuilt from a mission's files.

``mission.png``: final exploration map, trajectories coloured by the exit assigned at each
tick, reassignments, starts, ends and exits with their reference balls.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from fleet_core.palette import exit_colour
from fleet_sim.records import read_trajectories, replay_map


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only: no display needed), imported on first
    use, since the import alone takes 0.4-0.6 s (measured)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


# G = 1 is drawn mid-grey, not black, so that every path colour stays visible on explored ground
MAP_DARKEST = 1.0 / 1.8


def map_colours():
    """The map's colormap: matplotlib's Greys from white to mid-grey only (G in [0, 1] maps to
    Greys(G / 1.8)), so that the colour bar ends at G = 1 instead of running on to 1.8."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    return ListedColormap(plt.get_cmap("Greys")(np.linspace(0.0, MAP_DARKEST, 256)), name="GreysToMid")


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


def _or_none(value, digits: int) -> str:
    """A figure for a title or a line; 'n/a' where there is none (one vehicle has no separation)."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def plot_mission(out_dir: str | os.PathLike, filename: str = "mission.png") -> Path:
    """Final exploration map, trajectories coloured by assigned exit, starts and exits."""
    plt = pyplot()
    out_dir = Path(out_dir)
    summary = json.loads((out_dir / "summary.json").read_text())
    cols = read_trajectories(out_dir / "trajectories.csv")
    grid = replay_map(cols, summary)
    L = summary["field_size_m"][0]
    exits = np.array([[e["x"], e["y"]] for e in summary["exits"]])
    fig, ax = plt.subplots(figsize=(8, 7))
    im = ax.imshow(grid.G, origin="lower", extent=[0, grid.n * grid.d_grid, 0, grid.n * grid.d_grid],
                   cmap=map_colours(), vmin=0.0, vmax=1.0)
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
