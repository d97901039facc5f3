"""The one rule for turning numbers into JSON: builtins only, non-finite floats become ``null``.

JSON has no infinities or NaN.  Every JSON corral writes (``summary.json``, the
world's report body, ``corral design --json``, the MCAP frames' JSON schemas) goes
through :func:`json_safe`, so a reader meets one rule everywhere: a missing or
non-finite number is ``null``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["json_safe"]


def json_safe(x: Any) -> Any:
    """A copy of ``x`` with dict keys as str, tuples/arrays as lists, numpy scalars as builtins,
    and NaN/inf as None; strings, bools, ints and None unchanged; anything else by ``str``."""
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        return json_safe(x.item())
    if isinstance(x, int):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    try:
        f = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f if math.isfinite(f) else None
