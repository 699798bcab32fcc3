"""Exploration grid of paper §4.1: graded coverage G in [0, 1] on a square lattice.

The field ``[0, L] x [0, L]`` is covered by ``n = ceil(L / d_grid)`` cells per side; cell
``(row, col)`` is centred at ``((col + 0.5) d, (row + 0.5) d)``, so row is the y index and the
flat index ``row * n + col`` matches the row-major layout of ``nav_msgs/OccupancyGrid``.
"""
from __future__ import annotations

import math

import numpy as np

from .ops import NUMPY


def f_expl(d, r_max: float, ops=NUMPY):
    """Sensor model of §4.1: ``(1 + cos(pi d / r_max)) / 2`` for d < r_max, else 0.

    Written as ``(1 + cos(pi min(d, r_max) / r_max)) / 2``, which is exactly 0 from r_max
    on (cos pi = -1), continuous with a continuous derivative, and needs no branch.
    """
    return 0.5 * (1.0 + ops.cos((np.pi / r_max) * ops.fmin(d, r_max)))


def footprint_reach(r_max: float, d_grid: float) -> int:
    """Cells either side of a vehicle's own cell whose centre can lie within r_max.

    A centre k cells away is at least (k - 1/2) d_grid from any point of the vehicle's cell,
    so k must satisfy (k - 1/2) d_grid < r_max.
    """
    return int(math.ceil(r_max / d_grid + 0.5)) - 1


def cells_per_side(field_size: float, d_grid: float) -> int:
    # round() first so that 78 / 2.5 = 31.2 and 75 / 2.5 = 30.000000004 both behave
    return int(math.ceil(round(field_size / d_grid, 9)))


class ExplorationGrid:
    """The matrix G of §4.1 with the update ``G+ = max(G, f_expl(d))``.

    Max is commutative and idempotent, so copies of the map that receive the same updates in
    any order hold identical values: that is what lets every agent's copy match the
    simulator's ground truth exactly.
    """

    def __init__(self, field_size: float, d_grid: float, r_max: float):
        self.n = cells_per_side(field_size, d_grid)
        self.d_grid = float(d_grid)
        self.r_max = float(r_max)
        self.G = np.zeros((self.n, self.n))
        self.centres = (np.arange(self.n) + 0.5) * self.d_grid
        self._reach = footprint_reach(self.r_max, self.d_grid)
        self._flat = np.arange(self.n * self.n).reshape(self.n, self.n)      # a cell's flat index

    @property
    def n_cells(self) -> int:
        return self.n * self.n

    def coverage_pct(self) -> float:
        """Expl (%) of Table 3: ``100 sum(G) / number of cells`` (READING_NOTES)."""
        return 100.0 * float(self.G.sum()) / self.n_cells

    def _window(self, x: float, y: float) -> tuple[slice, slice] | None:
        """The rows and columns of the cells whose centre can lie within r_max of (x, y)."""
        cx = int(math.floor(x / self.d_grid))
        cy = int(math.floor(y / self.d_grid))
        c0, c1 = max(cx - self._reach, 0), min(cx + self._reach + 1, self.n)
        r0, r1 = max(cy - self._reach, 0), min(cy + self._reach + 1, self.n)
        if c0 >= c1 or r0 >= r1:
            return None
        return slice(r0, r1), slice(c0, c1)

    def _levels(self, x: float, y: float, rows: slice, cols: slice) -> np.ndarray:
        """f_expl of every cell of the window (rows, cols) for a vehicle at (x, y)."""
        return f_expl(np.hypot(self.centres[cols][None, :] - x, self.centres[rows][:, None] - y), self.r_max)

    def footprint(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices and f_expl values of the cells a vehicle at (x, y) sees (f > 0)."""
        window = self._window(x, y)
        if window is None:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        f = self._levels(x, y, *window)
        keep = f > 0.0
        return self._flat[window][keep], f[keep]

    def observe(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the §4.1 update for vehicles at ``positions`` (k, 2).

        Returns the flat indices that rose and their new values (the grid delta).
        """
        keys, vals = [], []
        for x, y in np.atleast_2d(positions).tolist():
            window = self._window(x, y)
            if window is None:
                keys.append(np.zeros(0, dtype=np.int64))
                vals.append(np.zeros(0))
                continue
            f = self._levels(x, y, *window)
            # on the window of G itself (a view): a cell out of reach has f = 0, which never
            # exceeds G >= 0, so no mask of f > 0 is needed; boolean indexing goes row-major,
            # the flat indices ascend as footprint()'s do
            sub = self.G[window]
            up = f > sub
            rose = f[up]
            sub[up] = rose
            keys.append(self._flat[window][up])
            vals.append(rose)
        if len(keys) == 1:
            return keys[0], vals[0]              # a footprint's indices ascend (row-major)
        if not keys:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        # a cell that rose for several positions holds the last (the largest) value
        k, v = np.concatenate(keys), np.concatenate(vals)
        if not k.size:
            return k, v
        order = np.argsort(k, kind="stable")
        k, v = k[order], v[order]
        last = np.append(k[1:] != k[:-1], True)
        return k[last], v[last]

    def sweep(self, positions: np.ndarray) -> None:
        """The §4.1 update for many positions at once (a whole path's samples), without the delta
        :meth:`observe` returns: every position's footprint in one vectorised pass."""
        pts = np.asarray(positions, float).reshape(-1, 2)
        if not len(pts):
            return
        n, d = self.n, self.d_grid
        offs = np.arange(-self._reach, self._reach + 1)
        oc, orow = (a.ravel() for a in np.meshgrid(offs, offs))
        cols = np.floor(pts[:, 0] / d).astype(np.int64)[:, None] + oc[None, :]
        rows = np.floor(pts[:, 1] / d).astype(np.int64)[:, None] + orow[None, :]
        inside = (cols >= 0) & (cols < n) & (rows >= 0) & (rows < n)
        f = f_expl(np.hypot((cols + 0.5) * d - pts[:, 0:1], (rows + 0.5) * d - pts[:, 1:2]), self.r_max)
        np.maximum.at(self.G.reshape(-1), (rows * n + cols)[inside], f[inside])

    def apply_delta(self, idx: np.ndarray, values: np.ndarray) -> None:
        """Merge another copy's delta: ``G = max(G, values)`` at ``idx``."""
        flat = self.G.reshape(-1)
        np.maximum.at(flat, np.asarray(idx, dtype=np.int64), np.asarray(values, dtype=float))
