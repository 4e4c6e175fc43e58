"""MAVLink 2 frames packed straight from field values: the bytes pymavlink's ``msg.pack`` gives, in a quarter
of the time, for the streams the app logs at 100 Hz (the recorder writes a dozen messages per AHRS sample).

pymavlink builds a message object and packs it through a generic path (about 13 us a message here); this
packs the payload with the message class's own ``struct.Struct`` (pymavlink's wire-order format), strips
the trailing zero bytes as MAVLink 2 does (keeping at least one), and adds the header and the
CRC-16/MCRF4XX with the message's CRC extra (fastcrc, the C CRC pymavlink itself uses). Unsigned frames
only (the tlog and the loopback links are not signed). A test holds the bytes equal to pymavlink's.
"""

from __future__ import annotations

import struct
from typing import Any

import numba
import numpy as np

try:  # pymavlink's own CRC uses fastcrc (one of its dependencies); call it without the wrapper object
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pymavlink without fastcrc
    from pymavlink.generator.mavcrc import x25crc

    def _mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
        return x25crc(data).crc

MAVLINK2_STX = 0xFD
_CRC = struct.Struct("<H")


class FramePacker:
    """Frames of one MAVLink message type.

    ``pack(seq, sysid, compid, *args)`` takes the arguments in the order of the message class's constructor
    (pymavlink's ``fieldnames``: an array as one sequence, a char array as bytes; extension fields left out
    are zero), ``frame(seq, sysid, compid, *values)`` the values already in wire order
    (``ordered_fieldnames``, arrays flattened): the faster of the two."""

    __slots__ = ("_arrays", "_crc_extra", "_msgid", "_n_args", "_order", "_struct", "_values", "msg_class")

    def __init__(self, msg_class: Any) -> None:
        self.msg_class = msg_class
        self._struct = msg_class.unpacker
        self._crc_extra = bytes((msg_class.crc_extra,))
        self._msgid = struct.pack("<I", msg_class.id)[:3]
        names, types = list(msg_class.fieldnames), list(msg_class.fieldtypes)
        # the constructor's arguments to wire order, compiled once per message type from pymavlink's own
        # tables (as pymavlink's generated pack methods are): each wire field from the argument it comes
        # from, a numeric array spread out (a char array is one bytes value). A loop over a plan in Python
        # costs as much as pymavlink's pack itself.
        items = []
        for f, n in zip(msg_class.ordered_fieldnames, msg_class.array_lengths, strict=True):
            i = names.index(f)
            items.append(f"*a[{i}]" if n and types[i] != "char" else f"a[{i}]")
        namespace: dict[str, Any] = {}
        exec(f"def order(a):\n    return ({', '.join(items)},)", namespace)
        self._order = namespace["order"]
        self._n_args = len(names)
        self._arrays = {i: n for f, n in zip(msg_class.ordered_fieldnames, msg_class.array_lengths, strict=True)
                        if n and types[(i := names.index(f))] != "char"}
        # a built message's wire values, read as its generated ``pack`` reads them: a char array from its raw
        # bytes (``_<name>_raw``), a numeric array element by element
        got = []
        for f, n in zip(msg_class.ordered_fieldnames, msg_class.array_lengths, strict=True):
            if n and types[names.index(f)] == "char":
                got.append(f"m._{f}_raw")
            elif n:
                got.extend(f"m.{f}[{k}]" for k in range(n))
            else:
                got.append(f"m.{f}")
        exec(f"def values(m):\n    return ({', '.join(got)},)", namespace)
        self._values = namespace["values"]

    def frame(self, seq: int, sysid: int, compid: int, *values: Any) -> bytes:
        payload = self._struct.pack(*values).rstrip(b"\0") or b"\0"
        head = bytes((MAVLINK2_STX, len(payload), 0, 0, seq & 0xFF, sysid, compid)) + self._msgid
        body = head + payload
        return body + _CRC.pack(_mcrf4xx(body[1:] + self._crc_extra, 0xFFFF))

    def frame_of(self, seq: int, sysid: int, compid: int, msg: Any) -> bytes:
        """A built message's frame (``msg.pack`` on an unsigned MAVLink 2 connection with these ids)."""
        return self.frame(seq, sysid, compid, *self._values(msg))

    def pack(self, seq: int, sysid: int, compid: int, *args: Any) -> bytes:
        if len(args) < self._n_args:  # extension fields left out are zero, as in pymavlink's constructors
            args = args + tuple((0,) * self._arrays[i] if i in self._arrays else 0
                                for i in range(len(args), self._n_args))
        return self.frame(seq, sysid, compid, *self._order(args))


# --------------------------------------------------------------------------------------------------
# Many frames at once: the writer's per-sample records, packed together
# --------------------------------------------------------------------------------------------------

_TIME_LEN = 8  # a tlog record's big-endian microseconds before its frame
_HEADER_LEN = 10
_CRC_LEN = 2
_V2_LEN, _V2_SEQ, _V2_SYS, _V2_COMP, _V2_ID = 1, 4, 5, 6, 7


def _x25_step(crc: int, b: int) -> int:
    tmp = (b ^ (crc & 0xFF)) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


CRC_TABLE = np.array([_x25_step(0, b) for b in range(256)], dtype=np.int64)  # crc' = crc >> 8 ^ T[(crc ^ b) & 255]


@numba.njit(cache=True, nogil=True)
def _tlog_records(payload: np.ndarray, size: np.ndarray, msgid: np.ndarray, crc_extra: np.ndarray, seq: np.ndarray,
                  sysid: int, compid: np.ndarray, stamp: np.ndarray,
                  table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tlog records (8-byte big-endian ``stamp``, unsigned MAVLink 2 frame) of the payload rows, each its first
    ``size`` bytes with the trailing zeros trimmed (at least one kept), CRC with its message's extra; and where
    each record ends."""
    n = payload.shape[0]
    out = np.empty(n * (_TIME_LEN + _HEADER_LEN + _CRC_LEN) + payload.shape[0] * payload.shape[1], dtype=np.uint8)
    ends = np.empty(n, dtype=np.int64)
    o = 0
    for r in range(n):
        length = size[r]
        while length > 1 and payload[r, length - 1] == 0:
            length -= 1
        t = stamp[r]
        for k in range(_TIME_LEN):
            out[o + _TIME_LEN - 1 - k] = (t >> (8 * k)) & 0xFF
        j = o + _TIME_LEN
        out[j] = MAVLINK2_STX
        out[j + _V2_LEN] = length
        out[j + _V2_LEN + 1] = 0  # incompat flags: unsigned
        out[j + _V2_LEN + 2] = 0  # compat flags
        out[j + _V2_SEQ] = seq[r] & 0xFF
        out[j + _V2_SYS] = sysid
        out[j + _V2_COMP] = compid[r]
        m = msgid[r]
        out[j + _V2_ID] = m & 0xFF
        out[j + _V2_ID + 1] = (m >> 8) & 0xFF
        out[j + _V2_ID + 2] = (m >> 16) & 0xFF
        p = j + _HEADER_LEN
        out[p:p + length] = payload[r, :length]
        crc = np.int64(0xFFFF)
        for k in range(j + 1, p + length):
            crc = (crc >> 8) ^ table[(crc ^ out[k]) & 0xFF]
        crc = (crc >> 8) ^ table[(crc ^ crc_extra[r]) & 0xFF]
        out[p + length] = crc & 0xFF
        out[p + length + 1] = (crc >> 8) & 0xFF
        o = p + length + _CRC_LEN
        ends[r] = o
    return out[:o], ends


def tlog_records(payload: np.ndarray, msg_classes: Any, seq: np.ndarray, sysid: int, compid: np.ndarray,
                 stamp: np.ndarray) -> tuple[bytes, np.ndarray]:
    """Tlog records of many messages at once: row ``r`` of ``payload`` (uint8, at least as wide as the widest
    message) holds the packed payload of a ``msg_classes[r]`` (pymavlink's wire layout, untrimmed), sent with
    sequence number ``seq[r]`` from ``sysid``/``compid[r]``, stamped ``stamp[r]`` (us). The bytes ``frame`` gives
    each, with its timestamp before it, all in one; and where each record ends in them."""
    size = np.array([c.unpacker.size for c in msg_classes], dtype=np.int64)
    ids = np.array([c.id for c in msg_classes], dtype=np.int64)
    extra = np.array([c.crc_extra for c in msg_classes], dtype=np.int64)
    return tlog_records_of(payload, size, ids, extra, seq, sysid, compid, stamp)


def tlog_records_of(payload: np.ndarray, size: np.ndarray, msgid: np.ndarray, crc_extra: np.ndarray, seq: np.ndarray,
                    sysid: int, compid: np.ndarray, stamp: np.ndarray) -> tuple[bytes, np.ndarray]:
    """``tlog_records`` with each row's message given by its wire size, id and CRC extra (the message classes'
    ``unpacker.size``, ``id``, ``crc_extra``) as columns: for a caller that knows them per class, not per row."""
    buf, ends = _tlog_records(payload, size.astype(np.int64), msgid.astype(np.int64), crc_extra.astype(np.int64),
                              seq.astype(np.int64), sysid, compid.astype(np.int64), stamp.astype(np.int64),
                              CRC_TABLE)
    return buf.tobytes(), ends
