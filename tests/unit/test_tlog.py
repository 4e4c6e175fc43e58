"""drivers/tlog.py: every sample type survives a tlog round trip within its MAVLink field resolution,
the bytes are reproducible, and damaged or foreign files are reported, not fatal or silent."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.tlog import (
    COMP_NAV_FIRST,
    TLOG_EPOCH_US,
    TlogError,
    TlogWriter,
    read_tlog,
    t_s_to_tlog_us,
)
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, DepthSample, GpsFix, ImuSample, NavEstimate
from drivers.vocab.pressure import depth_to_press_abs_hpa, press_abs_hpa_to_depth_m
from sim.truth import TruthSample

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

ORIGIN = Origin(23.15, -82.36)
T_RES_S = 2e-6  # the tlog timestamp is on a 4 us grid: half a step
DEG_E7_RES = 0.5e-7 + 1e-12


def f32(x: float) -> float:
    return float(np.float32(x))


def assert_f32(got: float | tuple | np.ndarray, want: float | tuple | np.ndarray) -> None:
    """``got`` is exactly the float32 rounding of ``want`` (NaN matches NaN)."""
    g = np.atleast_1d(np.asarray(got, dtype=np.float64))
    w = np.atleast_1d(np.asarray(want, dtype=np.float64)).astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(g, w)


def imu_sample(t_s: float, k: int = 0) -> ImuSample:
    a = 0.1 * k
    return ImuSample(t_s=t_s, quat_wxyz=(math.cos(a / 2), 0.01, -0.02, math.sin(a / 2)), roll_rad=0.011 + a,
                     pitch_rad=-0.022, heading_rad=a - 3.0, gyro_frd_radps=(0.001, -0.002, 0.0123 * k),
                     accel_frd_mps2=(0.15, -0.05, -9.79), free_accel_ned_mps2=(0.01, -0.003, 0.02),
                     mag_frd=(0.31, -0.12, 0.52), status_word=0x80000007, packet_counter=(k * 7) & 0xFFFF,
                     sample_time_fine=(4_294_960_000 + 100 * k) & 0xFFFFFFFF)


def truth_sample(t_s: float, north_m: float = 1234.5678, east_m: float = -3456.789) -> TruthSample:
    return TruthSample(t_s=t_s, north_m=north_m, east_m=east_m, down_m=2.345, roll_rad=0.012,
                       pitch_rad=-0.034,
                       heading_rad=2.1, vel_ned_mps=np.array([1.1, -1.5, 0.02]),
                       accel_ned_mps2=np.array([0.01, 0.02, -0.003]),
                       gyro_frd_radps=np.array([0.001, 0.002, 0.014]),
                       nu_r_mps=np.array([1.9, 0.05, 0.01]), current_ned_mps=np.array([0.17, 0.1, 0.0]),
                       wave_heading_rad=0.0042, rudder_rad=0.45, stern_plane_rad=-0.05, rpm=500.0)


def nav_estimate(t_s: float, strategy: str, lat_lon: bool = True) -> NavEstimate:
    return NavEstimate(t_s=t_s, strategy=strategy, north_m=1500.25, east_m=-750.125, heading_rad=-1.2,
                       u_mps=1.93, v_mps=-0.04, r_radps=0.0139, current_speed_mps=0.21, current_dir_rad=0.52,
                       std_north_m=2.3, std_east_m=2.4, down_m=1.5,
                       lat_deg=23.1635 if lat_lon else float("nan"),
                       lon_deg=-82.3673 if lat_lon else float("nan"),
                       health=6)


# --------------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------------


finite32 = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, width=64)
# an attitude: zero, or not so small that its last bits fall below float32's normal range (1e-38 * 2^48)
angle = st.floats(min_value=-4.0, max_value=4.0, allow_nan=False).filter(lambda v: v == 0.0 or abs(v) > 1e-20)


@settings(max_examples=40, deadline=None)
@given(t_s=st.floats(min_value=0.0, max_value=1e6), att=st.lists(angle, min_size=7, max_size=7),
       vals=st.lists(finite32, min_size=12, max_size=12),
       status=st.integers(0, 2**32 - 1), counter=st.integers(0, 2**16 - 1), stf=st.integers(0, 2**32 - 1))
def test_imu_round_trip_vectors_float32_attitude_exact(tmp_path_factory: pytest.TempPathFactory, t_s: float,
                                                        att: list[float], vals: list[float],
                                                        status: int, counter: int, stf: int) -> None:
    """The MTi's own float32 vectors come back as sent; the attitude the driver computes in double (the
    ENU -> NED quaternion and the Euler angles) comes back to the bit, so a replay sees the tick's inputs."""
    path = tmp_path_factory.mktemp("imu") / "imu.tlog"
    s = ImuSample(t_s=t_s, quat_wxyz=tuple(att[0:4]), roll_rad=att[4], pitch_rad=att[5],
                  heading_rad=att[6],
                  gyro_frd_radps=tuple(vals[0:3]), accel_frd_mps2=tuple(vals[3:6]),
                  free_accel_ned_mps2=tuple(vals[6:9]), mag_frd=tuple(vals[9:12]), status_word=status,
                  packet_counter=counter, sample_time_fine=stf)
    with TlogWriter(path) as w:
        w.write_imu(s)
    (got,) = read_tlog(path, require=("imu",)).imu
    assert abs(got.t_s - t_s) <= T_RES_S
    for name in ("gyro_frd_radps", "accel_frd_mps2", "free_accel_ned_mps2", "mag_frd"):
        assert_f32(getattr(got, name), getattr(s, name))
    for name in ("quat_wxyz", "roll_rad", "pitch_rad", "heading_rad"):
        assert getattr(got, name) == getattr(s, name), name
    assert (got.status_word, got.packet_counter, got.sample_time_fine) == (status, counter, stf)


def test_gps_round_trip_within_mavlink_scaling(tmp_path: Path) -> None:
    fixes = [
        GpsFix(t_s=10.0, lat_deg=23.15123456, lon_deg=-82.35987654, alt_m=-1.2345, fix_quality=1, num_sats=9,
               hdop=1.27, speed_mps=1.934, course_deg=-0.004, utc_time_s=45296.123456),
        GpsFix(t_s=11.0, lat_deg=-33.9, lon_deg=151.2, fix_quality=2, num_sats=12, hdop=0.8),
        GpsFix(t_s=12.0, lat_deg=1.0, lon_deg=2.0, fix_quality=4),
        GpsFix(t_s=13.0, lat_deg=1.0, lon_deg=2.0, fix_quality=5),
        GpsFix(t_s=14.0, lat_deg=float("nan"), lon_deg=float("nan"), fix_quality=0),
    ]
    with TlogWriter(tmp_path / "gps.tlog") as w:
        for f in fixes:
            w.write_gps(f)
    got = read_tlog(tmp_path / "gps.tlog", require=("gps",)).gps
    assert len(got) == len(fixes)
    g = got[0]
    # GPS_RAW_INT carries 1e-7 deg for other readers; the position the tick used comes back to the bit
    assert (g.lat_deg, g.lon_deg) == (23.15123456, -82.35987654)
    assert abs(g.alt_m + 1.2345) <= 0.5e-3
    assert abs(g.hdop - 1.27) <= 0.005 and abs(g.speed_mps - 1.934) <= 0.005
    assert 0.0 <= g.course_deg < 360.0 and abs(math.remainder(g.course_deg - 359.996, 360.0)) <= 0.005
    assert abs(g.utc_time_s - 45296.123456) <= 1e-6
    assert g.num_sats == 9
    assert [x.fix_quality for x in got] == [1, 2, 4, 5, 0]
    assert math.isnan(got[1].speed_mps) and math.isnan(got[1].course_deg) and math.isnan(got[1].utc_time_s)
    assert math.isnan(got[4].lat_deg) and math.isnan(got[4].lon_deg) and not got[4].valid
    assert [x.t_s for x in got] == [f.t_s for f in fixes]


def test_depth_pressure_convention_and_round_trip(tmp_path: Path) -> None:
    # press_abs hPa = (101325 + 1025 * 9.81 * depth) / 100
    assert depth_to_press_abs_hpa(0.0) == pytest.approx(1013.25)
    assert depth_to_press_abs_hpa(10.0) == pytest.approx(1013.25 + 1005.525)
    assert press_abs_hpa_to_depth_m(depth_to_press_abs_hpa(7.3)) == pytest.approx(7.3)
    depths = [0.0, 0.004, 1.5, 9.99, 100.0]
    with TlogWriter(tmp_path / "d.tlog") as w:
        for i, d in enumerate(depths):
            w.write_depth(DepthSample(t_s=0.1 * i, depth_m=d))
    got = read_tlog(tmp_path / "d.tlog", require=("depth",)).depth
    # float32 of ~2000 hPa is ~1e-4 hPa = 1e-6 m of sea water
    np.testing.assert_allclose([g.depth_m for g in got], depths, atol=2e-5)


def test_command_round_trip(tmp_path: Path) -> None:
    cmds = [ActuatorCommand(t_s=0.05 * k, thruster_rpm=500.0 + k, rudder_rad=0.01 * k - 0.3,
                            stern_plane_rad=-0.02 * k, thruster_on=k % 2 == 0) for k in range(20)]
    with TlogWriter(tmp_path / "c.tlog") as w:
        for c in cmds:
            w.write_command(c)
    got = read_tlog(tmp_path / "c.tlog", require=("commands",)).commands
    assert len(got) == len(cmds)
    for g, c in zip(got, cmds, strict=True):
        assert abs(g.t_s - c.t_s) <= T_RES_S
        # the controls are float32; the doubles the strategies stepped on come back to the bit
        assert (g.thruster_rpm, g.rudder_rad, g.stern_plane_rad) == (c.thruster_rpm, c.rudder_rad, c.stern_plane_rad)
        assert g.thruster_on == c.thruster_on


def test_truth_round_trip_centimetre_position(tmp_path: Path) -> None:
    samples = [truth_sample(0.01 * k, 1234.5678 + 3.1 * k, -3456.789 - 1.7 * k) for k in range(10)]
    with TlogWriter(tmp_path / "t.tlog", origin=ORIGIN) as w:
        for s in samples:
            w.write_truth(s)
    c = read_tlog(tmp_path / "t.tlog", require=("truth",))
    assert c.origin is not None and abs(c.origin.lat_deg - ORIGIN.lat_deg) < 1e-7
    assert len(c.truth) == len(samples)
    for g, s in zip(c.truth, samples, strict=True):
        assert abs(g.t_s - s.t_s) <= T_RES_S
        # lat_int / lon_int: 1e-7 deg is 1.1 cm north, 1.0 cm east at 23 deg
        assert abs(g.north_m - s.north_m) <= 0.006 and abs(g.east_m - s.east_m) <= 0.006
        assert abs(g.down_m - s.down_m) <= 1e-6
        for name in ("roll_rad", "pitch_rad", "heading_rad", "vel_ned_mps", "accel_ned_mps2",
                     "gyro_frd_radps", "nu_r_mps", "current_ned_mps", "wave_heading_rad", "rudder_rad",
                     "stern_plane_rad", "rpm"):
            assert_f32(getattr(g, name), getattr(s, name))
    rebuilt = TruthSample(**{f.name: getattr(c.truth[0], f.name) for f in dataclasses.fields(TruthSample)})
    assert rebuilt.rpm == 500.0


def test_truth_needs_an_origin(tmp_path: Path) -> None:
    with TlogWriter(tmp_path / "t.tlog") as w, pytest.raises(TlogError, match="origin"):
        w.write_truth(truth_sample(0.0))


def test_nav_strategies_recoverable(tmp_path: Path) -> None:
    ests = [nav_estimate(0.1 * k, ("mains", "baseline", "ins-only")[k % 3], lat_lon=k != 4) for k in range(9)]
    with TlogWriter(tmp_path / "n.tlog") as w:
        for e in ests:
            w.write_nav(e)
    c = read_tlog(tmp_path / "n.tlog", require=("nav",))
    assert [e.strategy for e in c.nav] == [e.strategy for e in ests]
    assert set(c.nav_by_strategy()) == {"mains", "baseline", "ins-only"}
    for g, e in zip(c.nav, ests, strict=True):
        for name in ("north_m", "east_m", "down_m", "heading_rad", "u_mps", "v_mps", "r_radps",
                     "current_speed_mps",
                     "current_dir_rad", "std_north_m", "std_east_m"):
            assert_f32(getattr(g, name), getattr(e, name))
        assert g.health == e.health
        if math.isnan(e.lat_deg):
            assert math.isnan(g.lat_deg) and math.isnan(g.lon_deg)
        else:
            assert abs(g.lat_deg - e.lat_deg) <= DEG_E7_RES and abs(g.lon_deg - e.lon_deg) <= DEG_E7_RES


# --------------------------------------------------------------------------------------------------
# File-level behaviour
# --------------------------------------------------------------------------------------------------


def write_mixed(path: Path, n: int = 50) -> None:
    with TlogWriter(path, origin=ORIGIN) as w:
        for k in range(n):
            t = 0.01 * k
            w.write_imu(imu_sample(t, k))
            w.write_truth(truth_sample(t))
            if k % 10 == 0:
                w.write_gps(GpsFix(t_s=t, lat_deg=23.15 + 1e-6 * k, lon_deg=-82.36, fix_quality=1,
                                   num_sats=8))
                w.write_depth(DepthSample(t_s=t, depth_m=0.1 * k))
                w.write_nav(nav_estimate(t, "mains"))
            w.write_command(ActuatorCommand(t_s=t, thruster_rpm=500.0, rudder_rad=0.1, stern_plane_rad=0.0))


def test_identical_input_gives_identical_bytes(tmp_path: Path) -> None:
    write_mixed(tmp_path / "a.tlog")
    write_mixed(tmp_path / "b.tlog")
    a = (tmp_path / "a.tlog").read_bytes()
    assert a == (tmp_path / "b.tlog").read_bytes()
    # record layout as pymavlink's setup_logfile: 8-byte big-endian us (low two bits clear), MAVLink 2 frame
    us = int.from_bytes(a[:8], "big")
    assert us == TLOG_EPOCH_US and us & 3 == 0 and a[8] == 0xFD
    assert t_s_to_tlog_us(1.0) == TLOG_EPOCH_US + 1_000_000


def test_mixed_file_reads_back_everything(tmp_path: Path) -> None:
    write_mixed(tmp_path / "m.tlog")
    c = read_tlog(tmp_path / "m.tlog", require=("imu", "gps", "depth", "commands", "truth", "nav"))
    counts = (len(c.imu), len(c.truth), len(c.gps), len(c.depth), len(c.nav), len(c.commands))
    assert counts == (50, 50, 5, 5, 5, 50)
    assert not c.truncated and c.bad_records == 0 and c.warnings == []
    assert [s.packet_counter for s in c.imu] == [(7 * k) & 0xFFFF for k in range(50)]


def test_truncated_file_keeps_samples_before_the_cut(tmp_path: Path) -> None:
    full = tmp_path / "full.tlog"
    write_mixed(full)
    data = full.read_bytes()
    complete = read_tlog(full)
    cut = tmp_path / "cut.tlog"
    for frac in (0.37, 0.5, 0.93):
        n = int(len(data) * frac)
        cut.write_bytes(data[:n])
        c = read_tlog(cut)
        assert c.truncated and c.truncated_at_byte is not None and c.truncated_at_byte < n
        assert any("truncated" in w for w in c.warnings)
        assert 0 < len(c.imu) < len(complete.imu)
        assert c.imu == complete.imu[: len(c.imu)]  # samples before the cut are intact, none invented
        assert [x.t_s for x in c.commands] == [x.t_s for x in complete.commands[: len(c.commands)]]
        with pytest.raises(TlogError, match=f"after byte {c.truncated_at_byte}"):
            read_tlog(cut, allow_truncated=False)
    # a cut exactly on a record boundary is a complete (shorter) file
    c = read_tlog(cut)
    cut.write_bytes(data[: c.truncated_at_byte])
    assert not read_tlog(cut).truncated


def test_corrupted_frame_is_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "bad.tlog"
    write_mixed(path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    c = read_tlog(path)
    assert c.bad_records >= 1
    assert len(c.imu) >= 45  # one damaged record costs at most its own sample group


def test_missing_messages_are_named(tmp_path: Path) -> None:
    path = tmp_path / "gps_only.tlog"
    with TlogWriter(path) as w:
        w.write_gps(GpsFix(t_s=0.0, lat_deg=23.15, lon_deg=-82.36))
    with pytest.raises(TlogError, match=r"HIGHRES_IMU \+ ATTITUDE_QUATERNION.*SIM_STATE") as e:
        read_tlog(path, require=("imu", "truth"))
    assert "GPS_RAW_INT x1" in str(e.value)  # says what the file does hold
    with pytest.raises(TlogError, match="unknown tlog stream"):
        read_tlog(path, require=("imus",))


def test_foreign_messages_only_and_non_tlog_files(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    path = tmp_path / "hb.tlog"
    with TlogWriter(path) as w:
        w.write_message(0.0, mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3))
    with pytest.raises(TlogError, match=r"none of the project's streams.*HEARTBEAT x1"):
        read_tlog(path)
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(TlogError, match=r"junk\.tlog"):
        read_tlog(junk)
    with pytest.raises(TlogError, match="no such tlog"):
        read_tlog(tmp_path / "absent.tlog")


def test_write_message_keeps_received_bytes(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    peer = mav2.MAVLink(None, srcSystem=42, srcComponent=7)
    msg = mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3)
    frame = bytes(msg.pack(peer))
    received = peer.decode(bytearray(frame))
    path = tmp_path / "rx.tlog"
    with TlogWriter(path) as w:
        w.write_message(1.5, received)
        w.write_gps(GpsFix(t_s=2.0, lat_deg=23.15, lon_deg=-82.36))
    data = path.read_bytes()
    assert data[8:8 + len(frame)] == frame
    c = read_tlog(path)
    assert c.message_counts["HEARTBEAT"] == 1 and len(c.gps) == 1


def test_second_strategy_gets_next_component(tmp_path: Path) -> None:
    from pymavlink import mavutil

    path = tmp_path / "n.tlog"
    with TlogWriter(path) as w:
        w.write_nav(nav_estimate(0.0, "mains"))
        w.write_nav(nav_estimate(0.0, "baseline"))
    conn = mavutil.mavlink_connection(str(path))
    comps = set()
    while (m := conn.recv_msg()) is not None:
        if m.get_type() == "LOCAL_POSITION_NED":
            comps.add(m.get_srcComponent())
    conn.close()
    assert comps == {COMP_NAV_FIRST, COMP_NAV_FIRST + 1}


def test_mavlink_connection_reads_the_files(tmp_path: Path) -> None:
    """What MAVExplorer and mavlogdump do: mavutil.mavlink_connection(path) and recv_match by type."""
    from pymavlink import mavutil

    path = tmp_path / "m.tlog"
    write_mixed(path)
    conn = mavutil.mavlink_connection(str(path))
    n_imu = n_sim = 0
    while (m := conn.recv_match(type=["HIGHRES_IMU", "SIM_STATE"])) is not None:
        if m.get_type() == "HIGHRES_IMU":
            n_imu += 1
        else:
            n_sim += 1
            assert m.lat_int != 0  # the MAVLink 2 extension fields made it through
    conn.close()
    assert (n_imu, n_sim) == (50, 50)


# --------------------------------------------------------------------------------------------------
# UTC stamping (the vehicle) and link numbers
# --------------------------------------------------------------------------------------------------

UTC0_S = 1_766_620_800.0  # 2025-12-25T00:00:00Z


def write_mixed_utc(path: Path, n: int = 50) -> None:
    """``write_mixed``'s samples with UTC stamps: from the start, then a second mapping 0.123 s on at k = 25."""
    with TlogWriter(path, origin=ORIGIN) as w:
        w.set_utc(0.0, UTC0_S + 3600.5)
        for k in range(n):
            t = 0.01 * k
            if k == 25:
                w.set_utc(t, UTC0_S + 3600.623 + t)
            w.write_imu(imu_sample(t, k))
            w.write_truth(truth_sample(t))
            if k % 10 == 0:
                w.write_gps(GpsFix(t_s=t, lat_deg=23.15 + 1e-6 * k, lon_deg=-82.36, fix_quality=1,
                                   num_sats=8))
                w.write_depth(DepthSample(t_s=t, depth_m=0.1 * k))
                w.write_nav(nav_estimate(t, "mains"))
            w.write_command(ActuatorCommand(t_s=t, thruster_rpm=500.0, rudder_rad=0.1, stern_plane_rad=0.0))


def test_a_utc_stamped_log_reads_back_as_the_fixed_epoch_one(tmp_path: Path) -> None:
    # GIVEN the same samples written on the fixed epoch and stamped with UTC (two mappings)
    write_mixed(tmp_path / "fixed.tlog")
    write_mixed_utc(tmp_path / "utc.tlog")
    # WHEN both are read THEN every sample and time is the same, to the bit
    a, b = read_tlog(tmp_path / "fixed.tlog"), read_tlog(tmp_path / "utc.tlog")
    for name in ("imu", "gps", "depth", "commands", "nav", "texts"):
        assert repr(getattr(a, name)) == repr(getattr(b, name)), name  # repr: NaN fields compare, floats exactly
    assert [x.t_s for x in a.truth] == [x.t_s for x in b.truth] and len(a.truth) == 50
    assert b.warnings == [] and b.message_counts["SYSTEM_TIME"] == 2


def test_utc_stamps_are_what_pymavlink_and_mavexplorer_show(tmp_path: Path) -> None:
    from pymavlink import mavutil

    write_mixed_utc(tmp_path / "utc.tlog")
    conn = mavutil.mavlink_connection(str(tmp_path / "utc.tlog"))
    stamps: list[tuple[float, str]] = []
    mappings = []
    while (m := conn.recv_msg()) is not None:
        stamps.append((m._timestamp, m.get_type()))
        if m.get_type() == "SYSTEM_TIME":
            mappings.append(m.time_unix_usec - 1000 * m.time_boot_ms)
    conn.close()
    # the record times are UTC: t_s 0 at 01:00:00.5 on 2025-12-25, then 0.123 s later from the second mapping
    assert mappings == [round((UTC0_S + 3600.5) * 1e6), round((UTC0_S + 3600.623) * 1e6)]
    imu = [t for t, k in stamps if k == "HIGHRES_IMU"]
    assert imu[0] == pytest.approx(UTC0_S + 3600.5, abs=1e-5)
    assert imu[25] == pytest.approx(UTC0_S + 3600.623 + 0.25, abs=1e-5)
    assert imu[49] == pytest.approx(UTC0_S + 3600.623 + 0.49, abs=1e-5)


def test_a_link_number_goes_in_the_low_bits_and_the_reader_ignores_it(tmp_path: Path) -> None:
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    peer = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "l.tlog"
    with TlogWriter(path) as w:
        w.set_utc(0.0, UTC0_S)
        for link in (0, 1, 2, 3):
            msg = mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3)
            msg.pack(peer)
            w.write_message(1.5, msg, link=link)
        w.write_gps(GpsFix(t_s=1.5, lat_deg=23.15, lon_deg=-82.36))
        with pytest.raises(ValueError, match="link 4"):
            w.write_message(1.5, msg, link=4)
    conn = mavutil.mavlink_connection(str(path))
    links = []
    while (m := conn.recv_match(type="HEARTBEAT")) is not None:
        links.append((m._link, m._timestamp))
    conn.close()
    assert [k for k, _ in links] == [0, 1, 2, 3]
    assert all(t == pytest.approx(UTC0_S + 1.5, abs=1e-5) for _, t in links)
    assert read_tlog(path).gps[0].t_s == 1.5
