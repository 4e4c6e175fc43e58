"""Plain-text tables and their cells, shared by the evaluation, the campaign summary and the run report."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any


def fmt(v: Any, spec: str) -> str:
    """One cell: ``spec`` applied to a number, ``-`` for a missing or non-finite value, a string as is, and a
    band or range ``[a, b]`` with each end in ``spec``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, list | tuple):  # a band or a range: each end in the spec
        return "[" + ", ".join(fmt(x, spec) for x in v) + "]"
    return v if isinstance(v, str) else spec.format(v)


def text_table(rows: Sequence[Sequence[str]]) -> str:
    """Plain aligned text: the first column left-aligned, the others right-aligned."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths,
                                                                                                  strict=True)))
                     for r in rows)
