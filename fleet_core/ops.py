"""Elementwise math behind a tiny interface, so each formula is written once.

The agent evaluates its costs on numpy arrays (the candidate search) and on CasADi
symbols (the local solve); formulas take an ``ops`` argument and use only what is here.
"""
from __future__ import annotations

import numpy as np


class NumpyOps:
    tanh = staticmethod(np.tanh)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    sqrt = staticmethod(np.sqrt)
    fmax = staticmethod(np.maximum)
    fmin = staticmethod(np.minimum)
    where = staticmethod(np.where)


NUMPY = NumpyOps()
