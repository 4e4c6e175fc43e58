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

# the dialect with the messages pymavlink leaves out (PROTOCOL_VERSION) registered in it, for the tlog reader
from drivers.mavlink_extra import mavlink as mav2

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


# --------------------------------------------------------------------------------------------------
# Reading: tlog records decoded without pymavlink's per-message objects
# --------------------------------------------------------------------------------------------------


class LiteMessage:
    """A decoded MAVLink message with pymavlink's field names and accessors (``get_type()``,
    ``get_srcSystem()``, ``get_srcComponent()``, ``_timestamp``), for readers that go through millions."""

    __slots__ = ("__dict__", "_comp", "_sys", "_timestamp", "_type")

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:
        return self._sys

    def get_srcComponent(self) -> int:
        return self._comp


class _Decoder:
    """One message type's payload to field values (arrays regrouped, char arrays as str, as pymavlink)."""

    __slots__ = ("crc_extra", "fields", "name", "size", "unpack")

    def __init__(self, cls: Any) -> None:
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        self.name = cls.msgname
        self.unpack = cls.unpacker.unpack
        self.size = cls.unpacker.size
        self.crc_extra = bytes((cls.crc_extra,))
        plan = []
        for f, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
            plan.append((f, 0 if types[f] == "char" else n, types[f] == "char"))
        self.fields = tuple(plan)

    def decode(self, payload: bytes) -> dict[str, Any]:
        if len(payload) < self.size:  # MAVLink 2 trims trailing zeros
            payload = payload + bytes(self.size - len(payload))
        vals = self.unpack(payload[:self.size])
        out: dict[str, Any] = {}
        i = 0
        for f, n, is_char in self.fields:
            if n:
                out[f] = list(vals[i:i + n])
                i += n
            else:
                v = vals[i]
                if is_char:
                    v = v.split(b"\0", 1)[0].decode("utf-8", "replace")
                out[f] = v
                i += 1
        return out


_DECODERS: dict[int, _Decoder | None] = {}


def _decoder(msgid: int) -> _Decoder | None:
    d = _DECODERS.get(msgid, False)
    if d is False:
        cls = mav2.mavlink_map.get(msgid)
        d = _DECODERS[msgid] = _Decoder(cls) if cls is not None else None
    return d  # type: ignore[return-value]


END = object()  # iter_tlog's last item: the offset reached


def iter_tlog(data: bytes, keep: Any = None) -> Any:
    """The records of a tlog's bytes, in order: ``(message or None, end offset)``; None for a record that
    does not check (bad CRC, garbage: the reader then looks for the next record that does, byte by byte, as
    pymavlink's robust parsing), then ``(END, offset)``: where the complete records end (a cut last record
    ends the iteration; the caller compares that offset with the size). MAVLink 2 and 1 frames; signed
    MAVLink 2 frames keep their signature unchecked. ``keep(msgid, compid)``: decode only the records it
    accepts (the others are stepped over unchecked and not yielded: a reader of the estimates need not
    decode a million AHRS records)."""
    n = len(data)
    i = 0
    from_bytes = int.from_bytes
    while i + 9 <= n:
        us = from_bytes(data[i:i + 8], "big")
        j = i + 8
        stx = data[j]
        msg = None
        end = -1
        if stx == 0xFD and j + 10 <= n:
            length, incompat = data[j + 1], data[j + 2]
            end = j + 10 + length + 2 + (13 if incompat & 0x01 else 0)
            if end <= n:
                msgid = data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16)
                if keep is not None and not keep(msgid, data[j + 6]):
                    i = end
                    continue
                dec = _decoder(msgid)
                crc = data[j + 10 + length] | (data[j + 11 + length] << 8)
                if dec is not None and _mcrf4xx(data[j + 1:j + 10 + length] + dec.crc_extra, 0xFFFF) == crc:
                    msg = LiteMessage()
                    msg.__dict__.update(dec.decode(data[j + 10:j + 10 + length]))
                    msg._type, msg._sys, msg._comp = dec.name, data[j + 5], data[j + 6]
        elif stx == 0xFE and j + 6 <= n:
            length = data[j + 1]
            end = j + 6 + length + 2
            if end <= n:
                if keep is not None and not keep(data[j + 5], data[j + 4]):
                    i = end
                    continue
                dec = _decoder(data[j + 5])
                crc = data[j + 6 + length] | (data[j + 7 + length] << 8)
                if dec is not None and _mcrf4xx(data[j + 1:j + 6 + length] + dec.crc_extra, 0xFFFF) == crc:
                    msg = LiteMessage()
                    msg.__dict__.update(dec.decode(data[j + 6:j + 6 + length]))
                    msg._type, msg._sys, msg._comp = dec.name, data[j + 3], data[j + 4]
        if end > n:
            break  # the last record is cut off
        if msg is not None:
            msg._timestamp = us / 1e6
            yield msg, end
            i = end
            continue
        yield None, i
        # resynchronise: the next byte from which a record (8-byte time, then a start byte) could begin
        k = i + 1
        while k + 9 <= n and data[k + 8] not in (0xFD, 0xFE):
            k += 1
        i = k
    yield END, i  # where the records that check end (records stepped over by ``keep`` included)
