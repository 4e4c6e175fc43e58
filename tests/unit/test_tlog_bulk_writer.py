"""The writer's bulk packing: the per-sample records, queued and packed together, are the frames pymavlink packs
for the same messages, byte for byte; pymavlink's mavutil (mavlogdump, MAVExplorer) reads back every record, each
holding what was recorded; and the recorder's log of a run reads back to the samples it was given."""

from __future__ import annotations

import dataclasses
import math
import random
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

import drivers.tlog as tlog
from app.services.bus import Bus
from app.services.recorder import Recorder
from drivers.tlog import (
    COMP_NAV_FIRST,
    COMP_SAMPLES,
    QUEUED_ENTRIES,
    TLOG_EPOCH_US,
    CommandColumns,
    ImuColumns,
    TlogWriter,
    read_tlog,
)
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, DepthSample, GpsFix, ImuSample, NavEstimate

pytestmark = pytest.mark.portable

ORIGIN = Origin(23.15, -82.36)


def f32(x: float) -> float:
    return float(np.float32(x))


def samples(n: int, seed: int = 1, jitter_s: float = 0.0) -> list[SimpleNamespace]:
    """``n`` AHRS steps as the recorder gets them: a sample, its command, two strategies' estimates, a depth
    every 10th, a fix every 50th (some values awkward: large, tiny, negative zero, a lat/lon unknown); the times
    on the record-time grid, or off it by up to ``jitter_s``."""
    rng = random.Random(seed)

    def r(scale: float = 1.0) -> float:
        return rng.uniform(-scale, scale)

    out = []
    for k in range(n):
        t = k * 10_000 / 1e6 + jitter_s * rng.random()
        q = np.array([1.0, r(0.1), r(0.1), r(1.0)])
        q /= np.linalg.norm(q)
        s = ImuSample(t_s=t, quat_wxyz=tuple(q.tolist()), roll_rad=r(0.3), pitch_rad=-0.0 if k == 3 else r(0.3),
                      heading_rad=r(math.pi), gyro_frd_radps=(r(0.1), r(0.1), r(0.5)),
                      accel_frd_mps2=(r(1.0), r(1.0), -9.81 + r(0.1)), free_accel_ned_mps2=(r(0.1), 1e-30, r(0.1)),
                      mag_frd=(r(0.5), r(0.5), r(0.5)), status_word=rng.randrange(2**32),
                      packet_counter=k & 0xFFFF, sample_time_fine=rng.randrange(2**32))
        cmd = ActuatorCommand(t_s=t, thruster_rpm=1000.0 + r(500.0), rudder_rad=r(0.5), stern_plane_rad=r(0.3),
                              thruster_on=k % 7 != 0)
        nav = {}
        for name in ("mains", "baseline"):
            nav[name] = NavEstimate(t_s=t, strategy=name, north_m=r(3000.0), east_m=r(3000.0), heading_rad=r(4.0),
                                    u_mps=r(2.0), v_mps=r(0.2), r_radps=r(0.1), current_speed_mps=abs(r(0.5)),
                                    current_dir_rad=r(3.0), std_north_m=abs(r(5.0)), std_east_m=abs(r(5.0)),
                                    down_m=r(10.0), lat_deg=float("nan") if k % 20 == 0 else 23.15 + r(0.01),
                                    lon_deg=-82.36 + r(0.01), health=rng.randrange(16))
        depth = (DepthSample(t_s=t, depth_m=r(20.0)),) if k % 10 == 0 else ()
        gps = (GpsFix(t_s=t, lat_deg=23.15 + r(0.01), lon_deg=-82.36 + r(0.01), num_sats=9, hdop=0.9,
                      utc_time_s=43200.0 + t),) if k % 50 == 0 else ()
        out.append(SimpleNamespace(imu=s, gps=gps, depth=depth, out=SimpleNamespace(command=cmd, nav=nav)))
    return out


def mavutil_messages(path: Path) -> list[object]:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while (m := conn.recv_msg()) is not None:
            out.append(m)
    finally:
        conn.close()
    return out


def test_bulk_packed_records_are_pymavlinks_frames(tmp_path: Path) -> None:
    """GIVEN more steps than the writer queues at once (several bulk packs, a flush between) WHEN mavutil reads
    the file THEN every record decodes, and each frame is the one pymavlink packs from the decoded message
    with the frame's own sequence number and source."""
    steps = samples(QUEUED_ENTRIES // 2, jitter_s=1e-6)
    path = tmp_path / "w.tlog"
    with TlogWriter(path, origin=ORIGIN) as w:
        for k, st in enumerate(steps):
            for d in st.depth:
                w.write_depth(d)
            for g in st.gps:
                w.write_gps(g)
            w.write_imu(st.imu)
            w.write_command(st.out.command)
            for e in st.out.nav.values():
                w.write_nav(e, full=k % 10 == 0)
            if k == 37:
                w.flush()
    msgs = mavutil_messages(path)
    assert len(msgs) == w.records and not [m for m in msgs if m.get_type() == "BAD_DATA"]
    for m in msgs:
        h = m.get_header()
        mav = mav2.MAVLink(None, srcSystem=h.srcSystem, srcComponent=h.srcComponent)
        mav.seq = h.seq
        fields = [getattr(m, "_" + f + "_raw", getattr(m, f)) for f in m.get_fieldnames()]
        again = mav2.mavlink_map[h.msgId](*fields)
        assert bytes(again.pack(mav)) == bytes(m.get_msgbuf()), m.get_type()
    # sequence numbers count on per component, in file order
    seqs: dict[int, list[int]] = {}
    for m in msgs:
        seqs.setdefault(m.get_srcComponent(), []).append(m.get_seq())
    for comp, s in seqs.items():
        assert s == [k % 256 for k in range(len(s))], comp


def test_mavutil_reads_back_what_the_recorder_recorded(tmp_path: Path) -> None:
    """GIVEN the recorder writing steps (AHRS samples, commands, two strategies, depths, fixes) WHEN mavutil
    reads its log THEN each sample's messages hold the recorded values (float32 where MAVLink has float32),
    stamped with the sample's time; and read_tlog gives the steps back (the tick's inputs to the bit where the
    log keeps them so)."""
    steps = samples(300, seed=2)
    path = tmp_path / "run.tlog"
    rec = Recorder(Bus(), path, ORIGIN)
    for st in steps:
        rec._write_step(st)
    rec.close()
    msgs = mavutil_messages(path)
    assert len(msgs) == rec.writer.records and not [m for m in msgs if m.get_type() == "BAD_DATA"]
    by = {}
    for m in msgs:
        by.setdefault((m.get_type(), m.get_srcComponent()), []).append(m)
    hr, att, aq = (by[(t, COMP_SAMPLES)] for t in ("HIGHRES_IMU", "ATTITUDE", "ATTITUDE_QUATERNION"))
    act = by[("ACTUATOR_CONTROL_TARGET", COMP_SAMPLES)]
    assert len(hr) == len(att) == len(aq) == len(act) == len(steps)
    for st, h, a, q, c in zip(steps, hr, att, aq, act, strict=True):
        s, cmd = st.imu, st.out.command
        us = TLOG_EPOCH_US + round(s.t_s * 1e6 / 4) * 4
        assert h.time_usec == us and abs(h._timestamp - us / 1e6) < 1e-6
        assert [h.xacc, h.yacc, h.zacc] == [f32(v) for v in s.accel_frd_mps2]
        assert [h.xgyro, h.ygyro, h.zgyro] == [f32(v) for v in s.gyro_frd_radps]
        assert [h.xmag, h.ymag, h.zmag] == [f32(v) for v in s.mag_frd] and h.fields_updated == 0x1FF
        assert [a.roll, a.pitch, a.yaw] == [f32(s.roll_rad), f32(s.pitch_rad), f32(s.heading_rad)]
        assert [q.q1, q.q2, q.q3, q.q4] == [f32(v) for v in s.quat_wxyz]
        assert c.controls[:4] == [f32(cmd.rudder_rad), f32(cmd.stern_plane_rad), f32(cmd.thruster_rpm),
                                  1.0 if cmd.thruster_on else 0.0]
    for i, name in enumerate(("mains", "baseline")):
        lpn = by[("LOCAL_POSITION_NED", COMP_NAV_FIRST + i)]
        gpi = by[("GLOBAL_POSITION_INT", COMP_NAV_FIRST + i)]
        nvf = by[("NAMED_VALUE_FLOAT", COMP_NAV_FIRST + i)]
        assert len(lpn) == len(steps) and len(nvf) == 2 * len(steps[::10])
        assert len(gpi) == sum(1 for st in steps[::10] if math.isfinite(st.out.nav[name].lat_deg))
        for st, m in zip(steps, lpn, strict=True):
            e = st.out.nav[name]
            assert [m.x, m.y, m.z] == [f32(e.north_m), f32(e.east_m), f32(e.down_m)]
    depth = by[("SCALED_PRESSURE", COMP_SAMPLES)]
    assert len(depth) == len(steps[::10])
    back = read_tlog(path, steps=True)
    assert len(back.steps) == len(steps)
    for b, st in zip(back.steps, steps, strict=True):
        s = st.imu  # the tick's inputs to the bit where the log keeps them so (the replay's), float32 the rest
        assert (b.imu.t_s, b.imu.quat_wxyz, b.imu.roll_rad, b.imu.pitch_rad, b.imu.heading_rad) == (
            s.t_s, s.quat_wxyz, s.roll_rad, s.pitch_rad, s.heading_rad)
        assert (b.imu.status_word, b.imu.packet_counter, b.imu.sample_time_fine) == (
            s.status_word, s.packet_counter, s.sample_time_fine)
        assert b.imu.accel_frd_mps2 == tuple(f32(v) for v in s.accel_frd_mps2)
        assert b.imu.free_accel_ned_mps2 == tuple(f32(v) for v in s.free_accel_ned_mps2)
        assert b.command == st.out.command
        assert len(b.depth) == len(st.depth) and all(abs(x.depth_m - y.depth_m) < 1e-4
                                                     for x, y in zip(b.depth, st.depth, strict=True))
        assert [(g.lat_deg, g.lon_deg, g.t_s) for g in b.gps] == [(g.lat_deg, g.lon_deg, g.t_s) for g in st.gps]
    per = back.nav_by_strategy()
    for name in ("mains", "baseline"):
        got = per[name]
        assert len(got) == len(steps)
        for st, g in zip(steps, got, strict=True):
            e = st.out.nav[name]
            assert abs(g.t_s - e.t_s) <= 2e-6 and g.health == e.health
            assert abs(g.north_m - e.north_m) < 1e-9 and abs(g.east_m - e.east_m) < 1e-9
            assert (g.u_mps, g.std_north_m, g.current_speed_mps) == (f32(e.u_mps), f32(e.std_north_m),
                                                                     f32(e.current_speed_mps))


def test_imu_with_commands_in_batches_writes_the_per_call_bytes(tmp_path: Path) -> None:
    """GIVEN the same samples, commands in force and fixes between them WHEN written by write_imu_with_commands
    in stretches (an import's way) and by write_imu / write_command per sample (the command at the sample's
    time) THEN the files are the same bytes: stamps, sequence numbers (past 256), UTC stamping after set_utc,
    and a batch of a time that is not finite refused as write_imu refuses it."""
    steps = samples(3 * QUEUED_ENTRIES, seed=3, jitter_s=1e-6)
    in_force = [steps[max(k - k % 7, 0)].out.command for k in range(len(steps))]  # a command held for 7 samples
    per_call, batched = tmp_path / "a.tlog", tmp_path / "b.tlog"
    with TlogWriter(per_call, origin=ORIGIN) as w:
        for k, st in enumerate(steps):
            if k == 100:
                w.set_utc(st.imu.t_s, 1_717_236_000.0 + st.imu.t_s)
            for g in st.gps:
                w.write_gps(g)
            w.write_imu(st.imu)
            c = in_force[k]
            w.write_command(ActuatorCommand(t_s=st.imu.t_s, thruster_rpm=c.thruster_rpm, rudder_rad=c.rudder_rad,
                                            stern_plane_rad=c.stern_plane_rad, thruster_on=c.thruster_on))
    with TlogWriter(batched, origin=ORIGIN) as w:
        start = 0
        for k, st in enumerate(steps):
            if k == 100 or st.gps:
                w.write_imu_with_commands([s.imu for s in steps[start:k]], in_force[start:k])
                start = k
            if k == 100:
                w.set_utc(st.imu.t_s, 1_717_236_000.0 + st.imu.t_s)
            for g in st.gps:
                w.write_gps(g)
        w.write_imu_with_commands([s.imu for s in steps[start:]], in_force[start:])
    assert per_call.read_bytes() == batched.read_bytes()
    bad = ImuSample(t_s=math.nan, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                    gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, 0.0))
    with TlogWriter(tmp_path / "c.tlog") as w, pytest.raises(ValueError, match="t_s must be finite"):
        w.write_imu_with_commands([steps[0].imu, bad], in_force[:2])


@pytest.mark.parametrize("pack", [7, 8192])
def test_ticks_from_columns_write_the_per_call_bytes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     pack: int) -> None:
    """GIVEN samples, the commands in force and fixes placed among them (before the first sample, two before one
    sample, one placed before an earlier one's place, after the last) WHEN written by write_ticks from columns
    (packed a few samples at a time and in one pack) and by write_gps / write_imu / write_command per call
    THEN the files are the same bytes, records and sequence numbers after them included; ImuColumns iterates
    to the samples it was made of; a time that is not finite is refused as write_imu refuses it."""
    monkeypatch.setattr(tlog, "TICKS_PER_PACK", pack)
    steps = samples(700, seed=5, jitter_s=1e-6)
    imu = [s.imu for s in steps]
    cmds = [steps[max(k - k % 5, 0)].out.command for k in range(len(steps))]
    places = [0, 0, 3, 3, 120, 100, 699, 700]  # 100 after 120: goes where the 120 went
    fixes = [g for s in steps for g in s.gps][:len(places)]
    assert len(fixes) == len(places)
    per_call, columns = tmp_path / "a.tlog", tmp_path / "b.tlog"
    with TlogWriter(per_call, origin=ORIGIN) as w:
        w.write_text(0.0, 6, "before")
        start = 0
        for k, at in enumerate([*places, len(imu)]):
            for s, c in zip(imu[start:at], cmds[start:at], strict=True):
                w.write_imu(s)
                w.write_command(ActuatorCommand(t_s=s.t_s, thruster_rpm=c.thruster_rpm, rudder_rad=c.rudder_rad,
                                                stern_plane_rad=c.stern_plane_rad, thruster_on=c.thruster_on))
            start = max(start, at)
            if k < len(fixes):
                w.write_gps(fixes[k])
        w.write_text(9.0, 6, "after")
    cols = ImuColumns.of(imu)
    assert list(cols) == imu and cols[3] == imu[3] and list(cols[10:20]) == imu[10:20]
    with TlogWriter(columns, origin=ORIGIN) as w:
        w.write_text(0.0, 6, "before")
        w.write_ticks(cols, CommandColumns.of(cmds), fixes, np.array(places))
        w.write_text(9.0, 6, "after")
    assert per_call.read_bytes() == columns.read_bytes()
    bad = ImuColumns.of([imu[0], dataclasses.replace(imu[1], t_s=math.nan)])
    with TlogWriter(tmp_path / "c.tlog") as w, pytest.raises(ValueError, match="t_s must be finite"):
        w.write_ticks(bad, CommandColumns.of(cmds[:2]), [], np.zeros(0, dtype=np.int64))
