"""app/services/recorder.py: the ground-station traffic once per message whatever the number of links (the
link's number where it matters), a notice once though the face says it to every ground station, and the
vehicle's UTC stamping (system clock, then the GPS) that reads back to the same navigation times."""

from __future__ import annotations

import copy
import math
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from app.services.bus import Bus, Topic
from app.services.gcs_telemetry import statustext_chunks
from app.services.nav import TickRecord
from app.services.recorder import UTC_RESTAMP_S, Recorder
from app.services.status import GcsTraffic
from app.vehicle import Notice, Severity, TickOutput
from drivers.tlog import read_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample

ORIGIN = Origin(23.15, -82.36)
LINKS = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14560", "udpout:127.0.0.1:14570")
UTC0_S = 1_766_620_800.0  # 2025-12-25T00:00:00Z


class Face:
    """The ground-station face's sending as app/services/gcs.py does it: a copy of each message per link,
    packed by that link's own MAVLink instance (its own sequence numbers), each copy on Topic.GCS."""

    def __init__(self, bus: Bus, links: tuple[str, ...]) -> None:
        self.bus = bus
        self.mav = {u: mav2.MAVLink(None, srcSystem=1, srcComponent=1) for u in links}

    def send(self, uri: str, msg: Any) -> None:
        msg.pack(self.mav[uri])
        self.bus.publish(Topic.GCS, GcsTraffic("out", uri, msg))

    def broadcast(self, msg: Any) -> None:
        for i, uri in enumerate(self.mav):
            self.send(uri, msg if i == 0 else copy.copy(msg))

    def say(self, severity: int, text: str) -> None:
        for m in statustext_chunks(severity, text, 7):
            self.broadcast(m)


def imu(t_s: float) -> ImuSample:
    return ImuSample(t_s=t_s, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                     gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81),
                     free_accel_ned_mps2=(0.0, 0.0, 0.0), mag_frd=(0.3, 0.0, 0.5), status_word=0,
                     packet_counter=0, sample_time_fine=0)


def step(bus: Bus, t_s: float, gps: tuple[GpsFix, ...] = ()) -> None:
    out = TickOutput(t_s=t_s, command=ActuatorCommand(t_s=t_s, thruster_rpm=0.0, rudder_rad=0.0,
                                                      stern_plane_rad=0.0), nav={}, mission=None, gps=None,
                     depth_m=math.nan)
    bus.publish(Topic.RECORD, TickRecord(imu=imu(t_s), gps=gps, depth=(), out=out))


def statustexts(path: Path) -> tuple[Counter[str], list[Any]]:
    """What pymavlink's mavutil (MAVExplorer, mavlogdump) finds: every STATUSTEXT's text, every record."""
    conn = mavutil.mavlink_connection(str(path))
    texts: Counter[str] = Counter()
    msgs = []
    while (m := conn.recv_msg()) is not None:
        msgs.append(m)
        if m.get_type() == "STATUSTEXT":
            texts[m.text] += 1
    conn.close()
    return texts, msgs


def test_three_links_record_each_message_once_and_a_notice_once(tmp_path: Path) -> None:
    # GIVEN a recorder and a face with three ground-station links
    bus = Bus()
    path = tmp_path / "run.tlog"
    rec = Recorder(bus, path, ORIGIN)
    face = Face(bus, LINKS)
    step(bus, 0.01)
    # WHEN a notice is said (to every link), telemetry goes to every link, one link's request is answered, the
    # third link's ground station sends a heartbeat, and a long text (in chunks) goes to every link
    notice = "GPS connected: 4800 Bd"
    bus.publish(Topic.NOTICE, Notice(0.01, Severity.INFO, notice))
    face.say(Severity.INFO, notice)
    face.broadcast(mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3))
    face.broadcast(mav2.MAVLink_sys_status_message(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0))
    face.send(LINKS[1], mav2.MAVLink_param_value_message(b"CID_DURATION_S", 30.0, 9, 80, 3))
    gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    hb_in = gcs.decode(bytearray(mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs)))
    bus.publish(Topic.GCS, GcsTraffic("in", LINKS[2], hb_in))
    face.say(Severity.NOTICE, "RUNNING -> COMPLETE: the last item reached, surfaced and holding the surface")
    step(bus, 0.02)
    face.broadcast(mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3))  # the next second's, on every link
    step(bus, 0.03)
    rec.close()
    # THEN mavutil finds each text once: the notice (the recorder's line), the chunks, the link names
    texts, msgs = statustexts(path)
    assert texts[notice] == 1
    long_chunks = statustext_chunks(Severity.NOTICE, "RUNNING -> COMPLETE: the last item reached, surfaced "
                                    "and holding the surface", 7)
    pieces = [m.text if isinstance(m.text, str) else m.text.decode() for m in long_chunks]
    assert len(pieces) == 2 and all(texts[p] == 1 for p in pieces)
    assert [t for t in texts if t.startswith("ground station")] == [f"ground station {n}: {u}"
                                                                    for n, u in enumerate(LINKS, 1)]
    # the face's messages once each: a copy on every link on link number 0, the answer on its link (2), the
    # ground station's heartbeat on the link it came in on (3); two heartbeats of the face, one a sample
    face_msgs = [(m.get_type(), m._link) for m in msgs if m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    assert Counter(face_msgs) == {("HEARTBEAT", 0): 2, ("SYS_STATUS", 0): 1, ("PARAM_VALUE", 2): 1,
                                  ("STATUSTEXT", 0): 2}
    assert [(m.get_type(), m._link) for m in msgs if m.get_srcSystem() == 255] == [("HEARTBEAT", 3)]
    # and the log still reads: the notice once among the recorder's texts, at its sample
    c = read_tlog(path)
    assert [x for x in c.texts if x[2] == notice] == [(0.01, int(Severity.INFO), notice)]


def test_one_link_carries_its_number_and_the_same_message_twice_is_two(tmp_path: Path) -> None:
    bus = Bus()
    path = tmp_path / "run.tlog"
    rec = Recorder(bus, path, ORIGIN)
    face = Face(bus, LINKS[:1])
    step(bus, 0.01)
    for _ in range(2):  # said twice on purpose (a refusal repeated): two messages, both kept
        face.say(Severity.WARNING, "PARAM_SET FOO refused: unknown parameter")
    rec.close()
    texts, msgs = statustexts(path)
    assert texts["PARAM_SET FOO refused: unknown parameter"] == 2
    assert {m._link for m in msgs if m.get_srcComponent() == 1} == {1}


def test_a_notice_never_said_to_a_ground_station_is_forgotten_in_bounded_memory(tmp_path: Path) -> None:
    from app.services.recorder import NOTICE_ECHOES_KEPT

    bus = Bus()
    rec = Recorder(bus, tmp_path / "run.tlog", ORIGIN)
    step(bus, 0.01)
    for k in range(3 * NOTICE_ECHOES_KEPT):
        bus.publish(Topic.NOTICE, Notice(0.01, Severity.INFO, f"notice {k}"))
    rec.close()
    assert len(rec._notice_texts) == NOTICE_ECHOES_KEPT


def test_the_vehicle_stamps_utc_from_the_system_clock_then_the_gps(tmp_path: Path) -> None:
    # GIVEN a vehicle's recorder: the system clock at 10:00:05 on 2025-12-25 (and 0.4 s fast against the GPS),
    # navigation time at 1234.0 s when the first sample comes (the AHRS's own clock)
    bus = Bus()
    path = tmp_path / "run.tlog"
    sys_now = [UTC0_S + 36000.0 + 5.0]
    nav_now = [math.nan]
    rec = Recorder(bus, path, ORIGIN, utc_clock=lambda: sys_now[0], nav_clock=lambda: nav_now[0])
    bus.publish(Topic.NOTICE, Notice(math.nan, Severity.INFO, "before the first sample"))
    t0 = 1234.0
    nav_now[0] = t0
    sys_now[0] += 0.25
    for k in range(100):
        step(bus, t0 + 0.01 * k)
    # WHEN a valid fix says 10:00:04.85 UTC for navigation time t0 + 1.0 (its time of day only)
    fix = GpsFix(t_s=t0 + 1.0, lat_deg=23.15, lon_deg=-82.36, fix_quality=1, num_sats=9,
                 utc_time_s=36000.0 + 4.85)
    step(bus, t0 + 1.0, gps=(fix,))
    for k in range(101, 200):
        step(bus, t0 + 0.01 * k)
    # and a later fix 0.01 s off that mapping (placement jitter), then one 0.2 s off (the clock drifted)
    step(bus, t0 + 2.0, gps=(GpsFix(t_s=t0 + 2.0, lat_deg=23.15, lon_deg=-82.36, fix_quality=1,
                                    utc_time_s=36000.0 + 5.86),))
    step(bus, t0 + 3.0, gps=(GpsFix(t_s=t0 + 3.0, lat_deg=23.15, lon_deg=-82.36, fix_quality=1,
                                    utc_time_s=36000.0 + 7.05),))
    rec.close()
    assert 0.01 < UTC_RESTAMP_S < 0.2
    # THEN the mapping is in the log: the system clock's at the start, at the first sample, the GPS's, the drift's
    _, msgs = statustexts(path)
    sys_time = [(m.time_unix_usec - 1000 * m.time_boot_ms) / 1e6 for m in msgs if m.get_type() == "SYSTEM_TIME"]
    assert sys_time == pytest.approx([UTC0_S + 36005.0, UTC0_S + 36005.25 - t0, UTC0_S + 36004.85 - (t0 + 1.0),
                                      UTC0_S + 36007.05 - (t0 + 3.0)], abs=1e-3)
    # the record times are UTC: the first sample at the system clock's time, the fix's at its UTC
    hr = [m._timestamp for m in msgs if m.get_type() == "HIGHRES_IMU"]
    assert hr[0] == pytest.approx(UTC0_S + 36005.25, abs=2e-3)
    gps_rec = [m._timestamp for m in msgs if m.get_type() == "GPS_RAW_INT"]
    assert gps_rec[0] == pytest.approx(UTC0_S + 36004.85, abs=2e-3)
    # and the log reads back on navigation time, the same as a log of the fixed epoch
    c = read_tlog(path)
    assert [s.t_s for s in c.imu] == pytest.approx([t0 + 0.01 * k for k in range(200)] + [t0 + 2.0, t0 + 3.0],
                                                   abs=1e-9)
    assert [g.t_s for g in c.gps] == [t0 + 1.0, t0 + 2.0, t0 + 3.0]
    said = [x[2] for x in c.texts if x[2].startswith("tlog time:")]
    # the source said when it changes (the sample before the fix: 0.01 s before its UTC)
    assert said == ["tlog time: UTC from the system clock, 2025-12-25T10:00:05.000Z at t=0.000 s",
                    f"tlog time: UTC from the GPS, 2025-12-25T10:00:04.840Z at t={t0 + 0.99:.3f} s"]


def test_a_fix_near_midnight_takes_the_day_nearest_the_clock(tmp_path: Path) -> None:
    # the system clock at 00:00:02 on 2025-12-25, the fix says 23:59:59 (of the day before)
    bus = Bus()
    path = tmp_path / "run.tlog"
    rec = Recorder(bus, path, ORIGIN, utc_clock=lambda: UTC0_S + 2.0, nav_clock=lambda: 10.0)
    step(bus, 10.0)
    step(bus, 11.0, gps=(GpsFix(t_s=11.0, lat_deg=23.15, lon_deg=-82.36, fix_quality=1,
                                utc_time_s=86399.0),))
    rec.close()
    _, msgs = statustexts(path)
    last = [m for m in msgs if m.get_type() == "SYSTEM_TIME"][-1]
    assert (last.time_unix_usec - 1000 * last.time_boot_ms) / 1e6 == pytest.approx(UTC0_S - 1.0 - 11.0, abs=1e-3)


def test_a_clock_never_set_leaves_the_fixed_epoch_until_the_gps(tmp_path: Path) -> None:
    # a board without a real-time clock before NTP: 1970 plus its uptime
    bus = Bus()
    path = tmp_path / "run.tlog"
    rec = Recorder(bus, path, ORIGIN, utc_clock=lambda: 42.0, nav_clock=lambda: 5.0)
    step(bus, 5.0)
    step(bus, 6.0, gps=(GpsFix(t_s=6.0, lat_deg=23.15, lon_deg=-82.36, fix_quality=1, utc_time_s=36000.0),))
    step(bus, 7.0)
    rec.close()
    _, msgs = statustexts(path)
    hr = [m._timestamp for m in msgs if m.get_type() == "HIGHRES_IMU"]
    assert hr[0] == pytest.approx(1_704_067_200.0 + 5.0, abs=1e-5)  # the fixed epoch, no system-clock stamping
    st = [m for m in msgs if m.get_type() == "SYSTEM_TIME"]
    assert len(st) == 1  # the GPS's: navigation time 6 s is 10:00:00
    assert (st[0].time_unix_usec - 1000 * st[0].time_boot_ms) % 86_400_000_000 == (36_000 - 6) * 1_000_000
    assert hr[2] == pytest.approx(1_704_067_200.0 + 36000.0 + 1.0, abs=1e-5)  # 10:00:01, on the fixed epoch's day
    assert [g.t_s for g in read_tlog(path).gps] == [6.0]


def test_a_loop_flown_is_logged_arc_by_arc_after_its_items_outcome(tmp_path: Path) -> None:
    """GIVEN an item reached at the end of a loop (a crossing too short for its fillets) WHEN the recorder logs
    the mission's report THEN its outcome line and then one loop arc line per arc, which the run log reads back
    into the item's loop_arcs (the per-leg figures' loop)."""
    from app.guidance.fillet import arc_text
    from app.guidance.loop import make_uturn
    from app.mission import ItemReport, MissionOutput, MissionState
    from app.runlog import mission_outcome
    from drivers.vocab.messages import GuidanceReference, MissionCommand

    u = make_uturn((0.0, 0.0), (800.0, 0.0), (800.0, 300.0), (0.0, 300.0), 183.0)
    assert u is not None
    rep = ItemReport(12.0, 2, int(MissionCommand.NAV_WAYPOINT), "reached", 0.4, 10.0, None, u)
    ref = GuidanceReference(t_s=12.0, heading_ref_rad=0.0, depth_ref_m=0.0, thruster_on=True)
    mission = MissionOutput(12.0, MissionState.RUNNING, ref, None, 3, (), (rep,))
    bus = Bus()
    path = tmp_path / "run.tlog"
    rec = Recorder(bus, path, ORIGIN)
    out = TickOutput(t_s=12.0, command=ActuatorCommand(t_s=12.0, thruster_rpm=0.0, rudder_rad=0.0,
                                                       stern_plane_rad=0.0), nav={}, mission=mission, gps=None,
                     depth_m=math.nan)
    bus.publish(Topic.RECORD, TickRecord(imu=imu(12.0), gps=(), depth=(), out=out))
    bus.publish(Topic.MISSION, out)  # (the tick's output, as the vehicle service publishes it)
    step(bus, 12.01)
    rec.close()
    texts = [x[2] for x in read_tlog(path).texts if x[2].startswith("mission: item 2")]
    assert texts == ["mission: item 2 reached at t=12.00 s, closest 0.4 m",
                     *(arc_text(2, f, loop=True) for f in u.arcs)]
    item = mission_outcome(read_tlog(path).texts).items[0]
    assert item["seq"] == 2 and len(item["loop_arcs"]) == 4 and "arc" not in item
