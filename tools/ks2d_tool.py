"""``hrc-auv ks2d A.csv B.csv``: the two-sample 2D Kolmogorov-Smirnov test of two point sets (the paper's test)."""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

import numpy as np

from app.nav.ks2d import DEFAULT_ALPHA, Ks2dResult, ks2d_test
from tools.cli import ToolError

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
        raise ToolError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ToolError(f"{p}: cannot read: {e}") from None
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
            raise ToolError(f"{p} line {lineno}: not numeric: {raw.strip()!r}")
        if len(nums) != 2:
            raise ToolError(f"{p} line {lineno}: expected 2 columns, got {len(nums)}: {raw.strip()!r}")
        if not all(math.isfinite(v) for v in nums):
            raise ToolError(f"{p} line {lineno}: value not finite: {raw.strip()!r}")
        rows.append((nums[0], nums[1]))
    if not rows:
        raise ToolError(f"{p}: no data lines (expected two numeric columns)")
    return np.asarray(rows, dtype=np.float64)


def format_result(r: Ks2dResult) -> str:
    verdict = "REJECTED: the samples differ" if r.reject else "not rejected"
    return "\n".join([
        f"D         {r.D:.6f}",
        f"p_ff      {r.p_ff:.6g}    (Fasano-Franceschini, Numerical Recipes)",
        f"p_matlab  {r.p_matlab:.6g}    (kstest_2s_2d, clipped to 0.2)",
        f"n1        {r.n1}",
        f"n2        {r.n2}",
        f"alpha {r.alpha:g}: null hypothesis {verdict} (p_matlab {'<=' if r.reject else '>'} alpha; "
        f"by p_ff: {'rejected' if r.reject_ff else 'not rejected'})",
    ])


def run(args: argparse.Namespace) -> int:
    if not 0.0 < args.alpha < 1.0:
        raise ToolError(f"--alpha {args.alpha}: must be in (0, 1)")
    a = read_points_csv(args.a)
    b = read_points_csv(args.b)
    r = ks2d_test(a, b, alpha=args.alpha)
    if args.json:
        print(json.dumps({"a": str(args.a), "b": str(args.b), **r.to_dict()}))
    else:
        print(format_result(r))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ks2d", help="two-sample 2D Kolmogorov-Smirnov test of two CSV point sets",
                       description=__doc__)
    p.add_argument("a", metavar="A.csv", help="first sample: two numeric columns (header line allowed)")
    p.add_argument("b", metavar="B.csv", help="second sample: two numeric columns (header line allowed)")
    p.add_argument("--alpha", type=float, default=DEFAULT_ALPHA, help="significance level (default 0.05)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=run)
