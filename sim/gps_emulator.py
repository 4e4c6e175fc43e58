"""The simulated GPS receiver: NMEA GGA, RMC and VTG on a real pseudo-terminal, one burst per ``GpsFix``
handed to it, formatted byte for byte by ``drivers.nmea``'s encoders.

The caller decides the timing (1 Hz in real use; SITL hands over each fix ``sim/sensors.py`` produces,
accelerated or not), so the emulator holds no clock. Each epoch is written as one burst, GGA then RMC
then VTG, the order NMEA 0183 lists them. Field resolution, as a u-blox-class receiver sends it:
time 0.01 s, latitude/longitude 1e-5 minute (about 2 cm), altitude 0.01 m, speed 0.001 kn, course
0.01 deg. The fix carries no date; RMC needs one, so it carries ``day`` (default ``DEFAULT_DAY``), and
the day advances when the fix's UTC time of day wraps past midnight.

``close()`` / ``reopen()`` (alias ``unplug()`` / ``plug()``) unplug and re-plug the device at the same
path (``sim.pty_device``) so the driver's reconnect can be exercised.

Run standalone (``python -m sim.gps_emulator --link /tmp/gps``) it streams a synthetic straight run at
1.5 m/s from the configured mission origin, paced by the wall clock, for trying the driver or
``hrc-auv decode nmea`` from another process.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from datetime import date, timedelta
from pathlib import Path

import numpy as np

from app.config import load_config
from drivers.nmea import format_gga, format_rmc, format_vtg
from drivers.vocab.geo import Origin
from drivers.vocab.messages import GpsFix
from sim.faults import corrupt_bytes
from sim.pty_device import PtyDevice

DEFAULT_DAY = date(2024, 1, 1)


class GpsEmulator:
    """A GPS receiver on a pty at ``path``. ``send(fix)`` writes that fix's epoch."""

    def __init__(self, path: str | os.PathLike[str], *, talker: str = "GP", day: date = DEFAULT_DAY,
                 time_decimals: int = 2, minute_decimals: int = 5, alt_decimals: int = 2,
                 speed_decimals: int = 3, course_decimals: int = 2) -> None:
        if len(talker) != 2 or not talker.isalpha() or not talker.isupper():
            raise ValueError(f"talker {talker!r}: two upper-case letters expected, e.g. GP or GN")
        self.device = PtyDevice(path)
        self.talker = talker
        self.day = day
        self.time_decimals = time_decimals
        self.minute_decimals = minute_decimals
        self.alt_decimals = alt_decimals
        self.speed_decimals = speed_decimals
        self.course_decimals = course_decimals
        self.epochs_sent = 0
        self._last_utc_s = math.nan
        # faults injected (sim/faults.py): an antenna lost (nothing sent) and line noise
        self.silent = False
        self.corrupt_rate = 0.0
        self.epochs_silenced = 0
        # a logger on the line (the SITL's --capture): given the bytes of each epoch the pty took
        self.tee: Callable[[bytes], None] | None = None
        self.corrupted_epochs = 0
        self.corrupted_bytes = 0
        self._rng = np.random.default_rng(0x6B5)

    @property
    def path(self) -> str:
        return str(self.device.path)

    def open(self) -> None:
        self.device.open()

    def close(self) -> None:
        self.device.close()

    def reopen(self) -> None:
        self.device.reopen()

    # the MTi emulator's names for the same acts (sim/mti_emulator.py), so SITL drives both alike
    plug = open
    unplug = close

    def encode(self, fix: GpsFix) -> bytes:
        """The bytes of one epoch (GGA, RMC, VTG), without sending them."""
        utc = fix.utc_time_s
        if math.isfinite(utc) and math.isfinite(self._last_utc_s) and utc < self._last_utc_s - 43200.0:
            self.day += timedelta(days=1)  # UTC time of day wrapped: a new day
        if math.isfinite(utc):
            self._last_utc_s = utc
        return (
            format_gga(fix, talker=self.talker, time_decimals=self.time_decimals,
                       minute_decimals=self.minute_decimals, alt_decimals=self.alt_decimals)
            + format_rmc(fix, self.day, talker=self.talker, time_decimals=self.time_decimals,
                         minute_decimals=self.minute_decimals, speed_decimals=self.speed_decimals,
                         course_decimals=self.course_decimals)
            + format_vtg(fix, talker=self.talker, speed_decimals=self.speed_decimals,
                         course_decimals=self.course_decimals)
        )

    def send(self, fix: GpsFix) -> bytes:
        """Write one epoch to the pty (dropped and counted if the pty is closed or full); returns it."""
        data = self.encode(fix)
        if self.silent:
            self.epochs_silenced += 1
            return data
        if self.corrupt_rate > 0.0:
            data, n = corrupt_bytes(data, self.corrupt_rate, self._rng)
            if n:
                self.corrupted_epochs += 1
                self.corrupted_bytes += n
        n = self.device.write(data)
        if self.tee is not None and n:
            self.tee(data[:n])
        self.epochs_sent += 1
        return data

    def __enter__(self) -> GpsEmulator:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def synthetic_fixes(origin: Origin, rate_hz: float, utc_start_s: float, *, speed_mps: float = 1.5,
                    course_deg: float = 30.0, num_sats: int = 8, hdop: float = 1.2) -> Iterator[GpsFix]:
    """A straight run from the origin at constant speed and course, one fix per epoch."""
    k = 0
    c = math.radians(course_deg)
    while True:
        t = k / rate_hz
        lat, lon = origin.to_geodetic(speed_mps * t * math.cos(c), speed_mps * t * math.sin(c))
        yield GpsFix(t_s=t, lat_deg=lat, lon_deg=lon, alt_m=origin.alt_m, fix_quality=1, num_sats=num_sats,
                     hdop=hdop, speed_mps=speed_mps, course_deg=course_deg, utc_time_s=(utc_start_s + t) % 86400.0)
        k += 1


async def _serve(link: Path, rate_hz: float, duration_s: float) -> GpsEmulator:
    cfg = load_config().sensors.gps
    emu = GpsEmulator(link)
    emu.open()
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    try:
        fixes = synthetic_fixes(Origin(cfg.origin_lat_deg, cfg.origin_lon_deg), rate_hz, cfg.utc_start_s,
                                num_sats=cfg.num_sats, hdop=cfg.hdop)
        for k, fix in enumerate(fixes):
            if duration_s > 0 and loop.time() - t0 >= duration_s:
                break
            emu.send(fix)
            # pace on the schedule, not on the previous sleep, so the rate does not drift
            await asyncio.sleep(max(0.0, (k + 1) / rate_hz - (loop.time() - t0)))
    finally:
        emu.close()
    return emu


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.gps_emulator", description=__doc__.splitlines()[0])
    p.add_argument("--link", type=Path, default=Path(tempfile.gettempdir()) / "hrc-auv-gps",
                   help="symlink the app opens (default: %(default)s)")
    p.add_argument("--rate-hz", type=float, default=1.0, help="fix rate (default: %(default)s)")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long; 0: run until killed")
    args = p.parse_args(argv)
    if not 0.0 < args.rate_hz <= 50.0:
        p.error(f"--rate-hz {args.rate_hz}: allowed (0, 50]")
    print(f"GPS emulator on {args.link} ({args.rate_hz:g} Hz)", flush=True)
    try:
        emu = asyncio.run(_serve(args.link, args.rate_hz, args.duration_s))
    except KeyboardInterrupt:
        return 130
    print(f"epochs_sent={emu.epochs_sent} dropped_bytes={emu.device.dropped_bytes}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
