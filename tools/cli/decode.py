"""``hrc-auv decode xbus|nmea FILE [--json]``: decode a raw capture from a misbehaving cable into samples
and say what was wrong with the rest (the decoder: ``tools.captures.decode``, which says which formats it
reads: binary, NMEA text, hex dumps).

Output with ``--json``: one JSON object per line, in stream order: the decoded samples (``fix`` for NMEA,
``frame`` for Xbus, with ``--ned`` also the ``ImuSample`` the driver would make), each rejected sentence or
frame (``reject``), and last ``counts``. Without ``--json``: the same as a table.

Exit status: 0 when at least one frame or sentence decoded; 1 when none did (the counts are still
written: the capture was read, and what it holds is the finding); 2 for a missing, unreadable or empty
file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from tools.captures.decode import decode_capture, header, json_line, no_frame_hint, text_line
from tools.cli import EXIT_FINDING, EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("decode", help="decode a raw Xbus or NMEA capture (binary, text or hex dump)",
                       description=__doc__.splitlines()[0])
    dsub = p.add_subparsers(dest="protocol", required=True, metavar="PROTOCOL")
    for proto, helptext in (("xbus", "Xsens MTi Xbus frames"), ("nmea", "NMEA 0183 GPS sentences")):
        dp = dsub.add_parser(proto, help=helptext)
        dp.add_argument("file", type=Path, help="capture: binary, text, or a hex dump with one frame per line")
        dp.add_argument("--json", action="store_true", help="JSON lines instead of a table")
        if proto == "xbus":
            dp.add_argument("--ned", action="store_true",
                            help="also give each MTData2 as the NED/FRD ImuSample the driver makes")
        else:
            dp.add_argument("--sentences", action="store_true", help="also list every decoded sentence")
        dp.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = sys.stdout
    started: list[bool] = []

    def emit(record: dict[str, Any]) -> None:
        if args.json:
            out.write(json_line(record) + "\n")
            return
        if not started:  # the table's header before its first line (the counts' at the latest)
            started.append(True)
            out.write(header(args.protocol) + "\n")
        out.write(text_line(args.protocol, record) + "\n")

    summary = decode_capture(args.file, args.protocol, emit, sentences=getattr(args, "sentences", False),
                             ned=getattr(args, "ned", False))
    emit(summary)
    if summary["good"] == 0:
        print(f"hrc-auv decode: no valid {args.protocol} frame in {args.file}{no_frame_hint(args.file, args.protocol)}",
              file=sys.stderr)
        return EXIT_FINDING
    return EXIT_OK
