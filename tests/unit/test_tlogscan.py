"""The bulk tlog scan decodes what pymavlink decodes, message for message: type, source, every field, the record's
timestamp; on the golden log and on a damaged copy of it.

pymavlink's tlog reader (``mavutil.mavlink_connection``) is the reference. On damage the two resynchronise
differently: pymavlink reads the next 8 bytes as a timestamp wherever a bad stretch left it, so after garbage
without a frame's shape, or after a frame cut short, it loses the record that follows too; the scan looks for the
next record that checks and keeps it. So on the damaged copy: every message pymavlink reads, the scan reads the
same (in order, equal); what only the scan reads is an intact record of the original, the one right after a
damage; and where pymavlink realigns at once (a flipped byte, a frame-shaped piece of garbage) the two agree
exactly.
"""

from __future__ import annotations

import lzma
import math
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

import drivers
from drivers.tlogscan import decoded_values, scan_tlog
from tools.analysis.golden import GOLDEN, LOG_XZ

pytestmark = pytest.mark.slow(s=40)  # pymavlink reads the golden log (127 000 records) in Python


def _golden() -> bytes:
    return lzma.decompress((GOLDEN / LOG_XZ).read_bytes())


def _pymavlink(path: Path) -> list[tuple[Any, ...]]:
    """(type, sysid, compid, timestamp, fields, frame bytes) of every message pymavlink's tlog reader decodes (not
    its BAD_DATA, nor its UNKNOWN_n: a frame of an id no dialect defines, taken without a CRC check)."""
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while (m := conn.recv_msg()) is not None:
            if m.get_type() == "BAD_DATA" or m.get_type().startswith("UNKNOWN_"):
                continue
            fields = {f: getattr(m, f) for f in m.get_fieldnames()}
            for f, v in fields.items():  # char arrays: the raw bytes up to the first zero, as the scan keeps them
                raw = getattr(m, f"_{f}_raw", None)
                if isinstance(v, str) and raw is not None:
                    fields[f] = bytes(raw).split(b"\0", 1)[0]
            out.append((m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m._timestamp, fields,
                        bytes(m.get_msgbuf())))
    finally:
        conn.close()
    return out


def _scanned(data: bytes) -> list[tuple[Any, ...]]:
    """The same tuples from the bulk scan (its tables, one per message type)."""
    s = scan_tlog(data)
    ids, sys_, comp = s.msgid.tolist(), s.sysid.tolist(), s.compid.tolist()
    times = (s.time_us().astype(np.float64) * 1.0e-6).tolist()  # pymavlink: tusec * 1.0e-6
    pos: dict[int, int] = {}
    tables = {i: s.table(i) for i in set(ids)}
    out = []
    for r, msgid in enumerate(ids):
        k = pos.get(msgid, 0)
        pos[msgid] = k + 1
        name = drivers.mavlink_extra.mavlink.mavlink_map[msgid].msgname
        frame = bytes(s.data[int(s.start[r]) + 8:int(s.end[r])])
        out.append((name, sys_[r], comp[r], times[r], decoded_values(tables[msgid], k), frame))
    return out


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def _same_message(ours: tuple[Any, ...], ref: tuple[Any, ...]) -> bool:
    if ours[:4] != ref[:4] or ours[5] != ref[5]:
        return False
    return set(ours[4]) == set(ref[4]) and all(_equal(ours[4][f], ref[4][f]) for f in ref[4])


def test_the_golden_log_decodes_as_pymavlink_decodes_it(tmp_path: Path) -> None:
    data = _golden()
    path = tmp_path / "run.tlog"
    path.write_bytes(data)
    ref = _pymavlink(path)
    ours = _scanned(data)
    s = scan_tlog(data)
    assert s.bad_stretches == 0 and s.stop == len(data) and not s.ends_in_garbage
    assert len(ours) == len(ref) > 100_000
    bad = [i for i, (a, b) in enumerate(zip(ours, ref, strict=True)) if not _same_message(a, b)]
    assert not bad, f"{len(bad)} messages differ, first {bad[0]}: {ours[bad[0]][:5]} against {ref[bad[0]][:5]}"


def _records(data: bytes) -> list[bytes]:
    """The complete records of the head of the golden log, split by the frames' lengths, each one that pymavlink
    parses (the file is intact)."""
    out, i = [], 0
    n = len(data)
    parser = mavutil.mavlink.MAVLink(None)
    while i + 12 <= n:
        v2 = data[i + 8] == 0xFD
        need = 8 + (12 if v2 else 8) + data[i + 9] + (13 if v2 and data[i + 10] & 1 else 0)
        if i + need > n:
            break
        rec = data[i:i + need]
        assert parser.parse_buffer(rec[8:]) is not None
        out.append(rec)
        i += need
    return out


def _damaged(recs: list[bytes], rng: random.Random) -> tuple[bytes, dict[str, list[int]]]:
    """The records with damage at chosen places: where (by record index) each kind went."""
    kinds = ("flip", "frame_garbage", "garbage", "cut")
    where: dict[str, list[int]] = {k: [] for k in kinds}
    out = bytearray()
    k = 0
    for i, rec in enumerate(recs):
        if i < 20 or i % 97 or i + 1 >= len(recs):
            out += rec
            continue
        kind = kinds[k % len(kinds)]
        k += 1
        where[kind].append(i)
        if kind == "flip":  # a payload or CRC byte flipped: the CRC fails
            b = bytearray(rec)
            b[rng.randrange(18, len(b))] ^= 1 << rng.randrange(8)
            out += b
        elif kind == "frame_garbage":  # a record-shaped piece of garbage (a frame whose CRC fails), then the record
            junk = bytes(rng.randrange(256) for _ in range(30))
            out += rec[:8] + bytes((0xFD, len(junk), 0, 0, 0, 1, 1, 30, 0, 0)) + junk + b"\0\0" + rec
        elif kind == "garbage":  # bytes between two records
            out += bytes(rng.choice((0x00, 0x55, 0xAA, 0x13)) for _ in range(rng.randrange(1, 40))) + rec
        else:  # the record's frame cut short
            out += rec[:rng.randrange(9, len(rec) - 1)]
    return bytes(out), where


def test_a_damaged_log_keeps_what_pymavlink_keeps_and_invents_nothing(tmp_path: Path) -> None:
    recs = _records(_golden()[:2_000_000])[:6000]
    data, where = _damaged(recs, random.Random(7))
    path = tmp_path / "damaged.tlog"
    path.write_bytes(data)
    ref = _pymavlink(path)
    ours = _scanned(data)
    s = scan_tlog(data)
    n_damage = sum(len(v) for v in where.values())
    assert n_damage >= 40 and s.bad_stretches == n_damage
    # every message pymavlink reads, the scan reads, in order and equal
    j = 0
    matched: set[int] = set()
    for m in ref:
        while j < len(ours) and not _same_message(ours[j], m):
            j += 1
        assert j < len(ours), f"pymavlink's {m[:4]} is not in the scan's reading (in order)"
        matched.add(j)
        j += 1
    # the scan invents nothing: each message it reads is a record of the original (intact, in order); it loses
    # only the damaged ones (a flipped byte, a cut frame)
    frames = [r[8:] for r in recs]
    lost = set(where["flip"]) | set(where["cut"])
    assert [o[5] for o in ours] == [f for i, f in enumerate(frames) if i not in lost]
    # what the scan reads beyond pymavlink are records just after garbage without a frame's shape or a cut
    # frame: pymavlink reads the 8 bytes where it lands as the next record's timestamp and loses one record or a
    # run of them there until it happens to land on a record's start again (up to 6 on the golden log's bytes;
    # how many depends on the bytes that follow, so up to 8 allowed); where it realigns at once (a flipped byte,
    # frame-shaped garbage) the two read the same
    kept = [i for i in range(len(frames)) if i not in lost]
    extra = [kept[k] for k in range(len(ours)) if k not in matched]
    losing = sorted(where["garbage"] + where["cut"])
    assert extra and all(any(0 <= i - d <= 8 for d in losing) for i in extra), (extra[:10], losing[:10])
    assert len(extra) <= 8 * len(losing)


def test_flipped_bytes_and_frame_shaped_garbage_read_the_same_in_both(tmp_path: Path) -> None:
    recs = _records(_golden()[:1_000_000])[:3000]
    rng = random.Random(3)
    out = bytearray()
    for i, rec in enumerate(recs):
        if i % 53 == 0 and i:
            b = bytearray(rec)
            b[rng.randrange(18, len(b))] ^= 0x10
            out += b
        elif i % 41 == 0 and i:
            junk = bytes(rng.randrange(256) for _ in range(20))
            out += rec[:8] + bytes((0xFD, len(junk), 0, 0, 0, 1, 1, 30, 0, 0)) + junk + b"\0\0" + rec
        else:
            out += rec
    path = tmp_path / "flipped.tlog"
    path.write_bytes(bytes(out))
    ref = _pymavlink(path)
    ours = _scanned(bytes(out))
    assert len(ours) == len(ref) < len(recs)
    assert all(_same_message(a, b) for a, b in zip(ours, ref, strict=True))


def test_a_cut_last_record_ends_the_scan_where_the_complete_records_end() -> None:
    recs = _records(_golden()[:200_000])[:50]
    data = b"".join(recs)
    s = scan_tlog(data[:-5])
    assert len(s) == 49 and s.stop == len(data) - len(recs[-1]) and s.bad_stretches == 0
    assert s.end_of_good == s.stop


def test_a_last_record_cut_anywhere_is_cut_short_not_damage() -> None:
    """Cut in its timestamp, at its start byte, inside its header or its payload: the scan ends where the complete
    records end and counts no damage (a header cut at the end once read as a damaged stretch)."""
    recs = _records(_golden()[:200_000])[:50]
    data = b"".join(recs)
    first = len(data) - len(recs[-1])
    for keep in range(len(recs[-1])):
        s = scan_tlog(data[:first + keep])
        assert (len(s), s.stop, s.bad_stretches, s.ends_in_garbage) == (49, first, 0, False), keep
