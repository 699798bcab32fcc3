#!/usr/bin/env python3
"""Redraw a finished mission's figure from its files: ``python scripts/plot_mission.py DIR``.

Reads DIR/summary.json and DIR/trajectories.csv (the map is replayed from the recorded
positions) and writes DIR/mission.png, or ``--out FILE``.  With ``--animate`` it writes
DIR/mission.gif instead (or ``--out FILE.gif``): the map filling up, the vehicles, their trails
and, from DIR/agent_<i>.json, their predicted paths, one frame every ``--every`` ticks (default:
at most 151 frames) at ``--fps`` frames a second.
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


def _fps(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of frames per second, got {text!r}") from None
    if not 0 < v <= 50:                 # GIF delays are whole hundredths of a second
        raise argparse.ArgumentTypeError(f"must be in (0, 50] frames per second, got {text}")
    return v


def _every(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of ticks >= 1, got {text!r}")
    return v


def main(argv=None) -> int:
    ap = OneLineParser(prog="plot_mission.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", help="a run_fleet.py output directory")
    ap.add_argument("--out", default=None, help="file to write (default DIR/mission.png, or DIR/mission.gif "
                                                "with --animate)")
    ap.add_argument("--animate", action="store_true", help="write an animated GIF of the mission")
    ap.add_argument("--fps", type=_fps, default=None,
                    help="GIF frames per second (default 10)")
    ap.add_argument("--every", type=_every, default=None, metavar="K",
                    help="one frame every K ticks (default: one per tick, subsampled to at most 151 frames)")
    a = ap.parse_args(argv)
    d = Path(a.dir)
    missing = [n for n in ("summary.json", "trajectories.csv") if not (d / n).is_file()]
    if missing:
        print(f"plot_mission.py: error: {d} has no {' or '.join(missing)}", file=sys.stderr)
        return 2
    if a.animate:
        return _animate(d, a)
    if a.fps is not None or a.every is not None:
        print("plot_mission.py: error: --fps and --every need --animate", file=sys.stderr)
        return 2
    from fleet_sim.report import plot_mission
    path = plot_mission(d)
    if a.out:
        Path(a.out).write_bytes(path.read_bytes())
        path = Path(a.out)
    print(path)
    return 0


def _animate(d: Path, a) -> int:
    out = Path(a.out) if a.out else d / "mission.gif"
    if out.suffix.lower() != ".gif":
        print(f"plot_mission.py: error: --out {out} must end in .gif with --animate", file=sys.stderr)
        return 2
    from fleet_sim.animate import load_mission, write_gif
    try:
        mission = load_mission(d, a.every)
    except (ValueError, KeyError, TypeError) as exc:      # a summary or CSV that is not a mission's
        print(f"plot_mission.py: error: {d} does not hold a readable mission ({exc!r})", file=sys.stderr)
        return 2
    lost = mission.plans_missing
    if lost:
        which = "any vehicle" if len(lost) == mission.summary["n_vehicles"] else ", ".join(f"uav_{i}" for i in lost)
        print(f"plot_mission.py: no predicted paths for {which} (no agent_<i>.json with plans in {d}): "
              f"animating without them", file=sys.stderr)
    print(write_gif(mission, out, a.fps or 10.0))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
