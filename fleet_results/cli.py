"""Redraw a finished mission's figure from its files: ``python scripts/plot_mission.py DIR``
(or ``fleet-plot DIR``).

Reads DIR/summary.json and DIR/trajectories.csv (the map is replayed from the recorded
positions) and writes DIR/mission.png, or ``--out FILE``.  With ``--animate`` it writes
DIR/mission.gif instead (or ``--out FILE.gif``): the map filling up, the vehicles, their trails
and, from DIR/agent_<i>.json, their predicted paths, one frame every ``--every`` ticks (default:
at most 151 frames) at ``--fps`` frames a second.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a Ctrl-C while importing is one line, not a traceback

# isort: split

import argparse
import sys
from pathlib import Path

from fleet_cli.args import OneLineParser, fail, prog_name

PROG, ENTRY_POINT = "plot_mission.py", "fleet-plot"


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
    prog = prog_name(PROG, ENTRY_POINT)
    ap = OneLineParser(prog=prog, description=__doc__.split("\n\n")[0])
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
        return fail(prog, f"{d} has no {' or '.join(missing)}")
    if a.animate:
        return _animate(d, a, prog)
    if a.fps is not None or a.every is not None:
        return fail(prog, "--fps and --every need --animate")
    from .figure import plot_mission
    path = plot_mission(d)
    if a.out:
        Path(a.out).write_bytes(path.read_bytes())
        path = Path(a.out)
    print(path)
    return 0


def _animate(d: Path, a, prog: str) -> int:
    out = Path(a.out) if a.out else d / "mission.gif"
    if out.suffix.lower() != ".gif":
        return fail(prog, f"--out {out} must end in .gif with --animate")
    from .animate import load_mission, write_gif
    try:
        mission = load_mission(d, a.every)
    except (ValueError, KeyError, TypeError) as exc:      # a summary or CSV that is not a mission's
        return fail(prog, f"{d} does not hold a readable mission ({exc!r})")
    lost = mission.plans_missing
    if lost:
        which = "any vehicle" if len(lost) == mission.summary["n_vehicles"] else ", ".join(f"uav_{i}" for i in lost)
        print(f"{prog}: no predicted paths for {which} (no agent_<i>.json with plans in {d}): "
              f"animating without them", file=sys.stderr)
    print(write_gif(mission, out, a.fps or 10.0))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
