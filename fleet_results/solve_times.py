"""Reading the agents' own records: ``agent_<i>.json`` (per-tick solve times, predicted paths)."""
from __future__ import annotations

import json
import os
from pathlib import Path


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
