"""The autopilot emulator's external-navigation input (docs/vehicle.md): what an ArduPilot EKF3 set up for a
companion's navigation does with SET_GPS_GLOBAL_ORIGIN, ODOMETRY, VISION_POSITION_ESTIMATE and GPS_INPUT, as far
as the app can see it, and a record of all of it for the tests (``app/services/nav_feed.py`` is the sender).

* SET_GPS_GLOBAL_ORIGIN addressed to this system (or 0) with a valid latitude and longitude sets the EKF origin
  once per boot, as ``GCS_MAVLINK::set_ekf_origin``: a later one is refused (counted) while an origin is set.
  An accepted one is answered with GPS_GLOBAL_ORIGIN. ``reboot()`` forgets it (a power cycle).
* ODOMETRY counts as used only with frame_id MAV_FRAME_LOCAL_FRD and child_frame_id MAV_FRAME_BODY_FRD (others
  are dropped, as ``GCS_MAVLINK::handle_odometry`` does, and counted); any feed message before an origin is
  counted ``before_origin`` (the EKF cannot place it).
* Each message's arrival is stamped with the emulator's clock (the SITL's simulated clock), so the rate is
  measured in simulated seconds; the last ``KEPT`` arrivals and samples (time, time_usec, position) are kept
  for the summary.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import drivers  # noqa: F401  (MAVLINK20 before pymavlink)

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mav2

NAV_FEED_TYPES = ("SET_GPS_GLOBAL_ORIGIN", "ODOMETRY", "VISION_POSITION_ESTIMATE", "GPS_INPUT")
KEPT = 3600  # an hour at 1 Hz, 12 minutes at 5 Hz: enough for any test, bounded for a soak


class NavFeedSink:
    """Records and answers the feed (module docstring). ``send`` puts a message on the emulator's link."""

    def __init__(self, sysid: int, clock: Callable[[], float], send: Callable[[Any], bool]) -> None:
        self.sysid = sysid
        self.clock = clock
        self.send = send
        self.origin: tuple[int, int, int] | None = None  # latitude, longitude (degE7), altitude (mm)
        self.origin_set_at_s = math.nan
        self.origin_messages = 0
        self.origin_refused = 0  # an origin already set (one per boot), a bad position, another target
        self.counts: dict[str, int] = {t: 0 for t in NAV_FEED_TYPES[1:]}
        self.wrong_frame = 0
        self.before_origin = 0
        self.last: dict[str, dict[str, Any]] = {}
        self.arrivals_s: deque[float] = deque(maxlen=KEPT)
        self.samples: deque[tuple[float, int, float, float, float]] = deque(maxlen=KEPT)
        self._first_s = math.nan
        self._last_s = math.nan
        self._n = 0

    def reboot(self) -> None:
        self.origin = None
        self.origin_set_at_s = math.nan

    async def run(self, rx: Any, link_down: Callable[[], bool]) -> None:
        with rx:
            async for msg in rx:
                if not link_down():
                    self.on_message(msg)

    def on_message(self, msg: Any) -> None:
        now = self.clock()
        mtype = msg.get_type()
        if mtype == "SET_GPS_GLOBAL_ORIGIN":
            self._on_origin(msg, now)
            return
        self.counts[mtype] += 1
        self.last[mtype] = {k: v for k, v in msg.to_dict().items() if k != "mavpackettype"}
        if mtype == "ODOMETRY" and (msg.frame_id != mav2.MAV_FRAME_LOCAL_FRD
                                    or msg.child_frame_id != mav2.MAV_FRAME_BODY_FRD):
            self.wrong_frame += 1
            return
        if self.origin is None and mtype != "GPS_INPUT":  # a GPS sets the origin itself
            self.before_origin += 1
            return
        self._n += 1
        if math.isnan(self._first_s):
            self._first_s = now
        self._last_s = now
        self.arrivals_s.append(now)
        if mtype == "GPS_INPUT":
            self.samples.append((now, int(msg.time_usec), msg.lat * 1e-7, msg.lon * 1e-7, -float(msg.alt)))
        else:
            t_us = int(msg.time_usec if mtype == "ODOMETRY" else msg.usec)
            self.samples.append((now, t_us, float(msg.x), float(msg.y), float(msg.z)))

    def _on_origin(self, msg: Any, now: float) -> None:
        self.origin_messages += 1
        ok = (msg.target_system in (0, self.sysid) and abs(msg.latitude) <= 900_000_000
              and abs(msg.longitude) <= 1_800_000_000 and (msg.latitude, msg.longitude) != (0, 0))
        if not ok or self.origin is not None:
            self.origin_refused += 1
            return
        self.origin = (int(msg.latitude), int(msg.longitude), int(msg.altitude))
        self.origin_set_at_s = now
        self.send(mav2.MAVLink_gps_global_origin_message(*self.origin, int(msg.time_usec)))

    def summary(self) -> dict[str, Any]:
        """Counts, the origin, the last message of each kind, the arrivals (simulated s) and the samples."""
        span = self._last_s - self._first_s
        return {
            "origin": None if self.origin is None else {"lat_deg": self.origin[0] * 1e-7,
                                                        "lon_deg": self.origin[1] * 1e-7,
                                                        "alt_m": self.origin[2] * 1e-3,
                                                        "set_at_s": self.origin_set_at_s},
            "origin_messages": self.origin_messages, "origin_refused": self.origin_refused,
            "counts": dict(self.counts), "used": self._n, "wrong_frame": self.wrong_frame,
            "before_origin": self.before_origin,
            "rate_hz": (self._n - 1) / span if self._n > 1 and span > 0 else None,
            "first_s": None if math.isnan(self._first_s) else self._first_s,
            "last_s": None if math.isnan(self._last_s) else self._last_s,
            "last": self.last, "arrivals_s": list(self.arrivals_s),
            # (arrival s, time_usec, x north or lat, y east or lon, z down m)
            "samples": [list(s) for s in self.samples],
        }
