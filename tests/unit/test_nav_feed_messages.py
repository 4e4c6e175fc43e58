"""The navigation feed to the autopilot's EKF (``app/services/nav_feed.py``): GIVEN a known MA-INS estimate, WHEN
it is packed as ODOMETRY, VISION_POSITION_ESTIMATE, GPS_INPUT or SET_GPS_GLOBAL_ORIGIN and decoded by pymavlink's
own parser, THEN every field ArduPilot reads has the frame, unit and value it expects; the pacing follows the
estimate's time; an unusable estimate is counted and never sent; the config refuses a rate out of bounds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import drivers  # noqa: F401  (MAVLINK20 before pymavlink)
from app.config import ConfigError, NavFeedConfig, load_config, replace
from app.services.gcs_telemetry import ground_velocity_ne
from app.services.nav_feed import (
    ESTIMATOR_TYPE,
    FeedInput,
    FeedPacer,
    NavFeed,
    cov_index,
    gps_input_message,
    odometry_message,
    rotation_nb,
    set_gps_global_origin_message,
    vision_position_estimate_message,
)
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NAV_STATE_DIM, NavEstimate, NavHealth, NavState

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink

ORIGIN = Origin(23.15, -82.36, 0.0)
CFG = NavFeedConfig(enable=True)


def estimate(t_s: float = 12.34, *, std_n: float = 3.0, std_e: float = 4.0, health: int = 0) -> NavEstimate:
    p = np.eye(NAV_STATE_DIM) * 1e-4
    p[NavState.X, NavState.X] = std_n ** 2
    p[NavState.Y, NavState.Y] = std_e ** 2
    p[NavState.X, NavState.Y] = p[NavState.Y, NavState.X] = 1.5
    p[NavState.PSI, NavState.PSI] = 0.02 ** 2
    p[NavState.X, NavState.PSI] = p[NavState.PSI, NavState.X] = 0.01
    lat, lon = ORIGIN.to_geodetic(120.0, -35.0)
    return NavEstimate(t_s=t_s, strategy="mains", north_m=120.0, east_m=-35.0, heading_rad=math.radians(60.0),
                       u_mps=1.8, v_mps=0.1, r_radps=0.02, current_speed_mps=0.2, current_dir_rad=math.radians(100.0),
                       std_north_m=std_n, std_east_m=std_e, down_m=2.0, lat_deg=lat, lon_deg=lon, covariance=p,
                       health=health)


def feed_input(est: NavEstimate | None = None) -> FeedInput:
    return FeedInput(est or estimate(), roll_rad=0.03, pitch_rad=-0.05, gyro_frd_radps=(0.001, -0.002, 0.02),
                     depth_m=2.5)


def round_trip(msg: object) -> object:
    """Pack with a real MAVLink 2 encoder and decode with pymavlink's parser, as the autopilot would."""
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    buf = bytes(msg.pack(enc))  # type: ignore[attr-defined]
    dec = mavlink.MAVLink(None)
    out = dec.parse_buffer(buf)
    assert out is not None and len(out) == 1
    return out[0]


def test_odometry_carries_what_ardupilot_reads_in_the_frames_it_accepts() -> None:
    inp = feed_input()
    m = round_trip(odometry_message(inp, CFG, reset_counter=3))
    assert m.get_type() == "ODOMETRY" and m.get_msgId() == mavlink.MAVLINK_MSG_ID_ODOMETRY
    # GCS_MAVLINK::handle_odometry drops anything else
    assert m.frame_id == mavlink.MAV_FRAME_LOCAL_FRD and m.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
    assert m.time_usec == 12_340_000
    assert (m.x, m.y) == pytest.approx((120.0, -35.0)) and m.z == pytest.approx(2.5)  # the depth in use
    w, x, y, z = m.q
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0, abs=1e-6)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(2 * (w * y - z * x))
    assert (roll, pitch, yaw) == pytest.approx((0.03, -0.05, math.radians(60.0)), abs=1e-6)
    # ArduPilot turns the body velocity back to NED with q: that gives the ground velocity GLOBAL_POSITION_INT has
    v_ned = rotation_nb(tuple(m.q)) @ np.array([m.vx, m.vy, m.vz])
    vn, ve = ground_velocity_ne(inp.est)
    assert v_ned == pytest.approx([vn, ve, 0.0], abs=1e-5)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx((0.001, -0.002, 0.02))
    c = m.pose_covariance
    assert c[cov_index(0, 0)] == pytest.approx(9.0) and c[cov_index(1, 1)] == pytest.approx(16.0)
    assert c[cov_index(0, 1)] == pytest.approx(1.5) and c[cov_index(0, 5)] == pytest.approx(0.01)
    assert c[cov_index(2, 2)] == pytest.approx(CFG.depth_std_m ** 2)
    assert c[cov_index(3, 3)] == pytest.approx(CFG.attitude_std_rad ** 2) == pytest.approx(c[cov_index(4, 4)])
    assert c[cov_index(5, 5)] == pytest.approx(0.02 ** 2)
    # ArduPilot's posErr: sqrt(c[0] + c[6] + c[11])
    assert math.sqrt(c[0] + c[6] + c[11]) == pytest.approx(math.sqrt(9 + 16 + CFG.depth_std_m ** 2), rel=1e-6)
    assert math.isnan(m.velocity_covariance[0])  # unknown: ArduPilot takes VISO_VEL_M_NSE
    assert m.reset_counter == 3 and m.estimator_type == ESTIMATOR_TYPE == mavlink.MAV_ESTIMATOR_TYPE_GPS_INS
    assert m.quality == round(100 * (1 - 5.0 / CFG.max_std_m))  # sigma_h = 5 m


def test_vision_position_estimate_has_the_pose_and_the_same_covariance() -> None:
    inp = feed_input()
    m = round_trip(vision_position_estimate_message(inp, CFG, reset_counter=1))
    assert m.get_type() == "VISION_POSITION_ESTIMATE" and m.usec == 12_340_000
    assert (m.x, m.y, m.z) == pytest.approx((120.0, -35.0, 2.5))
    assert (m.roll, m.pitch, m.yaw) == pytest.approx((0.03, -0.05, math.radians(60.0)))
    assert m.covariance[0] == pytest.approx(9.0) and m.reset_counter == 1


def test_gps_input_is_a_3d_fix_at_the_estimate_with_its_accuracy() -> None:
    inp = feed_input()
    m = round_trip(gps_input_message(inp, CFG, ORIGIN))
    assert m.get_type() == "GPS_INPUT" and m.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX
    n, e = ORIGIN.to_ned(m.lat * 1e-7, m.lon * 1e-7)
    assert (n, e) == pytest.approx((120.0, -35.0), abs=0.02)  # degE7: 1.1 cm
    assert m.alt == pytest.approx(-2.5)  # AMSL: the origin's altitude minus the depth
    # what AP_GPS_MAV reads: hdop, horizontal and vertical accuracy and horizontal velocity; not the rest
    for flag in (mavlink.GPS_INPUT_IGNORE_FLAG_HDOP, mavlink.GPS_INPUT_IGNORE_FLAG_HORIZONTAL_ACCURACY,
                 mavlink.GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY, mavlink.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ,
                 mavlink.GPS_INPUT_IGNORE_FLAG_ALT):
        assert not m.ignore_flags & flag
    assert m.ignore_flags & mavlink.GPS_INPUT_IGNORE_FLAG_VEL_VERT
    assert m.horiz_accuracy == pytest.approx(5.0) and m.hdop == pytest.approx(5.0)
    assert (m.vn, m.ve) == pytest.approx(ground_velocity_ne(inp.est), abs=1e-5)
    assert m.yaw == 6000 and m.satellites_visible >= 6


def test_set_gps_global_origin_in_dege7_and_mm() -> None:
    m = round_trip(set_gps_global_origin_message(Origin(23.15, -82.36, 4.5), 1, 7_000_000))
    assert m.get_type() == "SET_GPS_GLOBAL_ORIGIN" and m.target_system == 1
    assert (m.latitude, m.longitude, m.altitude, m.time_usec) == (231_500_000, -823_600_000, 4500, 7_000_000)


def test_the_pace_follows_the_estimate_time_at_any_sample_rate() -> None:
    pacer = FeedPacer(5.0)
    due = [k for k in range(1000) if pacer.due(k * 0.01)]  # 10 s of 100 Hz samples
    assert len(due) == 50 and np.diff(due).tolist() == [20] * 49


def test_the_feed_waits_for_the_origin_and_counts_what_it_skips() -> None:
    feed = NavFeed(CFG, ORIGIN)
    msgs = []
    for k in range(300):  # 3 s at 100 Hz, 5 Hz feed: 15 periods
        t = k * 0.01
        if k < 60:
            inp = None  # navigation not initialised yet
        elif k < 100:
            inp = feed_input(estimate(t, std_n=60.0))  # far too uncertain
        else:
            feed.origin_ready = feed.origin_ready or k >= 140
            inp = feed_input(estimate(t, health=NavHealth.COVARIANCE_RESET if 200 <= k < 202 else 0))
        m = feed.step(t, inp)
        if m is not None:
            msgs.append(m)
    st = feed.stats
    assert (st.skipped_no_estimate, st.skipped_unhealthy, st.skipped_no_origin) == (3, 2, 2)
    assert len(msgs) == 8 and st.first_t_s == pytest.approx(1.4) and st.last_t_s == pytest.approx(2.8)
    assert st.resets == 1 and msgs[-1].reset_counter == 1 and msgs[0].reset_counter == 0


def test_an_estimate_without_a_covariance_is_never_sent() -> None:
    feed = NavFeed(CFG, ORIGIN)
    feed.origin_ready = True
    est = estimate()
    bare = NavEstimate(**{**{f: getattr(est, f) for f in est.__slots__}, "strategy": "ins", "covariance": None})
    assert feed.step(0.0, feed_input(bare)) is None
    assert feed.stats.skipped_unhealthy == 1 and feed.last_skip == "no usable covariance"


def test_the_config_refuses_a_rate_out_of_bounds_naming_the_key() -> None:
    cfg = load_config()
    assert cfg.links.autopilot.nav_feed.enable is False  # off by default
    with pytest.raises(ConfigError, match=r"links\.autopilot\.nav_feed\.rate_hz.*allowed \[1\.0, 50\.0\] Hz"):
        replace(cfg, {"links": {"autopilot": {"nav_feed": {"rate_hz": 0.5}}}})
    with pytest.raises(ConfigError, match=r"nav_feed\.message"):
        replace(cfg, {"links": {"autopilot": {"nav_feed": {"message": "vicon"}}}})
