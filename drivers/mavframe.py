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

    __slots__ = ("_arrays", "_crc_extra", "_msgid", "_n_args", "_order", "_struct", "msg_class")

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

    def frame(self, seq: int, sysid: int, compid: int, *values: Any) -> bytes:
        payload = self._struct.pack(*values).rstrip(b"\0") or b"\0"
        head = bytes((MAVLINK2_STX, len(payload), 0, 0, seq & 0xFF, sysid, compid)) + self._msgid
        body = head + payload
        return body + _CRC.pack(_mcrf4xx(body[1:] + self._crc_extra, 0xFFFF))

    def pack(self, seq: int, sysid: int, compid: int, *args: Any) -> bytes:
        if len(args) < self._n_args:  # extension fields left out are zero, as in pymavlink's constructors
            args = args + tuple((0,) * self._arrays[i] if i in self._arrays else 0
                                for i in range(len(args), self._n_args))
        return self.frame(seq, sysid, compid, *self._order(args))
