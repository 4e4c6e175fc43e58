"""``hrc-auv run``: the companion app alone, as on the vehicle (``app/main.py``; also ``python -m app``)."""

from __future__ import annotations

import argparse

from app.main import __doc__ as app_doc
from app.main import add_arguments, run_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="the companion app: MTi, GPS, autopilot, navigation, mission and ground stations",
                       description=(app_doc or "").split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run_from_args)
