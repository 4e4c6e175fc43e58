"""A tlog's records found and decoded in bulk: one compiled pass over the bytes, then numpy per message type.

A tlog record is an 8-byte big-endian timestamp (us) and one MAVLink frame (``drivers.tlog``). ``scan_tlog``
walks the file once (numba): at each record it reads the frame's header, checks its CRC-16/MCRF4XX with the
message's CRC extra (from pymavlink's message classes) and notes where the frame's payload is. MAVLink 2
frames (signatures stepped over, unchecked: the tlog is not a link) and MAVLink 1 frames. A record that does
not check (a bad CRC, an unknown message id, flags pymavlink refuses, garbage) starts a damaged stretch: the
scan looks for the next record byte by byte (the next place where an 8-byte time is followed by a start
byte and a frame that checks); each stretch counts once, whatever its length, and is never fatal. A record
cut off by the end of the file, in its header or after it, ends the scan (``stop``: where the complete records
end).

``TlogScan.table(msgid)`` then decodes every frame of one message type at once into a numpy structured
array whose fields are pymavlink's, in wire order, with their types and array lengths (``message_dtype``);
MAVLink 2's trailing zero bytes, trimmed on the wire, are put back. The values are the ones pymavlink's
``decode`` gives (tests/unit/test_tlogscan.py holds them equal on the golden log and on a damaged copy),
without a Python object per message: an hour of 100 Hz data is about 3 million records.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numba
import numpy as np

from drivers.mavframe import CRC_TABLE as _CRC_TABLE  # CRC-16/MCRF4XX's byte table
from drivers.mavlink_extra import mavlink as mav2  # the dialect the app writes with, extra messages registered

STX_V2 = mav2.PROTOCOL_MARKER_V2
STX_V1 = mav2.PROTOCOL_MARKER_V1
HEADER_LEN_V2 = mav2.HEADER_LEN_V2  # start byte included
HEADER_LEN_V1 = mav2.HEADER_LEN_V1
SIGNATURE_LEN = mav2.MAVLINK_SIGNATURE_BLOCK_LEN
IFLAG_SIGNED = mav2.MAVLINK_IFLAG_SIGNED
CRC_LEN = 2
TIME_LEN = 8  # the record's big-endian microseconds
# the header bytes after the start byte (MAVLink 2: len, incompat, compat, seq, sysid, compid, msgid x3;
# MAVLink 1: len, seq, sysid, compid, msgid)
_V2_LEN, _V2_INCOMPAT, _V2_SEQ, _V2_SYS, _V2_COMP, _V2_ID = 1, 2, 4, 5, 6, 7
_V1_LEN, _V1_SEQ, _V1_SYS, _V1_COMP, _V1_ID = 1, 2, 3, 4, 5
_UNKNOWN = -1

# the columns of the scan's frame table (one row per record that checks)
F_START, F_PAYLOAD, F_LEN, F_MSGID, F_SYS, F_COMP, F_SEQ, F_END, F_VERSION, F_TIME = range(10)
_N_COLS = 10  # F_TIME: the record's 8-byte timestamp, its 64 bits as int64 (``TlogScan.time_us`` reads them)

_C_TYPES = {"uint8_t": "u1", "int8_t": "i1", "uint16_t": "<u2", "int16_t": "<i2", "uint32_t": "<u4",
            "int32_t": "<i4", "uint64_t": "<u8", "int64_t": "<i8", "float": "<f4", "double": "<f8"}


@cache
def _tables() -> tuple[np.ndarray, np.ndarray]:
    """Per message id (up to the largest the dialect knows): its CRC extra (-1: unknown) and wire size."""
    ids = mav2.mavlink_map
    crc = np.full(max(ids) + 1, _UNKNOWN, dtype=np.int64)
    size = np.zeros(max(ids) + 1, dtype=np.int64)
    for msgid, cls in ids.items():
        crc[msgid] = cls.crc_extra
        size[msgid] = cls.unpacker.size
    return crc, size


@cache
def message_dtype(msgid: int, size: int | None = None) -> np.dtype:
    """The packed little-endian numpy dtype of a message's payload, from pymavlink's class: its fields in wire
    order (``ordered_fieldnames``), arrays as subarrays, char arrays as bytes. ``size``: only the first
    ``size`` bytes (the fields within them, an array cut to its elements within them): a reader that needs
    the head of a large message (DEBUG_FLOAT_ARRAY's first floats of 58) moves that much only."""
    cls = mav2.mavlink_map[msgid]
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    parts: list[Any] = []
    offset = 0
    limit = cls.unpacker.size if size is None else min(size, cls.unpacker.size)
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        t = types[name]
        if t == "char":
            item, count = np.dtype(f"S{max(n, 1)}"), 1
        else:
            item, count = np.dtype(_C_TYPES[t]), max(n, 1)
        fit = min(count, (limit - offset) // item.itemsize)
        if fit <= 0:
            break
        parts.append((name, item, (fit,)) if n and t != "char" else (name, item))
        offset += fit * item.itemsize
        if fit < count:
            break
    dt = np.dtype(parts)
    if size is None and dt.itemsize != cls.unpacker.size:  # pragma: no cover - a dialect this does not understand
        raise AssertionError(f"{cls.msgname}: dtype of {dt.itemsize} bytes, pymavlink packs {cls.unpacker.size}")
    return dt


@numba.njit(cache=True, nogil=True)
def _crc_ok(data: np.ndarray, first: int, stop: int, extra: int, want: int, table: np.ndarray) -> bool:
    """CRC-16/MCRF4XX of ``data[first:stop]`` then the CRC extra, against ``want``."""
    crc = np.int64(0xFFFF)
    for k in range(first, stop):
        crc = (crc >> 8) ^ table[(crc ^ data[k]) & 0xFF]
    crc = (crc >> 8) ^ table[(crc ^ extra) & 0xFF]
    return crc == want


@numba.njit(cache=True, nogil=True)
def _scan(data: np.ndarray, crc_extra: np.ndarray, table: np.ndarray,
          out: np.ndarray) -> tuple[np.ndarray, int, int, int, int]:
    """The records of ``data`` that check, in order, as rows of ``out`` (grown as needed); then the number of
    rows, of damaged stretches, where the complete records end, and whether the file ends in a damaged one."""
    n = data.shape[0]
    n_known = crc_extra.shape[0]
    rows = 0
    bad = 0
    in_garbage = False
    i = 0
    while i + TIME_LEN + 1 <= n:
        j = i + TIME_LEN
        stx = data[j]
        ok = False
        end = -1
        hdr = 0
        msgid = 0
        length = 0
        # a start byte whose header the data's end cuts is a record cut short, as one whose payload it cuts (a
        # capture or a chunk of a file read in pieces ends anywhere): not damage
        header_cut = (stx == STX_V2 and j + HEADER_LEN_V2 > n) or (stx == STX_V1 and j + HEADER_LEN_V1 > n)
        if stx == STX_V2 and j + HEADER_LEN_V2 <= n:
            length = np.int64(data[j + _V2_LEN])
            incompat = data[j + _V2_INCOMPAT]
            hdr = HEADER_LEN_V2
            end = j + HEADER_LEN_V2 + length + CRC_LEN + (SIGNATURE_LEN if incompat & IFLAG_SIGNED else 0)
            if end <= n:
                msgid = (np.int64(data[j + _V2_ID]) | (np.int64(data[j + _V2_ID + 1]) << 8)
                         | (np.int64(data[j + _V2_ID + 2]) << 16))
                if msgid < n_known and crc_extra[msgid] != _UNKNOWN and (incompat & ~IFLAG_SIGNED) == 0:
                    c = j + HEADER_LEN_V2 + length
                    ok = _crc_ok(data, j + 1, c, crc_extra[msgid], np.int64(data[c]) | (np.int64(data[c + 1]) << 8),
                                  table)
        elif stx == STX_V1 and j + HEADER_LEN_V1 <= n:
            length = np.int64(data[j + _V1_LEN])
            hdr = HEADER_LEN_V1
            end = j + HEADER_LEN_V1 + length + CRC_LEN
            if end <= n:
                msgid = np.int64(data[j + _V1_ID])
                if crc_extra[msgid] != _UNKNOWN:
                    c = j + HEADER_LEN_V1 + length
                    ok = _crc_ok(data, j + 1, c, crc_extra[msgid], np.int64(data[c]) | (np.int64(data[c + 1]) << 8),
                                  table)
        if (end > n or header_cut) and not in_garbage:
            break  # the last record is cut off (within a damaged stretch, a start byte is only a candidate)
        if ok:
            if rows == out.shape[0]:
                grown = np.empty((2 * rows + 1024, out.shape[1]), dtype=out.dtype)
                grown[:rows] = out[:rows]
                out = grown
            r = out[rows]
            r[F_START] = i
            r[F_PAYLOAD] = j + hdr
            r[F_LEN] = length
            r[F_MSGID] = msgid
            r[F_END] = end
            if stx == STX_V2:
                r[F_SYS], r[F_COMP], r[F_SEQ] = data[j + _V2_SYS], data[j + _V2_COMP], data[j + _V2_SEQ]
                r[F_VERSION] = 2
            else:
                r[F_SYS], r[F_COMP], r[F_SEQ] = data[j + _V1_SYS], data[j + _V1_COMP], data[j + _V1_SEQ]
                r[F_VERSION] = 1
            t = np.uint64(0)
            for k in range(TIME_LEN):
                t = (t << np.uint64(8)) | np.uint64(data[i + k])
            r[F_TIME] = np.int64(t)  # the bits (a time past 2**63 wraps: time_us views them as unsigned)
            rows += 1
            in_garbage = False
            i = end
            continue
        if not in_garbage:
            bad += 1
            in_garbage = True
        # resynchronise: the next byte from which a record (8-byte time, then a start byte) could begin
        k = i + 1
        while k + TIME_LEN + 1 <= n and data[k + TIME_LEN] != STX_V2 and data[k + TIME_LEN] != STX_V1:
            k += 1
        i = k
    return out, rows, bad, i, 1 if in_garbage else 0


@dataclass
class TlogScan:
    """The records of one tlog that check, in file order (``frames``: one row per record, columns ``F_*``),
    and what the scan met: damaged stretches skipped, where the complete records end."""

    data: np.ndarray  # the file's bytes (uint8)
    frames: np.ndarray  # int64 (records, _N_COLS)
    bad_stretches: int
    stop: int  # where the complete records end (the file's size when none is cut)
    ends_in_garbage: bool
    _tables: dict[tuple[int, int | None], np.ndarray] = field(default_factory=dict, repr=False)
    _rows: dict[int, np.ndarray] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    @property
    def msgid(self) -> np.ndarray:
        return self.frames[:, F_MSGID]

    @property
    def sysid(self) -> np.ndarray:
        return self.frames[:, F_SYS]

    @property
    def compid(self) -> np.ndarray:
        return self.frames[:, F_COMP]

    @property
    def end(self) -> np.ndarray:
        return self.frames[:, F_END]

    @property
    def start(self) -> np.ndarray:
        return self.frames[:, F_START]

    @property
    def end_of_good(self) -> int:
        """Where the last record that checks ends, or the scan's stop when no damage comes after it."""
        if not self.ends_in_garbage:
            return self.stop
        return int(self.frames[-1, F_END]) if len(self) else 0

    def time_us(self) -> np.ndarray:
        """The records' 8-byte big-endian timestamps (uint64, link bits included)."""
        return self.frames[:, F_TIME].view(np.uint64)

    def rows_of(self, msgid: int) -> np.ndarray:
        """The frame rows of one message id, in file order."""
        got = self._rows.get(msgid)
        if got is None:
            got = self._rows[msgid] = np.flatnonzero(self.frames[:, F_MSGID] == msgid)
        return got

    def table(self, msgid: int, rows: np.ndarray | None = None, size: int | None = None) -> np.ndarray:
        """The payloads of ``rows`` (frame rows of ``msgid``, in order; default: all of them) as
        ``message_dtype(msgid, size)`` records, each zero-padded to the full size (MAVLink 2 trims trailing
        zeros; longer payloads are cut, as pymavlink does). Each message type is decoded once, on first use."""
        full = self._tables.get((msgid, size))
        if full is None:
            dt = message_dtype(msgid, size)
            buf = _gather(self.data, self.frames, self.rows_of(msgid), dt.itemsize)
            full = self._tables[(msgid, size)] = buf.view(dt).ravel()
        if rows is None:
            return full
        return full[np.searchsorted(self.rows_of(msgid), rows)]


@numba.njit(cache=True, nogil=True)
def _gather(data: np.ndarray, frames: np.ndarray, rows: np.ndarray, size: int) -> np.ndarray:
    """The payloads of frame ``rows`` into rows of ``size`` bytes, zero-padded or cut."""
    out = np.zeros((rows.shape[0], size), dtype=np.uint8)
    for r in range(rows.shape[0]):
        f = frames[rows[r]]
        m = min(f[F_LEN], size)
        o = f[F_PAYLOAD]
        out[r, :m] = data[o:o + m]
    return out


def scan_tlog(data: bytes | bytearray | memoryview | np.ndarray) -> TlogScan:
    """Every record of a tlog's bytes that checks (module docstring)."""
    arr = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.astype(np.uint8, copy=False)
    crc, _ = _tables()
    out = np.empty((max(arr.shape[0] // 64, 16), _N_COLS), dtype=np.int64)
    out, rows, bad, stop, garbage = _scan(arr, crc, _CRC_TABLE, out)
    return TlogScan(data=arr, frames=out[:rows], bad_stretches=int(bad), stop=int(stop), ends_in_garbage=bool(garbage))


def decoded_values(table: np.ndarray, i: int) -> dict[str, Any]:
    """One decoded row as pymavlink's field values (its attribute names; arrays as lists, char arrays as the
    bytes up to the first zero): for tests and for the few records a reader wants one by one."""
    row = table[i]
    out: dict[str, Any] = {}
    for name in table.dtype.names or ():
        v = row[name]
        if isinstance(v, bytes):
            out[name] = v.split(b"\0", 1)[0]
        elif isinstance(v, np.ndarray):
            out[name] = v.tolist()
        else:
            out[name] = v.item()
    return out
