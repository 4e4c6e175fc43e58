"""A vehicle's tlog, stamped with UTC, replays as the same log on the fixed epoch: GIVEN the golden SITL log
with its records moved onto UTC the way the vehicle's recorder writes them (a SYSTEM_TIME from the samples'
component saying the UTC of a navigation time, all later records moved by it; a second one mid-run, as when
the GPS's UTC replaces the system clock's; the ground-station traffic on link numbers), WHEN it is replayed,
THEN the MA-INS gives the golden expected estimate and the log's own onboard estimate, sample for sample."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from app.replay import load_run, replay
from drivers.tlog import COMP_SAMPLES, COMP_TRUTH, TLOG_EPOCH_US, TLOG_SYSID
from drivers.tlogscan import scan_tlog
from tools.analysis.golden import EXPECTED, FIELDS, GOLDEN, arrays_of, unpack

pytestmark = pytest.mark.slow(s=40)  # one replay of the golden log
UTC_AT_0_US = [1_766_653_205_250_000, 1_766_653_205_617_000]  # 2025-12-25T09:00:05.25Z, then 0.367 s later
SWITCH_AT = 60.0  # s of navigation time: where the second mapping starts (an AHRS sample's first record)


def system_time(mav: mav2.MAVLink, epoch_us: int, t_s: float) -> bytes:
    boot_ms = int(t_s * 1000)
    return bytes(mav2.MAVLink_system_time_message(epoch_us + boot_ms * 1000, boot_ms).pack(mav))


def restamp(src: Path, dst: Path) -> int:
    """``src``'s records on UTC as above; returns how many records carry a link number."""
    data = src.read_bytes()
    mav = mav2.MAVLink(None, srcSystem=TLOG_SYSID, srcComponent=COMP_SAMPLES)
    out = bytearray()
    start = 0
    epoch = None
    linked = 0
    scan = scan_tlog(data)
    assert scan.bad_stretches == 0  # the golden log has no damage
    for msgid, sysid, compid, end in zip(scan.msgid.tolist(), scan.sysid.tolist(), scan.compid.tolist(),
                                         scan.end.tolist(), strict=True):
        us = int.from_bytes(data[start:start + 8], "big")
        t_s = (us - TLOG_EPOCH_US) / 1e6
        if epoch is None or (epoch == UTC_AT_0_US[0] and t_s >= SWITCH_AT and msgid == mav2.MAVLINK_MSG_ID_HIGHRES_IMU):
            epoch = UTC_AT_0_US[0] if epoch is None else UTC_AT_0_US[1]
            out += (epoch + us - TLOG_EPOCH_US).to_bytes(8, "big") + system_time(mav, epoch, t_s)
        link = 0
        if compid < COMP_TRUTH:  # the ground-station face's traffic (component 1): on a link number
            link = 1 + (sysid % 3)
            linked += 1
        out += (epoch + us - TLOG_EPOCH_US + link).to_bytes(8, "big") + data[start + 8:end]
        start = end
    assert start == len(data)
    dst.write_bytes(bytes(out))
    return linked


def test_a_utc_stamped_golden_log_replays_to_the_same_estimate(tmp_path: Path) -> None:
    log = unpack(GOLDEN, tmp_path / "fixed")
    utc_dir = tmp_path / "utc"
    utc_dir.mkdir()
    (utc_dir / "config.json").write_bytes((log.parent / "config.json").read_bytes())
    linked = restamp(log, utc_dir / "run.tlog")
    assert linked > 100  # the ground-station traffic moved onto link numbers too
    # the records are on UTC as MAVExplorer shows them: the first at 09:00:05.25 on 2025-12-25
    conn = mavutil.mavlink_connection(str(utc_dir / "run.tlog"))
    first = conn.recv_match(type="HIGHRES_IMU")
    conn.close()
    assert first is not None and abs(first._timestamp - UTC_AT_0_US[0] / 1e6) < 200.0
    # WHEN replayed THEN the expected estimate (as the golden test's 1e-9 m) and the onboard one, exactly
    inp = load_run(utc_dir / "run.tlog")
    res = replay(inp)
    expected = dict(np.load(GOLDEN / EXPECTED))
    got = arrays_of(res)
    assert set(expected) == set(FIELDS)
    assert np.array_equal(got["t_s"], expected["t_s"])
    assert float(np.nanmax(np.hypot(got["north_m"] - expected["north_m"], got["east_m"] - expected["east_m"]))) <= 1e-9
    d = res.diffs["mains"]
    assert d.compared > 14000 and d.identical, d
    assert len(res.current_ids) == 1
