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

from .world import CSV_HEADER


def write_trajectories(rows, path: str | os.PathLike) -> None:
    with open(path, "w", newline="") as fh:
        fh.write(CSV_HEADER + "\n")
        w = csv.writer(fh, lineterminator="\n")
        for r in rows:
            w.writerow([r[0], f"{r[1]:.6f}", r[2]] + [repr(float(v)) for v in r[3:10]] + [r[10]])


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


def replay_map(cols: dict[str, np.ndarray], summary: dict) -> ExplorationGrid:
    grid = ExplorationGrid(summary["field_size_m"][0], summary["grid_spacing_m"], summary["r_max_m"])
    for tick in np.unique(cols["tick"]):
        sel = cols["tick"] == tick
        grid.observe(np.column_stack([cols["x"][sel], cols["y"][sel]]))
    return grid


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
    colours = plt.get_cmap("tab10")
    for v in np.unique(cols["vehicle"]).astype(int):
        sel = cols["vehicle"] == v
        x, y, ex = cols["x"][sel], cols["y"][sel], cols["exit"][sel].astype(int)
        # colour by the exit assigned at each tick; a segment joins ticks k and k+1
        for e in np.unique(ex):
            seg = ex == e
            seg = seg | np.concatenate([[False], seg[:-1]])
            ax.plot(np.where(seg, x, np.nan), np.where(seg, y, np.nan), "-", lw=1.4,
                    color=colours(int(e) % 10) if e >= 0 else "k")
        switch = np.flatnonzero(np.diff(ex) != 0) + 1
        ax.plot(x[switch], y[switch], "x", color="k", ms=8, mew=2)
        ax.plot(x[0], y[0], "o", color="k", ms=5)
        ax.plot(x[-1], y[-1], "^", color=colours(int(ex[-1]) % 10) if ex[-1] >= 0 else "k", ms=7,
                mec="k")
        ax.annotate(str(v), (x[0], y[0]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    for j, (x, y) in enumerate(exits):
        ax.plot(x, y, "s", ms=11, mfc="none", mec=colours(j % 10), mew=2)
        ax.add_patch(plt.Circle((x, y), summary.get("exit_ball_radius_m", 1.0), fill=False,
                                color=colours(j % 10), lw=0.8))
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
                 f"min sep {summary['min_separation_m']:.1f} m, mean d_exit "
                 f"{dex if dex is None else round(dex, 2)} m", fontsize=9)
    path = out_dir / filename
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
