"""Mission metrics of Table 3 as READING_NOTES defines them, and the distances they use."""
from __future__ import annotations

import functools
from typing import Sequence

import numpy as np


def distance_matrix(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """Distances (k, m) between the (k, 2) points ``a`` and the (m, 2) points ``b``
    (``b = a`` when omitted: the symmetric pair matrix with a zero diagonal)."""
    a = np.asarray(a, dtype=float)
    b = a if b is None else np.asarray(b, dtype=float)
    return np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])


def pair_distances(positions: np.ndarray) -> np.ndarray:
    """Distances of all pairs i < j of (k, 2) positions, flattened (k (k-1) / 2,)."""
    d = distance_matrix(positions)
    return d[_upper_pairs(d.shape[0])]


@functools.lru_cache(maxsize=256)
def _upper_pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    """np.triu_indices(k, 1), made once per fleet size: the simulator asks for them every tick
    (min_separation), and building them cost more than the distances themselves."""
    rows, cols = np.triu_indices(k, k=1)
    rows.setflags(write=False)
    cols.setflags(write=False)
    return rows, cols


def min_separation(positions: np.ndarray) -> float:
    """Smallest distance between two vehicles (inf with fewer than two)."""
    d = pair_distances(positions)
    return float(d.min()) if d.size else float("inf")


def exit_distances(positions: np.ndarray, exits: np.ndarray, exit_of: np.ndarray) -> np.ndarray:
    """d_exit of each vehicle: distance to its assigned exit (nan where none is assigned)."""
    pos = np.asarray(positions, dtype=float)
    out = np.full(pos.shape[0], np.nan)
    ok = np.asarray(exit_of) >= 0
    tgt = np.asarray(exits, dtype=float)[np.asarray(exit_of)[ok]]
    out[ok] = np.hypot(pos[ok, 0] - tgt[:, 0], pos[ok, 1] - tgt[:, 1])
    return out


def percentiles(values: Sequence[float]) -> dict[str, float | None]:
    """Median, p95, p99 and max of a list of times (None everywhere for an empty list)."""
    if len(values) == 0:
        return {"median": None, "p95": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}
