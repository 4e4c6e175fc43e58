"""A stand-in for the companion app in the SITL's system tests, built on the real drivers.

``python tests/system/sitl_fake_app.py --mti LINK --gps LINK --autopilot udpout:127.0.0.1:PORT --out FILE``
opens the GPS (``drivers.gps.GpsDevice``) and the autopilot link (``drivers.autopilot.Autopilot``, which
heartbeats as the GCS), arms the emulated autopilot, then configures the MTi (``drivers.mti.MtiDevice``;
the SITL's clock starts on it) and answers the first AHRS sample of each command period with one
``send_command``, as the lockstep contract asks. Its command depends only on the samples: a heading hold
towards ``--heading-deg`` (rudder from the AHRS heading and yaw rate) with the thruster at ``--rpm`` and the
stern plane holding the pitch, so two runs with one seed fly the same track. On SIGTERM or SIGINT it writes
what it received (``--out``, JSON) and exits 0.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

from app.config import load_config
from drivers.autopilot import Autopilot, command_period_index
from drivers.gps import GpsDevice
from drivers.mti import MtiDevice
from drivers.vocab.messages import ActuatorCommand, ImuSample, ssa

PITCH_TRIM_RAD = 0.01  # a little nose-up keeps the hull at the surface, where the GPS antenna is dry


def command(s: ImuSample, heading_ref_rad: float, rpm: float) -> ActuatorCommand:
    rudder = max(-0.35, min(0.35, 0.8 * ssa(heading_ref_rad - s.heading_rad) - 0.5 * s.gyro_frd_radps[2]))
    stern = max(-0.5, min(0.5, 2.0 * (s.pitch_rad - PITCH_TRIM_RAD) + 3.0 * s.gyro_frd_radps[1]))
    return ActuatorCommand(t_s=s.t_s, thruster_rpm=rpm, rudder_rad=rudder, stern_plane_rad=stern,
                           thruster_on=rpm > 0.0)


async def run(args: argparse.Namespace) -> dict[str, Any]:
    cfg = load_config(profiles=args.profile)
    rate_hz = cfg.links.autopilot.command_rate_hz
    heading_ref = math.radians(args.heading_deg)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    got: dict[str, Any] = {"samples": 0, "answers": 0, "fixes": 0, "depths": 0, "t_first_s": None,
                           "t_last_s": None, "min_gap_s": math.inf, "max_gap_s": 0.0, "fix_t_s": [], "armed": False}
    last_t = [0.0]

    def nav_clock() -> float:
        return last_t[0]

    ap = Autopilot.from_config(cfg.links.autopilot, uri=args.autopilot, nav_clock=nav_clock)
    gps = GpsDevice(f"serial:{args.gps}:4800", nav_clock, cfg.links.gps)
    mti = MtiDevice(f"serial:{args.mti}:115200", cfg.links.mti, output_rate_hz=cfg.sensors.ahrs.rate_hz)
    tasks: list[asyncio.Task[None]] = []

    async def read_gps() -> None:
        async for fix in gps.fixes():
            got["fixes"] += 1
            got["fix_t_s"].append(fix.t_s)

    async def read_depth() -> None:
        with ap.subscribe_depth(maxsize=100_000) as sub:
            async for _ in sub:
                got["depths"] += 1

    async def fly() -> None:
        prev_period: int | None = None
        prev_t: float | None = None
        async for s in mti:
            got["samples"] += 1
            last_t[0] = s.t_s
            if prev_t is None:
                got["t_first_s"] = s.t_s
            else:
                gap = s.t_s - prev_t
                got["min_gap_s"] = min(got["min_gap_s"], gap)
                got["max_gap_s"] = max(got["max_gap_s"], gap)
            prev_t = s.t_s
            got["t_last_s"] = s.t_s
            period = command_period_index(s.t_s, rate_hz)
            if period != prev_period:
                prev_period = period
                ap.send_command(command(s, heading_ref, args.rpm))
                got["answers"] += 1

    try:
        await ap.start()
        tasks.append(asyncio.create_task(read_depth()))
        tasks.append(asyncio.create_task(read_gps()))
        while not gps.connected and not stop.is_set():  # open the GPS before the clock can start
            await asyncio.sleep(0.01)
        if args.arm and not stop.is_set():
            await ap.arm()  # before the MTi is configured, so before the SITL's first step
            got["armed"] = True
        tasks.append(asyncio.create_task(fly()))
        await stop.wait()
    finally:
        mti.close()
        gps.close()
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        await ap.stop()
    got["mti_events"] = [e.kind for e in mti.events]
    got["bad_payloads"] = mti.stats.bad_payloads
    got["xbus_bad_checksum"] = mti.stats.xbus.bad_checksum
    got["nmea_bad_checksum"] = gps.stats.nmea.bad_checksum
    got["unplaced_fixes"] = gps.stats.unplaced_fixes
    got["cpu_s"] = time.process_time()
    if got["min_gap_s"] == math.inf:
        got["min_gap_s"] = None
    return got


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mti", type=Path, required=True)
    p.add_argument("--gps", type=Path, required=True)
    p.add_argument("--autopilot", required=True, help="udpout:127.0.0.1:PORT of the SITL's autopilot")
    p.add_argument("--out", type=Path, required=True, help="JSON of what was received, written at the end")
    p.add_argument("--heading-deg", type=float, default=90.0)
    p.add_argument("--rpm", type=float, default=500.0)
    p.add_argument("--no-arm", dest="arm", action="store_false")
    p.add_argument("--profile", action="append", default=[], help="config profile, as the SITL's")
    args = p.parse_args(argv)
    got = asyncio.run(run(args))
    args.out.write_text(json.dumps(got))
    return 0


if __name__ == "__main__":
    sys.exit(main())
