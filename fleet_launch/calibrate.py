"""How fast this machine is, measured beside every benchmark's timings (machines differ by 3x).

``python_loop_ms``: a fixed pure-Python loop (``sum(range(10**6))``), what the nodes' Python
overhead scales with; ``numpy_ms``: a fixed numpy workload (a 256 x 256 matrix product and a
hypot over 10^6 elements), what the cores' vector code scales with.  Medians of a few runs.
"""
from __future__ import annotations

import os
import statistics
import time


def _median_ms(fn, runs: int) -> float:
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        out.append(1000.0 * (time.perf_counter() - t0))
    return statistics.median(out)


def python_loop_ms(runs: int = 5) -> float:
    return _median_ms(lambda: sum(range(10 ** 6)), runs)


def numpy_ms(runs: int = 5) -> float:
    import numpy as np
    rng = np.random.default_rng(0)
    a, b = rng.random((256, 256)), rng.random((256, 256))
    x, y = rng.random(10 ** 6), rng.random(10 ** 6)
    return _median_ms(lambda: (a @ b, np.hypot(x, y)), runs)


def python_loop_ms_per_cpu(runs: int = 3) -> dict[int, float]:
    """:func:`python_loop_ms` on each CPU this process may use, pinned there in turn (the
    affinity is restored after).  A VM's vCPUs can differ by 2x within the same minute (seen:
    30-33 ms on CPU 0 beside 16 ms on CPU 1), and one figure for the machine hides that."""
    cpus = sorted(os.sched_getaffinity(0))
    out = {}
    try:
        for cpu in cpus:
            os.sched_setaffinity(0, {cpu})
            out[cpu] = round(python_loop_ms(runs), 2)
    finally:
        os.sched_setaffinity(0, cpus)
    return out


def calibration() -> dict:
    return {"python_loop_ms": round(python_loop_ms(), 2), "numpy_ms": round(numpy_ms(), 2)}


def calibration_line(c: dict) -> str:
    return (f"calibration: sum(range(10**6)) {c['python_loop_ms']:.1f} ms, numpy workload {c['numpy_ms']:.1f} ms "
            f"(medians of 5, this run)")
