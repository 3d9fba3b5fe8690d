"""Values made ready for strict JSON: numpy scalars and arrays as Python numbers and lists,
non-finite floats (NaN, +-inf: a share of no frames, a missing fit) as ``null``, so that every
JSON file sonarkit writes parses with any reader (``json.dumps(..., allow_nan=False)`` holds)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["jsonable"]


def jsonable(o):
    """``o`` with dict keys as strings, tuples as lists, numpy values as Python ones and every
    non-finite float as None."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (float, np.floating)):
        x = float(o)
        return x if math.isfinite(x) else None
    return o
