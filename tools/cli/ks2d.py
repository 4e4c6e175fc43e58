"""``hrc-auv ks2d A.csv B.csv``: the two-sample 2D Kolmogorov-Smirnov test of two point sets (the paper's test)."""

from __future__ import annotations

import argparse
import json

from app.nav.offline.ks2d import DEFAULT_ALPHA, Ks2dResult, ks2d_test

# comma, semicolon, tab or runs of spaces between the two columns
from tools.analysis.points import read_points_csv
from tools.cli import ToolError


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
