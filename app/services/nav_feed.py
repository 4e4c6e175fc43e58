"""The autopilot's EKF fed from the MA-INS (``links.autopilot.nav_feed``, off by default).

An underwater autopilot (ArduSub) has no horizontal position without a DVL or an acoustic fix. With this
option the app sends the steering strategy's ``NavEstimate`` (position, velocity, heading, covariance) to the
autopilot at ``rate_hz`` of navigation time, after SET_GPS_GLOBAL_ORIGIN, so that the autopilot's own
position modes and the ground station's map (which reads the autopilot as well as this app) agree with the
MA-INS.

Why ODOMETRY (the default ``message``), from what ArduPilot itself says and does:

- ArduPilot's developer page "Non-GPS Position Estimation" (ardupilot.org/dev/docs/mavlink-nongps-position-
  estimation.html) lists the messages EKF3 takes from a companion: "ODOMETRY (the preferred method)",
  VISION_POSITION_ESTIMATE (+ VISION_SPEED_ESTIMATE), GLOBAL_VISION_POSITION_ESTIMATE "(not recommended)",
  GPS_INPUT "(not recommended)", "at 4hz or higher", with VISO_TYPE = 3 and EK3_SRC1_POSXY = 6 (ExternalNav);
  and "If no GPS is attached to the autopilot then the EKF origin must be set before the EKF can start
  estimating its position": hence SET_GPS_GLOBAL_ORIGIN first.
- ``GCS_MAVLINK::handle_odometry`` (libraries/GCS_MAVLink/GCS_Common.cpp, ArduPilot master) drops any
  ODOMETRY whose ``frame_id`` is not MAV_FRAME_LOCAL_FRD or whose ``child_frame_id`` is not MAV_FRAME_BODY_FRD;
  takes posErr = sqrt(c[0] + c[6] + c[11]) and angErr = sqrt(c[15] + c[18] + c[20]) from ``pose_covariance``
  (when c[0] is not NaN), the time through ``correct_offboard_timestamp_usec_to_ms`` (any monotonic clock
  will do: the offset and jitter are estimated), ``quality`` into AP_VisualOdom (VISO_QUAL_MIN rejects lower
  ones), and rotates the body-frame velocity to NED with ``q``. So one message carries position, velocity and
  attitude with their uncertainty, and the EKF uses each: the most of the estimate that reaches the EKF.
  (AP_VisualOdom_IntelT265.cpp, the VOXL backend, clamps posErr to [VISO_POS_M_NSE, 100] m and angErr to
  [VISO_YAW_M_NSE, 1.5] rad, and does not drop data after a reset_counter change.)
- VISION_POSITION_ESTIMATE goes through the same handler without velocity and with quality 0.
- GPS_INPUT (``AP_GPS_MAV::handle_msg``, libraries/AP_GPS/AP_GPS_MAV.cpp; GPS_TYPE = 14) turns the estimate
  into a GPS: its ignore_flags, fix_type, hdop and horiz_accuracy feed the EKF's GPS checks and noise, and the
  EKF sets its origin from it. It needs no origin and no VISO setup, but an MA-INS position whose accuracy
  grows while submerged then trips the GPS quality checks, and the ground station shows a "GPS" that is none.
- Origin: ``GCS_MAVLINK::set_ekf_origin`` accepts SET_GPS_GLOBAL_ORIGIN only while the EKF has no origin (one
  per boot) and then answers GPS_GLOBAL_ORIGIN. So the origin goes out whenever the autopilot link comes up
  (a first heartbeat, or heartbeats back after a loss: a rebooted autopilot has lost it), again each
  ``ORIGIN_RETRY_S`` until a GPS_GLOBAL_ORIGIN with our latitude and longitude comes back (at most
  ``ORIGIN_TRIES``); the feed pauses from a link loss until the origin has gone out again.

Frames and units. The estimate is NED on the mission origin's tangent plane (``drivers.vocab.geo.Origin``): ODOMETRY's
pose frame says LOCAL_FRD because ArduPilot takes no other, and an FRD world frame whose forward is north is
exactly NED; the EKF aligns its yaw to it (VISO_TYPE 3) or takes it as truth (EK3_SRC1_YAW = 6). x north, y
east, z the depth in use (m, positive down); q = (w, x, y, z) body FRD -> NED from the AHRS roll and pitch and
the estimate's heading; the velocity over the ground (the water-relative (u, v) rotated by the heading plus
the estimated current, as GLOBAL_POSITION_INT: ``app.services.gcs_telemetry.ground_velocity_ne``) rotated into
the body; time_usec the estimate's ``t_s`` on the navigation timeline, us. Pose covariance: north, east and
their cross terms with the heading from the strategy's own covariance (``COVARIANCE_INDEX``), depth and
roll/pitch from ``depth_std_m`` and ``attitude_std_rad``. Quality: 100 (1 - sigma_h / max_std_m), at least 1;
an estimate with sigma_h above ``max_std_m``, a non-finite value or an AHRS lost (NavHealth.NO_IMU) is not
sent and counted ``skipped_unhealthy``. ``reset_counter`` counts the estimate's covariance resets.

Pacing: one message per period of navigation time (``FeedPacer``, the same rule as the actuator commands'
``command_period_index``), never the wall clock: the rate is exact in the SITL at any speed. Each period with
nothing to send is counted by why (``NavFeedStats``); the counters go in the app's summary.json.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink is imported: ODOMETRY is a MAVLink 2 message)
from app.config import NavFeedConfig
from app.nav.baseline import E
from app.services.bus import Topic
from app.services.gcs_telemetry import ground_velocity_ne
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NavEstimate, NavHealth, NavState

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

ORIGIN_RETRY_S = 1.0  # wall clock (a timer facing a link): resend until the autopilot echoes the origin
ORIGIN_TRIES = 5  # then stop: an autopilot that keeps an older origin never echoes ours (one per boot)
# GPS_INPUT only: what the EKF's GPS checks want to see (EK3_GPS_CHECK: at least 6 satellites); synthetic
GPS_INPUT_SATELLITES = 10
GPS_INPUT_IGNORE = (mavlink.GPS_INPUT_IGNORE_FLAG_VDOP | mavlink.GPS_INPUT_IGNORE_FLAG_VEL_VERT
                    | mavlink.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY)
ESTIMATOR_TYPE = mavlink.MAV_ESTIMATOR_TYPE_GPS_INS  # the MA-INS: an INS aided by GPS and the vehicle model
N_POSE_COV = 21  # the upper triangle of a 6x6 (x, y, z, roll, pitch, yaw), row-major

# where north, east and heading sit in each strategy's covariance (its own state layout)
COVARIANCE_INDEX: dict[str, tuple[int, int, int]] = {
    "mains": (NavState.X, NavState.Y, NavState.PSI),
    "baseline": (E.DN, E.DE, E.DPSI),
}


def cov_index(i: int, j: int) -> int:
    """Index of element (i, j), i <= j, of a 6x6 in MAVLink's 21-float row-major upper triangle."""
    if i > j:
        i, j = j, i
    return i * 6 - i * (i - 1) // 2 + (j - i)


@dataclass(frozen=True, slots=True)
class FeedInput:
    """One sample's worth of what the feed sends: the steering estimate and the AHRS attitude beside it."""

    est: NavEstimate
    roll_rad: float
    pitch_rad: float
    gyro_frd_radps: tuple[float, float, float]
    depth_m: float  # the depth reading in use (NaN: the estimate's down_m)


def depth_of(inp: FeedInput) -> float:
    return inp.depth_m if math.isfinite(inp.depth_m) else inp.est.down_m


def horizontal_std_m(est: NavEstimate) -> float:
    """sqrt(var_n + var_e): the horizontal position's 1-sigma radius (ArduPilot's posErr without depth)."""
    return math.sqrt(est.std_north_m ** 2 + est.std_east_m ** 2)


def pose_covariance(inp: FeedInput, cfg: NavFeedConfig) -> list[float]:
    """The 21 floats of ODOMETRY / VISION_POSITION_ESTIMATE's covariance (module docstring), NaN at [0] when
    the strategy keeps no covariance ArduPilot could use."""
    est = inp.est
    out = [0.0] * N_POSE_COV
    idx = COVARIANCE_INDEX.get(est.strategy)
    p = est.covariance
    if idx is None or p is None:
        out[0] = math.nan  # MAVLink: "If unknown, assign NaN value to first element"
        return out
    n, e, psi = idx
    for (a, b), (i, j) in (((n, n), (0, 0)), ((n, e), (0, 1)), ((e, e), (1, 1)), ((n, psi), (0, 5)),
                           ((e, psi), (1, 5)), ((psi, psi), (5, 5))):
        out[cov_index(i, j)] = float(p[a, b])
    out[cov_index(2, 2)] = cfg.depth_std_m ** 2
    out[cov_index(3, 3)] = out[cov_index(4, 4)] = cfg.attitude_std_rad ** 2
    return out


def unhealthy_reason(inp: FeedInput, cfg: NavFeedConfig) -> str:
    """Why this estimate must not go to the autopilot's EKF ("" when it may)."""
    est = inp.est
    if est.health & NavHealth.NO_IMU:
        return "no AHRS"
    vals = (est.north_m, est.east_m, est.heading_rad, est.u_mps, est.v_mps, inp.roll_rad, inp.pitch_rad)
    if not all(math.isfinite(v) for v in vals):
        return "not finite"
    cov = pose_covariance(inp, cfg)
    diag = [cov[cov_index(k, k)] for k in range(6)]
    if not all(math.isfinite(v) and v > 0.0 for v in diag):
        return "no usable covariance"
    if horizontal_std_m(est) > cfg.max_std_m:
        return f"horizontal std {horizontal_std_m(est):.1f} m > max_std_m {cfg.max_std_m:g} m"
    return ""


def feed_quality(est: NavEstimate, cfg: NavFeedConfig) -> int:
    """ODOMETRY.quality, 1-100 (0 means unknown and -1 failed to MAVLink): falls linearly with sigma_h."""
    q = round(100.0 * (1.0 - horizontal_std_m(est) / cfg.max_std_m))
    return max(1, min(100, q))


def quaternion_wxyz(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Body FRD -> NED rotation as (w, x, y, z), ZYX Euler (Fossen's Theta_nb, ArduPilot's from_euler)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def rotation_nb(q: tuple[float, float, float, float]) -> np.ndarray:
    """R_nb of a unit quaternion (w, x, y, z): v_ned = R_nb v_body."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def time_usec_of(t_s: float) -> int:
    """time_usec of navigation time ``t_s`` (ArduPilot corrects the offset to its own clock)."""
    return max(0, round(t_s * 1e6)) if math.isfinite(t_s) else 0


def time_usec(est: NavEstimate) -> int:
    return time_usec_of(est.t_s)


def odometry_message(inp: FeedInput, cfg: NavFeedConfig, reset_counter: int) -> Any:
    est = inp.est
    q = quaternion_wxyz(inp.roll_rad, inp.pitch_rad, est.heading_rad)
    vn, ve = ground_velocity_ne(est)
    v_body = rotation_nb(q).T @ np.array([vn, ve, 0.0])  # no vertical velocity estimate: 0 down
    p, q_rate, _ = inp.gyro_frd_radps
    nan_cov = [math.nan] + [0.0] * (N_POSE_COV - 1)  # velocity noise: ArduPilot takes VISO_VEL_M_NSE
    return mavlink.MAVLink_odometry_message(
        time_usec(est), mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD, est.north_m, est.east_m,
        depth_of(inp), list(q), float(v_body[0]), float(v_body[1]), float(v_body[2]), p, q_rate, est.r_radps,
        pose_covariance(inp, cfg), nan_cov, reset_counter % 256, ESTIMATOR_TYPE, feed_quality(est, cfg))


def vision_position_estimate_message(inp: FeedInput, cfg: NavFeedConfig, reset_counter: int) -> Any:
    est = inp.est
    return mavlink.MAVLink_vision_position_estimate_message(
        time_usec(est), est.north_m, est.east_m, depth_of(inp), inp.roll_rad, inp.pitch_rad, est.heading_rad,
        pose_covariance(inp, cfg), reset_counter % 256)


def gps_input_message(inp: FeedInput, cfg: NavFeedConfig, origin: Origin) -> Any:
    est = inp.est
    if math.isfinite(est.lat_deg) and math.isfinite(est.lon_deg):
        lat, lon = est.lat_deg, est.lon_deg
    else:
        lat, lon = origin.to_geodetic(est.north_m, est.east_m)
    vn, ve = ground_velocity_ne(est)
    sigma_h = horizontal_std_m(est)
    # hdop: sigma_h in metres, i.e. an HDOP against a 1 m range error (ArduPilot reads hdop 2.5 as "good")
    hdop = min(max(sigma_h, 0.01), 99.99)
    yaw_cdeg = round(math.degrees(est.heading_rad) % 360.0 * 100.0) % 36000 or 36000  # 0 means "no yaw"
    return mavlink.MAVLink_gps_input_message(
        time_usec(est), 0, GPS_INPUT_IGNORE, 0, 0, mavlink.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7),
        origin.alt_m - depth_of(inp), hdop, 0.0, vn, ve, 0.0, 0.0, sigma_h, cfg.depth_std_m, GPS_INPUT_SATELLITES,
        yaw_cdeg)


def set_gps_global_origin_message(origin: Origin, target_sysid: int, t_us: int) -> Any:
    return mavlink.MAVLink_set_gps_global_origin_message(target_sysid, round(origin.lat_deg * 1e7),
                                                         round(origin.lon_deg * 1e7), round(origin.alt_m * 1e3),
                                                         t_us)


class FeedPacer:
    """Pure: is a feed message due at navigation time ``t_s``? Once per period of 1 / ``rate_hz``, at the first
    sample of each (floor(t_s rate), the 1e-6 absorbing float rounding of k dT)."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self._last = -(2**62)

    def due(self, t_s: float) -> bool:
        if not math.isfinite(t_s):
            return False
        k = math.floor(t_s * self.rate_hz + 1e-6)
        if k == self._last:
            return False
        self._last = k
        return True


@dataclass
class NavFeedStats:
    sent: int = 0
    skipped_no_estimate: int = 0  # navigation not initialised (no GPS fix yet), or no steering strategy
    skipped_unhealthy: int = 0  # ``unhealthy_reason``
    skipped_no_origin: int = 0  # the autopilot not heard yet, so no SET_GPS_GLOBAL_ORIGIN sent
    send_failures: int = 0
    origin_sent: int = 0
    origin_confirmed: int = 0  # GPS_GLOBAL_ORIGIN echoes of our origin
    resets: int = 0  # covariance resets of the estimate (ODOMETRY.reset_counter)
    first_t_s: float = math.nan  # navigation time of the first and last message sent
    last_t_s: float = math.nan


class NavFeed:
    """Pure core: one call per AHRS sample, ``step(t_s, inp)``, returns the message to send (or None), counting
    the periods it skipped and why. ``inp`` None: no estimate at this sample."""

    def __init__(self, cfg: NavFeedConfig, origin: Origin) -> None:
        self.cfg = cfg
        self.origin = origin
        self.pacer = FeedPacer(cfg.rate_hz)
        self.stats = NavFeedStats()
        self.origin_ready = False  # set by the service once SET_GPS_GLOBAL_ORIGIN has gone out on this link life
        self.last_skip = ""
        self._was_reset = False
        self._build: Callable[[FeedInput], Any] = {
            "odometry": lambda i: odometry_message(i, cfg, self.stats.resets),
            "vision_position_estimate": lambda i: vision_position_estimate_message(i, cfg, self.stats.resets),
            "gps_input": lambda i: gps_input_message(i, cfg, origin),
        }[cfg.message]

    def step(self, t_s: float, inp: FeedInput | None) -> Any:
        if inp is not None:  # every sample, due or not: a reset between two messages is not missed
            reset = bool(inp.est.health & NavHealth.COVARIANCE_RESET)
            if reset and not self._was_reset:
                self.stats.resets += 1
            self._was_reset = reset
        if not self.pacer.due(t_s):
            return None
        st = self.stats
        if inp is None:
            st.skipped_no_estimate += 1
            self.last_skip = "no estimate"
            return None
        why = unhealthy_reason(inp, self.cfg)
        if why:
            st.skipped_unhealthy += 1
            self.last_skip = why
            return None
        if not self.origin_ready:
            st.skipped_no_origin += 1
            self.last_skip = "no origin sent yet"
            return None
        if math.isnan(st.first_t_s):
            st.first_t_s = t_s
        st.last_t_s = t_s
        return self._build(inp)


class NavFeedService:
    """The asyncio glue: the tick's records off the bus into ``NavFeed``, the messages onto the autopilot's link,
    and the origin on every link up (module docstring). ``run()`` until cancelled."""

    def __init__(self, cfg: NavFeedConfig, bus: Any, autopilot: Any, origin: Origin, steer_on: str | None, *,
                 target_sysid: int) -> None:
        self.cfg = cfg
        self.bus = bus
        self.autopilot = autopilot
        self.origin = origin
        self.steer_on = steer_on
        self.target_sysid = target_sysid
        self.feed = NavFeed(cfg, origin)
        self._origin_wanted = asyncio.Event()
        self._t_s = 0.0

    @property
    def stats(self) -> NavFeedStats:
        return self.feed.stats

    def summary(self) -> dict[str, Any]:
        st = asdict(self.stats)
        for k in ("first_t_s", "last_t_s"):
            st[k] = None if math.isnan(st[k]) else round(st[k], 6)
        return {"message": self.cfg.message, "rate_hz": self.cfg.rate_hz, **st, "last_skip": self.feed.last_skip}

    async def run(self) -> None:
        ap = self.autopilot
        records = self.bus.subscribe(Topic.RECORD, "nav-feed", maxsize=1024)
        events = ap.subscribe_events()
        echoes = ap.link.subscribe("GPS_GLOBAL_ORIGIN", sysid=self.target_sysid, maxsize=16)
        if ap.link_up:  # heard before this task subscribed to its events
            self._origin_wanted.set()
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._records(records), name="nav-feed")
                tg.create_task(self._link_events(events), name="nav-feed-link")
                tg.create_task(self._origin(echoes), name="nav-feed-origin")
        finally:
            for s in (records, events, echoes):
                s.close()

    async def _records(self, records: Any) -> None:
        async for rec in records:
            self.on_record(rec)

    def on_record(self, rec: Any) -> None:
        """One ``TickRecord`` (``app.services.nav``): the sample's steering estimate through the feed."""
        out, imu = rec.out, rec.imu
        self._t_s = out.t_s
        est = out.nav.get(self.steer_on) if self.steer_on is not None else None
        inp = None if est is None else FeedInput(est, imu.roll_rad, imu.pitch_rad, tuple(imu.gyro_frd_radps),
                                                 out.depth_m)
        msg = self.feed.step(out.t_s, inp)
        if msg is None:
            return
        if self.autopilot.link.send(msg):
            self.stats.sent += 1
        else:
            self.stats.send_failures += 1

    async def _link_events(self, events: Any) -> None:
        async for ev in events:
            # lost: the autopilot may be rebooting, and a rebooted one has lost its origin: the feed waits until
            # the origin has gone out again, on the heartbeat that ends the outage
            self.feed.origin_ready = False
            if ev.kind in ("up", "regained"):
                self._origin_wanted.set()

    async def _origin(self, echoes: Any) -> None:
        lat_e7, lon_e7 = round(self.origin.lat_deg * 1e7), round(self.origin.lon_deg * 1e7)
        while True:
            await self._origin_wanted.wait()
            self._origin_wanted.clear()
            for _ in range(ORIGIN_TRIES):
                msg = set_gps_global_origin_message(self.origin, self.target_sysid, time_usec_of(self._t_s))
                if self.autopilot.link.send(msg):
                    self.stats.origin_sent += 1
                    if not self.feed.origin_ready:
                        log.info("nav feed: SET_GPS_GLOBAL_ORIGIN %.7f, %.7f sent to system %d; %s at %g Hz from "
                                 "now on", self.origin.lat_deg, self.origin.lon_deg, self.target_sysid,
                                 self.cfg.message.upper(), self.cfg.rate_hz)
                    self.feed.origin_ready = True
                if await self._echoed(echoes, lat_e7, lon_e7):
                    self.stats.origin_confirmed += 1
                    break
                if self._origin_wanted.is_set():  # the link came up again meanwhile: start over
                    break

    async def _echoed(self, echoes: Any, lat_e7: int, lon_e7: int) -> bool:
        """A GPS_GLOBAL_ORIGIN with our origin within ``ORIGIN_RETRY_S``."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + ORIGIN_RETRY_S
        while (left := deadline - loop.time()) > 0:
            with contextlib.suppress(TimeoutError):
                m = await echoes.get(left)
                if m.latitude == lat_e7 and m.longitude == lon_e7:
                    return True
        return False
