"""``--rerun serve`` after the fact, for the front-ends that record a run (simulate, replay): the server
lives as long as the process, so the command waits for Ctrl-C."""

from __future__ import annotations

import sys
import time
from typing import Any


def hold_if_serving(target: Any, logger: Any) -> None:
    """Wait for Ctrl-C while ``logger``'s recording is served (``target.mode == "serve"``); else return."""
    if target.mode != "serve":
        return
    url = getattr(logger.rec, "serve_url", "?")
    print(f"serving the recording at {url} (rerun --connect {url}); Ctrl-C to stop", file=sys.stderr)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
