"""``hrc-auv demo``: a first look at the whole stack: a short surface mission flown by the app against the SITL
in lockstep, with ``hrc-auv gcs fly`` as the ground station, each its own process.

The SITL waits disarmed at the surface (``hrc-auv sitl --no-mission``); the ground station uploads
``config/missions/demo.plan`` (two legs, 750 m), sets the circle manoeuvre to ``CID_DURATION_S`` (shortened
from the 30 minutes the 2 deg figure needs), arms and starts; the vehicle circles, identifies the current
onboard, flies the legs and surfaces; ``hrc-auv sitl`` then prints the mission's outcome and the navigation
against the truth. The in-process demo of the paper's S1 stays as ``hrc-auv simulate S1``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from app.config import CONFIG_DIR
from tools.cli import ToolError
from tools.harness import free_udp_port

PLAN = CONFIG_DIR / "missions" / "demo.plan"
CIRCLE_S = 240.0  # long enough for about two turns of the circle manoeuvre at 0.45 rad


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="a first look: a short mission flown through the whole stack",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="out/demo", help="output folder (default %(default)s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--circle-s", type=float, default=CIRCLE_S, help="CID_DURATION_S (default %(default)s s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    print(f"HRC-AUV demo: the app flies {PLAN.name} against the SITL in lockstep, hrc-auv gcs fly is the ground "
          f"station (circle manoeuvre {args.circle_s:g} s, then the legs)\n", flush=True)
    t0 = time.monotonic()
    sitl = subprocess.Popen([sys.executable, "-m", "tools.cli", "sitl", "--no-mission", "--speed", "max",
                             "--seed", str(args.seed), "--gcs", f"udpout:127.0.0.1:{port}", "--out", str(out / "sitl"),
                             "--after-complete-s", "20", "--strategies", "mains,baseline"])
    try:
        fly = subprocess.run([sys.executable, "-m", "tools.cli", "gcs", "fly", str(PLAN),
                              "--link", f"udpin:127.0.0.1:{port}", "--param", f"CID_DURATION_S={args.circle_s:g}",
                              "--param", "CID_ENABLE=1", "--timeout-s", "600", "--connect-timeout-s", "120"],
                             check=False)
        rc_sitl = sitl.wait(timeout=120)
    except (KeyboardInterrupt, subprocess.TimeoutExpired):
        sitl.send_signal(2)
        sitl.wait(timeout=30)
        raise ToolError("demo interrupted") from None
    finally:
        if sitl.poll() is None:
            sitl.kill()
            sitl.wait()
    wall = time.monotonic() - t0
    print(f"\ndemo done in {wall:.0f} s wall: ground station exit {fly.returncode}, sitl exit {rc_sitl}")
    print(f"Look at {out}/sitl/track.png (the truth) and {out}/sitl/nav.png (the app's estimates against it); "
          f"{out}/sitl/app/run.tlog opens in MAVExplorer; point QGroundControl at udp 14550 while "
          "`hrc-auv sitl --no-mission` runs to fly it yourself.")
    return 0 if fly.returncode == 0 and rc_sitl == 0 else 1
