"""Table 3 campaigns without ROS: per-mission records, aggregation, the table, the figure.

``scripts/benchmark_table3.py`` flies the missions; everything that turns their summaries
into numbers lives here so that it can be tested with hand-computed values.

Definitions (``shared/paper/READING_NOTES.md``, "Definitions behind Table 3"):

* **Expl %** of a mission: its summary's ``expl_pct`` (graded coverage at the end);
  the table gives its mean and standard deviation over the missions.
* **danger %**: percentage of missions whose summary has ``danger`` set, i.e. some pair of
  vehicles came closer than ``d_danger`` at some tick.
* **d_exit** of a mission: its summary's ``d_exit_mean_m``, the mean over the surviving
  vehicles of the distance to the assigned exit at the end; the table gives its mean and
  standard deviation over the missions (missions with no survivor are left out of it).
* **ceiling**: the protocol's ideal Expl for the missions' parameters (:func:`mission_ceiling`),
  and each configuration's Expl as a percentage of it.
* **std** is the *sample* standard deviation (``ddof = 1``, divisor M - 1) everywhere: the
  missions are a sample of the random protocol, and the paper does not say which it used.
  With a single mission it is undefined and printed as a dash.

Mission m (0-based) of a campaign with seed S flies scenario seed S + m, whatever the
configuration, so that every configuration meets the same starts and exits.
"""
from __future__ import annotations

import csv
import functools
import json
import math
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from fleet_core.coverage import ceiling
from fleet_core.metrics import percentiles

from .figure import pyplot

# The paper's Table 3 as printed (70 missions): Expl % mean (std), danger %, d_exit m mean (std).
# The danger column is a count out of 70: 1/70 = 1.4, 4/70 = 5.7, 8/70 = 11.4; D's 8.5 reads as
# 6/70 = 8.57 truncated (or 5.95 missions).  Configurations the paper did not fly have no entry.
PAPER_TABLE3: dict[str, dict[str, Any]] = {
    "A": {"expl": (20.9, 3.0), "danger_pct": 1.4, "d_exit": (4.2, 0.2)},
    "B": {"expl": (44.4, 5.0), "danger_pct": 5.7, "d_exit": (8.4, 2.7)},
    "C": {"expl": (58.3, 3.2), "danger_pct": 11.4, "d_exit": (6.2, 1.7)},
    "D": {"expl": (59.1, 3.3), "danger_pct": 8.5, "d_exit": (6.5, 2.5)},
}

DASH = "\u2013"

CSV_FIELDS = ("config", "seed", "expl_pct", "danger", "min_separation_m", "min_separation_tick",
              "d_exit_mean_m", "d_exit_max_m", "reassignments_total", "lost_vehicles", "ticks",
              "interrupted", "wall_s", "solve_ms_median", "solve_ms_p95", "solve_cpu_ms_median",
              "solve_cpu_ms_p95")


def mission_seeds(seed: int, missions: int) -> list[int]:
    """Scenario seeds of a campaign: mission m (0-based) flies seed ``seed + m``."""
    return [seed + m for m in range(missions)]


def record_name(config: str, seed: int) -> str:
    return f"{config}_seed{seed}.json"


def _finite(v):
    """A JSON-safe number: None for a missing or non-finite one (inf separation with one vehicle)."""
    return float(v) if v is not None and math.isfinite(v) else None


def mission_record(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The small per-mission record a campaign keeps, from a ``run_inprocess`` summary.

    ``params`` (every mission parameter) is kept so that a resumed campaign can tell whether
    a record on disk belongs to the mission it is asked to fly.
    """
    d_exit_all = [_finite(d) for d in summary["d_exit_m"]]
    d_exit = [d for d in d_exit_all if d is not None]
    solve = summary.get("solve_ms") or []
    solve_cpu = summary.get("solve_cpu_ms") or []
    s, c = percentiles(solve), percentiles(solve_cpu)
    reassign = [int(r) for r in summary.get("reassignments", [])]
    return {
        "config": summary["config"],
        "seed": int(summary["seed"]),
        "expl_pct": float(summary["expl_pct"]),
        "danger": bool(summary["danger"]),
        "min_separation_m": _finite(summary["min_separation_m"]),
        "min_separation_tick": summary.get("min_separation_tick"),
        "d_exit_m": d_exit_all,
        "d_exit_mean_m": _finite(summary["d_exit_mean_m"]),
        "d_exit_max_m": max(d_exit) if d_exit else None,
        "reassignments": reassign,
        "reassignments_total": sum(reassign),
        "lost_vehicles": len(summary.get("lost_vehicles", [])),
        "capacity_exceeded": bool(summary.get("capacity_exceeded", False)),
        "ticks": int(summary["ticks"]),
        "interrupted": bool(summary["interrupted"]),
        "wall_s": float(summary["wall_s"]),
        "vehicle_steps": len(solve),
        "solve_ms_median": s["median"], "solve_ms_p95": s["p95"], "solve_ms_max": s["max"],
        "solve_cpu_ms_median": c["median"], "solve_cpu_ms_p95": c["p95"],
        "params": dict(summary["params"]),
    }


def write_json_atomic(obj: Any, path: str | os.PathLike) -> None:
    """Write ``obj`` as JSON so that ``path`` is either absent or complete: a temporary file in
    the same directory, flushed to disk, then renamed over ``path`` (atomic on POSIX)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=1, allow_nan=False)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_record(path: str | os.PathLike) -> dict | None:
    """A record written by :func:`write_json_atomic`, or None if absent or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def param_differences(on_disk: Mapping[str, Any], now: Mapping[str, Any],
                      defaults: Mapping[str, Any] | None = None) -> list[str]:
    """``name on_disk_value on disk, now_value now`` for every parameter of ``now`` that differs.

    A parameter added to the code after a record was written is taken at its default in that
    record (``defaults``), so adding one does not invalidate a campaign in progress unless this
    run changes it; a parameter that no longer exists is ignored.
    """
    defaults = defaults or {}
    out = []
    for k in sorted(now):
        old = on_disk[k] if k in on_disk else defaults.get(k)
        if old != now[k]:
            out.append(f"{k} {old!r} on disk, {now[k]!r} now")
    return out


def mean_std(values: Iterable[float]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (ddof = 1); (None, None) for no value, std None for one."""
    a = np.asarray([v for v in values if v is not None], dtype=float)
    if a.size == 0:
        return None, None
    return float(a.mean()), (float(a.std(ddof=1)) if a.size > 1 else None)


@dataclass(frozen=True)
class Row:
    """One configuration's line of Table 3."""

    config: str
    missions: int
    expl_mean: float | None
    expl_std: float | None
    danger_pct: float | None
    d_exit_mean: float | None
    d_exit_std: float | None
    min_sep_min: float | None
    d_exit_worst: float | None = None      # the largest final distance of any vehicle, any mission
    ceiling: float | None = None           # the protocol's ideal Expl (mission_ceiling), mean over missions

    @property
    def of_ceiling(self) -> float | None:
        """Expl as a percentage of the ceiling."""
        if self.expl_mean is None or not self.ceiling:
            return None
        return 100.0 * self.expl_mean / self.ceiling


@functools.lru_cache(maxsize=64)
def _ceiling(field: float, d_grid: float, r_max: float, length: float) -> float:
    return ceiling(field, d_grid, r_max, length)[0]


def mission_ceiling(params: Mapping[str, Any] | None) -> float | None:
    """The protocol's ideal Expl (%) for a mission's parameters (fleet_core.coverage.ceiling):
    n_vehicles x duration x v_max metres of straight lanes at the best spacing, no turns, no
    transit, no leg home; None without parameters."""
    if not params:
        return None
    length = params["n_vehicles"] * params["duration_s"] * params["v_max"]
    return _ceiling(float(params["field_size_m"]), float(params["d_grid"]), float(params["r_max"]), float(length))


def aggregate(records: Iterable[Mapping[str, Any]], configs: Sequence[str]) -> list[Row]:
    """One :class:`Row` per configuration of ``configs`` (in that order) from mission records."""
    by_cfg: dict[str, list[Mapping[str, Any]]] = {c: [] for c in configs}
    for r in records:
        if r["config"] in by_cfg:
            by_cfg[r["config"]].append(r)
    rows = []
    for c in configs:
        rs = by_cfg[c]
        expl_m, expl_s = mean_std(r["expl_pct"] for r in rs)
        dex_m, dex_s = mean_std(r["d_exit_mean_m"] for r in rs)
        danger = 100.0 * sum(bool(r["danger"]) for r in rs) / len(rs) if rs else None
        seps = [r["min_separation_m"] for r in rs if r["min_separation_m"] is not None]
        worst = [r["d_exit_max_m"] for r in rs if r.get("d_exit_max_m") is not None]
        ceilings = [v for v in (mission_ceiling(r.get("params")) for r in rs) if v is not None]
        rows.append(Row(c, len(rs), expl_m, expl_s, danger, dex_m, dex_s, min(seps) if seps else None,
                        max(worst) if worst else None, float(np.mean(ceilings)) if ceilings else None))
    return rows


def _num(v: float | None, digits: int) -> str:
    return DASH if v is None else f"{v:.{digits}f}"


def _mean_std(m: float | None, s: float | None, digits: int) -> str:
    if m is None:
        return DASH
    return f"{m:.{digits}f} ({_num(s, digits)})"


TABLE_HEADER = ("| config | missions | Expl % mean (std) | paper | ceiling % | of ceiling % | danger % | paper "
                "| d_exit m mean (std) | paper | worst d_exit m | min sep m |")


def table_row(row: Row, paper: Mapping[str, Mapping[str, Any]] = PAPER_TABLE3) -> str:
    """The markdown line of one configuration, the paper's figures beside ours (a dash where
    the paper has none)."""
    ref = paper.get(row.config)
    p_expl = _mean_std(*ref["expl"], 1) if ref else DASH
    p_danger = _num(ref["danger_pct"], 1) if ref else DASH
    p_dexit = _mean_std(*ref["d_exit"], 1) if ref else DASH
    cells = [row.config, str(row.missions), _mean_std(row.expl_mean, row.expl_std, 1), p_expl,
             _num(row.ceiling, 1), _num(row.of_ceiling, 1), _num(row.danger_pct, 1), p_danger, _mean_std(row.d_exit_mean, row.d_exit_std, 2), p_dexit,
             _num(row.d_exit_worst, 2), _num(row.min_sep_min, 2)]
    return "| " + " | ".join(cells) + " |"


def markdown_table(rows: Sequence[Row], paper: Mapping[str, Mapping[str, Any]] = PAPER_TABLE3) -> str:
    """Table 3 in the paper's format (rows = configurations) with the paper's figures beside."""
    ncol = TABLE_HEADER.count("|") - 1
    sep = "|" + "|".join([" --- "] * ncol) + "|"
    return "\n".join([TABLE_HEADER, sep] + [table_row(r, paper) for r in rows]) + "\n"


def table_notes(d_danger: float, seeds: Sequence[int]) -> str:
    """The sentences printed under the table: what each column means."""
    span = (f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}-{seeds[-1]}") if seeds else "no seed"
    return (f"Missions: {span}, the same for every configuration.  Expl: graded coverage at the end; "
            f"danger: % of missions where some pair came closer than d_danger = {d_danger:g} m at some tick; "
            f"d_exit: mean over vehicles of the final distance to the assigned exit; std: sample standard "
            f"deviation (M - 1) over missions; worst d_exit: the farthest any vehicle ended from its exit in "
            f"any mission; min sep: smallest separation over all missions; ceiling: the protocol's ideal "
            f"Expl, n x duration x v_max metres of straight lanes at the best spacing with no turn, transit "
            f"or leg home (fleet_core.coverage.ceiling), and Expl as a share of it.  "
            f"paper: Table 3 of the reference paper (70 missions; {DASH} where it has no figure).\n")


def write_missions_csv(records: Iterable[Mapping[str, Any]], path: str | os.PathLike) -> int:
    """``missions.csv``, one row per mission (CSV_FIELDS); returns the number of rows."""
    n = 0
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(CSV_FIELDS)
        for r in records:
            w.writerow(["" if r.get(k) is None else r.get(k) for k in CSV_FIELDS])
            n += 1
    return n


def import_plotting_in_background() -> threading.Thread:
    """Import matplotlib (:func:`fleet_results.figure.pyplot`) in a daemon thread: a campaign's
    parent does it once a worker has run out of missions, so the 0.4-0.6 s import overlaps the
    last missions instead of following them.  :func:`plot_campaign` then finds the modules
    loaded (or waits on Python's import lock for the thread to finish them)."""
    thread = threading.Thread(target=pyplot, name="import_matplotlib", daemon=True)
    thread.start()
    return thread


def plot_campaign(records: Sequence[Mapping[str, Any]], configs: Sequence[str], path: str | os.PathLike,
                  d_danger: float) -> None:
    """``table3.png``: box plots of Expl %, minimum separation and d_exit per configuration."""
    plt = pyplot()

    def col(name):
        return [[r[name] for r in records if r["config"] == c and r.get(name) is not None] for c in configs]

    panels = (("expl_pct", "Expl (%)"), ("min_separation_m", "min separation (m)"),
              ("d_exit_mean_m", "d_exit, mean over vehicles (m)"))
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for ax, (name, label) in zip(axes, panels):
        data = col(name)
        ax.boxplot([d if d else [float("nan")] for d in data], showmeans=True)
        ax.set_xticks(range(1, len(configs) + 1), configs)
        ax.set_title(label)
        ax.grid(axis="y", alpha=0.3)
        if name == "min_separation_m":
            ax.axhline(d_danger, color="r", ls="--", lw=1, label=f"d_danger = {d_danger:g} m")
            ax.legend(loc="lower right", fontsize=8)
    n = {c: sum(r["config"] == c for r in records) for c in configs}
    fig.suptitle("Table 3 campaign: " + ", ".join(f"{c} {n[c]}" for c in configs) + " missions")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
