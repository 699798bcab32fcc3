"""How fast this machine is, measured beside every benchmark's timings (machines differ by 3x).

``python_loop_ms``: a fixed pure-Python loop (``sum(range(10**6))``), what the nodes' Python
overhead scales with; ``numpy_ms``: a fixed numpy workload (a 256 x 256 matrix product and a
hypot over 10^6 elements), what the cores' vector code scales with.  Medians of a few runs.
"""
from __future__ import annotations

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


def calibration() -> dict:
    return {"python_loop_ms": round(python_loop_ms(), 2), "numpy_ms": round(numpy_ms(), 2)}


def calibration_line(c: dict) -> str:
    return (f"calibration: sum(range(10**6)) {c['python_loop_ms']:.1f} ms, numpy workload {c['numpy_ms']:.1f} ms "
            f"(medians of 5, this run)")
