"""JSON-ready copies of the tools' results: non-finite floats become null, numpy scalars plain numbers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def jsonable(x: Any, *, drop_private: bool = False) -> Any:
    """``x`` with NaN and infinities as None (JSON has neither), numpy scalars as Python numbers, tuples as
    lists; ``drop_private``: leave out the dict keys starting with ``_`` (a tool's working values)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v, drop_private=drop_private) for k, v in x.items()
                if not (drop_private and str(k).startswith("_"))}
    if isinstance(x, list | tuple):
        return [jsonable(v, drop_private=drop_private) for v in x]
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.floating | np.integer):
        return jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
