"""``hrc-auv report RUN_DIR|LOG.tlog``: one run judged on one page, as HTML (self-contained: the plots are
embedded, it opens offline) and the same as Markdown (report.md beside its PNGs).

What it reads: the run's tlog (``hrc-auv run``'s, the app's log of a ``hrc-auv sitl`` run, or ``hrc-auv
simulate``'s), the truth when the log holds SIM_STATE or sits in a SITL or simulate folder (truth.csv), the
run's config.json and summary.json when they sit beside it. What it says:

- the run: the log, the config's hash, scenario and seed when simulated, duration, distance, mission items;
- the paper's Table 6 analogue: each strategy's estimate (of the sample before each fix) against the GPS fixes
  at the surface by the 2D KS test: D, the Fasano-Franceschini and the MATLAB code's p-values, on all the
  fixes and thinned to one per decorrelation time of the GPS error (the raw test rejects even the truth: the
  fixes' errors are correlated for about a minute, so thousands of fixes are far fewer independent ones);
- errors against the truth where known (final, % of distance, RMS, CEP50/95, max) or against the fixes, the
  current (estimate against truth, time to converge, the identification onboard), the mission (items,
  closest approach, transitions with reasons), the failsafes and link events;
- figures like the paper's Figs 12-21: paths, position error, heading and rudder, depth and stern plane, the
  current speed estimate, and the VDNM open loop against the NLDM (the log replayed with the open-loop VDNM
  when the run did not fly it; ``--no-replay`` leaves that figure out), each with a caption.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tools.analysis.page import write_page
from tools.analysis.report import build, locate, sections_of, table_rows
from tools.analysis.tables import text_table
from tools.runs.jsonable import jsonable


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="one run on one page: HTML and Markdown, Table 6, errors, figures",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="a run folder (hrc-auv sitl / simulate / run) or its tlog")
    p.add_argument("--out", default=None, help="output folder (default: report/ in the run folder)")
    p.add_argument("--no-replay", action="store_true",
                   help="no open-loop VDNM replay for the VDNM-against-NLDM figure when the run did not fly it")
    p.add_argument("--json", action="store_true", help="print the report's figures as one JSON line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    files = locate(Path(args.run))
    rep = build(files, do_replay=not args.no_replay)
    out = Path(args.out) if args.out else files.folder / "report"
    write_page(out, f"Run report: {rep.info['log']}", sections_of(rep), rep.figures)
    summary = {"out": str(out), "info": rep.info, "table6": rep.ks, "thinned_every_s": rep.thin_s,
               "thinned_from": rep.thin_source, "against": rep.against,
               "metrics": {k: v.to_dict() for k, v in rep.metrics.items()}, "mission": rep.mission.to_dict(),
               "figures": [n for n, _, _ in rep.figures]}
    (out / "report.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    if args.json:
        print(json.dumps(jsonable(summary)))
    else:
        rows = table_rows(rep)
        print(f"report of {files.log}")
        print("\nTable 6 analogue (2D KS against the GPS fixes; thinned to one fix per "
              f"{rep.thin_s:.0f} s):")
        print(text_table(rows["table6"]))
        print(f"\nagainst {rep.against}:")
        print(text_table(rows["metrics"]))
        print(f"\n{out}/report.html (self-contained), report.md and its {len(rep.figures)} figures")
    return 0
