"""The exit colours every view of a mission shares: ``mission.png``, the GIF and RViz.

matplotlib's ``tab10`` qualitative palette, written out so that the ROS viewer does not
import matplotlib (a test keeps the two equal); exit j has colour j mod 10.
"""
from __future__ import annotations

EXIT_PALETTE_HEX = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
                    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
EXIT_PALETTE = tuple(tuple(int(h[k:k + 2], 16) / 255.0 for k in (1, 3, 5)) for h in EXIT_PALETTE_HEX)
# an exit nobody is assigned to, a vehicle without an exit: lighter than tab10's own grey
NEUTRAL = (0.8, 0.8, 0.8)


def exit_colour(e: int, default=NEUTRAL):
    """RGB of exit ``e`` (``default`` for -1, no exit)."""
    e = int(e)
    return EXIT_PALETTE[e % len(EXIT_PALETTE)] if e >= 0 else default
