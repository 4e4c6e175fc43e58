"""Two-column point sets read from CSV for the 2D Kolmogorov-Smirnov test (``hrc-auv ks2d``): a header line
allowed, the columns split by a comma, semicolon, tab or spaces; ``PointsError`` names the file and line.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from tools.errors import InputError


class PointsError(InputError):
    """A points file that cannot be read: missing, unreadable, a line not two finite numbers, no data."""


# comma, semicolon, tab or runs of spaces between the two columns

_SPLIT = re.compile(r"\s*[,;\t]\s*|\s+")


def _number(field: str) -> float | None:
    try:
        return float(field)
    except ValueError:
        return None


def read_points_csv(path: str | Path) -> np.ndarray:
    """Read two numeric columns, one point a line. The first non-blank line may be a header; blank lines
    and lines starting with ``#`` are skipped. Anything else that is not two finite numbers is refused
    with the file and the line number."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PointsError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise PointsError(f"{p}: cannot read: {e}") from None
    rows: list[tuple[float, float]] = []
    seen_first = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f for f in _SPLIT.split(line) if f != ""]
        values = [_number(f) for f in fields]
        if not seen_first:
            seen_first = True
            if all(v is None for v in values):
                continue  # the header line: no field is a number
        nums = [v for v in values if v is not None]
        if len(nums) != len(values):
            raise PointsError(f"{p} line {lineno}: not numeric: {raw.strip()!r}")
        if len(nums) != 2:
            raise PointsError(f"{p} line {lineno}: expected 2 columns, got {len(nums)}: {raw.strip()!r}")
        if not all(math.isfinite(v) for v in nums):
            raise PointsError(f"{p} line {lineno}: value not finite: {raw.strip()!r}")
        rows.append((nums[0], nums[1]))
    if not rows:
        raise PointsError(f"{p}: no data lines (expected two numeric columns)")
    return np.asarray(rows, dtype=np.float64)
