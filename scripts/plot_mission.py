#!/usr/bin/env python3
"""Redraw a finished mission's figure from its files: ``python scripts/plot_mission.py DIR``.

Reads DIR/summary.json and DIR/trajectories.csv (the map is replayed from the recorded
positions) and writes DIR/mission.png, or ``--out FILE``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


class OneLineParser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def main(argv=None) -> int:
    ap = OneLineParser(prog="plot_mission.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", help="a run_fleet.py output directory")
    ap.add_argument("--out", default=None, help="PNG file to write (default DIR/mission.png)")
    a = ap.parse_args(argv)
    d = Path(a.dir)
    missing = [n for n in ("summary.json", "trajectories.csv") if not (d / n).is_file()]
    if missing:
        print(f"plot_mission.py: error: {d} has no {' or '.join(missing)}", file=sys.stderr)
        return 2
    from fleet_sim.report import plot_mission
    path = plot_mission(d)
    if a.out:
        Path(a.out).write_bytes(path.read_bytes())
        path = Path(a.out)
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
