"""Xsens Xbus codec (MT low-level protocol): frames, configuration messages, MTData2 packets, the
incremental stream decoder, and the conversion to ``ImuSample`` in NED/FRD. Pure: no I/O, no clock.

Frame (Xsens MT Low-Level Communication Protocol)::

    FA | BID (FF) | MID | LEN | [FF LEN_HI LEN_LO when the data is longer than 254 bytes] | DATA | CS

All bytes after the preamble, checksum included, sum to 0 mod 256. MTData2 (MID 0x36) data is a
sequence of packets ``XDI (u16 BE) | size (u8) | data``, all big-endian. The XDI carries the data type
(``0xFFF0``: group and type), the coordinate system (``0x000C``: ENU 0x0, NED 0x4, NWU 0x8) and the
precision (``0x0003``: float32, fp12.20, fp16.32, float64).

Frames and axes, once and explicitly (MTi User Manual MT0605P, 5.2):

- The sensor frame S is fixed to the housing. Calibrated data (Acceleration, RateOfTurn, MagneticField,
  DeltaV, DeltaQ) are always expressed in S, whatever coordinate system is chosen: the XDI coordinate
  bits change only the local earth frame L of the orientation (Quaternion, EulerAngles) and of
  earth-frame vectors (FreeAcceleration).
- This project mounts the MTi with S = x forward, y left, z up (the default ENU-style mounting), so
  S -> FRD is a 180 deg rotation about x: ``v_frd = (x, -y, -z)``.
- The orientation q_LS rotates S vectors into L (``v_L = q_LS v_S q_LS*``), scalar first (q0 = w).
  In NED/FRD: ``q_ned_frd = q_ned_L (x) q_LS (x) q_S_frd`` with ``q_S_frd = (0, 1, 0, 0)`` and
  ``q_ned_L`` = ``(0, 1/sqrt2, 1/sqrt2, 0)`` (ENU: swap x and y, negate z), identity (NED),
  ``(0, 1, 0, 0)`` (NWU). Worked out, for ``q_LS = (w, x, y, z)``:

  - ENU: ``q_ned_frd = ((w + z), (x + y), (x - y), (w - z)) / sqrt2``
  - NED: ``q_ned_frd = (x, -w, -z, y)``
  - NWU: ``q_ned_frd = (w, x, -y, -z)``

  Check: ``q_LS = 1`` in ENU (sensor x pointing east, z up) gives a 90 deg rotation about down, i.e.
  heading 90 deg (east), level. The ENU map mixes components by 1/sqrt2, so a float32 ENU quaternion
  does not carry a float32 NED quaternion bit for bit; vectors (permutations and sign changes) do.
- Earth vectors L -> NED: ENU ``(e, n, u) -> (n, e, -u)``; NWU ``(n, w, u) -> (n, -w, -u)``.
- EulerAngles (deg) are Xsens' ZYX sequence in L: ``R_LS = Rz(yaw) Ry(pitch) Rx(roll)``.

Fixed point: fp12.20 is ``round(v * 2**20)`` as int32; fp16.32 is ``round(v * 2**32)`` as a signed
48-bit integer sent as its 32-bit fraction first, then its 16-bit integer part, each big-endian.

Stream accounting (``XbusStreamDecoder``): a *frame* is a preamble with a plausible header (bus id
0xFF, length within ``max_data_len``). It is ``good`` when its checksum is right; a wrong checksum
counts ``bad_checksum``, except when a good frame starts inside the bytes it claimed: then it was cut
short and counts ``truncated``, as does an incomplete frame at ``finish()``. A bad frame is judged when
the next frame resolves it, so the counters lag by one frame. ``garbage_bytes`` counts every byte
outside good frames (bytes of bad and truncated frames included). ``frames == good + bad_checksum +
truncated``.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from drivers.vocab.messages import ImuSample, ssa

PREAMBLE = 0xFA
BUS_ID_MASTER = 0xFF  # the MTi uses the master/broadcast bus id on a point-to-point link
EXTENDED_LENGTH = 0xFF
MAX_STANDARD_DATA_LEN = 254
# The LLCP (Table 3) caps an extended message at 2048 data bytes; the SDK accepts up to 8185. The lower
# cap is the default because a false preamble claiming a long frame delays resynchronisation until that
# many bytes arrive (8 KB is 0.7 s at 115200 baud); the MTi sends nothing that long.
MAX_DATA_LEN = 2048
MAX_EXTENDED_DATA_LEN = 0xFFFF

SAMPLE_TIME_FINE_HZ = 10_000  # SampleTimeFine ticks per second
OUTPUT_RATE_MAX = 0xFFFF  # SetOutputConfiguration rate meaning "every sample the device makes"


class XbusError(ValueError):
    """A message or payload that cannot be encoded or decoded; the text names the field and the bytes."""


class MID(IntEnum):
    """Message identifiers (Xsens MT Low-Level Communication Protocol). An acknowledgement is the request's MID + 1."""

    REQ_DID = 0x00
    DEVICE_ID = 0x01
    GO_TO_MEASUREMENT = 0x10
    GO_TO_MEASUREMENT_ACK = 0x11
    REQ_FW_REV = 0x12
    FIRMWARE_REV = 0x13
    REQ_PRODUCT_CODE = 0x1C
    PRODUCT_CODE = 0x1D
    GO_TO_CONFIG = 0x30
    GO_TO_CONFIG_ACK = 0x31
    MT_DATA2 = 0x36
    WAKE_UP = 0x3E
    WAKE_UP_ACK = 0x3F
    RESET = 0x40
    RESET_ACK = 0x41
    ERROR = 0x42
    SET_OUTPUT_CONFIGURATION = 0xC0
    SET_OUTPUT_CONFIGURATION_ACK = 0xC1


# request -> the message that answers it
ACK_OF: dict[MID, MID] = {
    MID.REQ_DID: MID.DEVICE_ID,
    MID.GO_TO_MEASUREMENT: MID.GO_TO_MEASUREMENT_ACK,
    MID.REQ_FW_REV: MID.FIRMWARE_REV,
    MID.REQ_PRODUCT_CODE: MID.PRODUCT_CODE,
    MID.GO_TO_CONFIG: MID.GO_TO_CONFIG_ACK,
    MID.WAKE_UP: MID.WAKE_UP_ACK,
    MID.RESET: MID.RESET_ACK,
    MID.SET_OUTPUT_CONFIGURATION: MID.SET_OUTPUT_CONFIGURATION_ACK,
}


class ErrorCode(IntEnum):
    """The byte carried by an Error (0x42) message."""

    INVALID_PERIOD = 0x03
    INVALID_MESSAGE = 0x04
    TIMER_OVERFLOW = 0x1E
    INVALID_BAUD_RATE = 0x20
    INVALID_PARAMETER = 0x21
    DEVICE_ERROR = 0x28


def mid_name(mid: int) -> str:
    """``GO_TO_CONFIG_ACK`` for 0x31, ``MID_0x77`` for a MID this codec does not know."""
    try:
        return MID(mid).name
    except ValueError:
        return f"MID_0x{mid:02X}"


def error_name(code: int) -> str:
    try:
        return ErrorCode(code).name
    except ValueError:
        return f"ERROR_0x{code:02X}"


# --------------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------------


class XbusFrame(NamedTuple):
    """One checksum-valid Xbus message. ``offset`` is the stream byte offset of its preamble (-1 when the
    frame was not read from a stream). A NamedTuple: immutable and cheap to build at frame rate."""

    mid: int
    data: bytes
    bus_id: int = BUS_ID_MASTER
    offset: int = -1

    @property
    def name(self) -> str:
        return mid_name(self.mid)

    def encode(self) -> bytes:
        return encode_frame(self.mid, self.data, bus_id=self.bus_id)


def encode_frame(mid: int, data: bytes = b"", *, bus_id: int = BUS_ID_MASTER) -> bytes:
    """The wire bytes of one message: preamble, bus id, MID, length (extended above 254 bytes), data,
    checksum. ``encode_frame(MID.WAKE_UP) == bytes.fromhex("FA FF 3E 00 C3")``."""
    if not 0 <= mid <= 0xFF or not 0 <= bus_id <= 0xFF:
        raise XbusError(f"Xbus MID 0x{mid:X} / bus id 0x{bus_id:X}: both must be one byte")
    n = len(data)
    if n <= MAX_STANDARD_DATA_LEN:
        head = bytes((bus_id, mid, n))
    elif n <= MAX_EXTENDED_DATA_LEN:
        head = bytes((bus_id, mid, EXTENDED_LENGTH, n >> 8, n & 0xFF))
    else:
        raise XbusError(f"Xbus {mid_name(mid)}: {n} data bytes exceed the extended-length maximum "
                        f"{MAX_EXTENDED_DATA_LEN}")
    cs = (-(sum(head) + sum(data))) & 0xFF
    return b"\xfa" + head + bytes(data) + bytes((cs,))


@dataclass
class XbusCounters:
    """What the stream decoder has seen (see the module docstring for the exact accounting)."""

    frames: int = 0
    good: int = 0
    bad_checksum: int = 0
    truncated: int = 0
    garbage_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class XbusStreamDecoder:
    """Incremental Xbus decoder: ``feed(bytes) -> list[XbusFrame]``; never raises on any input.

    Resynchronises after garbage by searching the next preamble; a frame with a wrong checksum is skipped
    (the search restarts one byte after its preamble, so a good frame hidden in the bytes it claimed is
    still found). Partial frames are kept between calls; ``finish()`` ends the stream. ``bus_id=None``
    accepts any bus id (Xbus Master systems); the default accepts only the MTi's 0xFF, which also makes
    false preambles inside corrupted data 256 times less likely. With ``keep_rejects=True`` each rejected
    frame is appended to ``rejects`` as ``(reason, stream offset, raw bytes)``, reason ``bad_checksum`` or
    ``truncated``, for the decode tool."""

    def __init__(self, *, bus_id: int | None = BUS_ID_MASTER, max_data_len: int = MAX_DATA_LEN,
                 keep_rejects: bool = False) -> None:
        if not 0 <= max_data_len <= MAX_EXTENDED_DATA_LEN:
            raise XbusError(f"max_data_len {max_data_len} outside [0, {MAX_EXTENDED_DATA_LEN}]")
        self.counters = XbusCounters()
        self.keep_rejects = keep_rejects
        self.rejects: list[tuple[str, int, bytes]] = []
        self._bus_id = bus_id
        self._max_len = max_data_len
        self._buf = bytearray()
        self._base = 0  # stream offset of self._buf[0]
        # the rejected frame awaiting judgement: (start, claimed end, kind, raw bytes) in stream offsets
        self._pending: tuple[int, int, str, bytes] | None = None

    @property
    def buffered_bytes(self) -> int:
        """Bytes held back as the start of a frame not yet complete."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[XbusFrame]:
        """Add received bytes; return the good frames completed by them, in stream order."""
        out: list[XbusFrame] = []
        self._buf += data
        self._scan(out, final=False)
        return out

    def finish(self) -> list[XbusFrame]:
        """End of stream: what is still buffered is judged (an incomplete frame counts as truncated, and the
        bytes it claimed are searched again for frames)."""
        out: list[XbusFrame] = []
        self._scan(out, final=True)
        self._resolve_pending()
        return out

    # -- internals --------------------------------------------------------------------------------

    def _resolve_pending(self, next_good_start: int | None = None) -> None:
        p = self._pending
        if p is None:
            return
        self._pending = None
        start, end, kind, raw = p
        if next_good_start is not None and next_good_start < end:
            kind = "truncated"
            raw = raw[: next_good_start - start]
        c = self.counters
        c.frames += 1
        if kind == "truncated":
            c.truncated += 1
        else:
            c.bad_checksum += 1
        if self.keep_rejects:
            self.rejects.append((kind, start, raw))

    def _reject(self, start: int, end: int, kind: str, raw: bytes) -> None:
        p = self._pending
        if p is not None and start < p[1]:
            return  # a false preamble inside the bytes of a frame already rejected: garbage, not a frame
        self._resolve_pending()
        self._pending = (start, end, kind, raw if self.keep_rejects else b"")

    def _scan(self, out: list[XbusFrame], *, final: bool) -> None:
        buf = self._buf
        n = len(buf)
        base = self._base
        bus_id = self._bus_id
        max_len = self._max_len
        c = self.counters
        pos = 0
        garbage = 0
        while True:
            i = buf.find(PREAMBLE, pos)
            if i < 0:
                garbage += n - pos
                pos = n
                break
            garbage += i - pos
            pos = i
            avail = n - i
            if avail >= 2 and bus_id is not None and buf[i + 1] != bus_id:
                garbage += 1
                pos = i + 1
                continue
            claimed = -1  # claimed end of the frame, relative to the buffer; -1 until the header is in
            if avail >= 4:
                length = buf[i + 3]
                hdr = 4
                if length == EXTENDED_LENGTH:
                    if avail >= 6:
                        length = (buf[i + 4] << 8) | buf[i + 5]
                        hdr = 6
                    else:
                        length = -1
                if length > max_len:
                    garbage += 1  # not a frame we accept: a preamble byte inside garbage
                    pos = i + 1
                    continue
                if length >= 0:
                    claimed = i + hdr + length + 1
            if claimed < 0 or claimed > n:
                if not final:
                    break  # wait for the rest of this frame
                end = base + (claimed if claimed >= 0 else n)
                self._reject(base + i, end, "truncated", bytes(buf[i:]) if self.keep_rejects else b"")
                garbage += 1
                pos = i + 1
                continue
            if sum(buf[i + 1 : claimed]) & 0xFF:
                self._reject(base + i, base + claimed, "bad_checksum",
                             bytes(buf[i:claimed]) if self.keep_rejects else b"")
                garbage += 1
                pos = i + 1
                continue
            if self._pending is not None:
                self._resolve_pending(base + i)
            out.append(XbusFrame(buf[i + 2], bytes(buf[i + hdr : claimed - 1]), buf[i + 1], base + i))
            c.frames += 1
            c.good += 1
            pos = claimed
        c.garbage_bytes += garbage
        if pos:
            del buf[:pos]
            self._base = base + pos


# --------------------------------------------------------------------------------------------------
# Configuration messages
# --------------------------------------------------------------------------------------------------


def encode_output_configuration(items: Iterable[tuple[int, int]]) -> bytes:
    """SetOutputConfiguration data from ``(XDI, rate_hz)`` pairs; rate ``OUTPUT_RATE_MAX`` (0xFFFF) means
    every sample the device makes."""
    out = bytearray()
    for xdi, rate in items:
        if not 0 <= xdi <= 0xFFFF or not 0 <= rate <= 0xFFFF:
            raise XbusError(f"output configuration (XDI 0x{xdi:X}, rate {rate}): both must fit in u16")
        out += struct.pack(">HH", xdi, rate)
    return bytes(out)


def decode_output_configuration(data: bytes) -> list[tuple[int, int]]:
    """``(XDI, rate_hz)`` pairs of a SetOutputConfiguration (or its ack, which echoes what was set)."""
    if len(data) % 4:
        raise XbusError(f"output configuration of {len(data)} bytes: not a whole number of 4-byte entries")
    return [struct.unpack_from(">HH", data, k) for k in range(0, len(data), 4)]


def decode_device_id(data: bytes) -> int:
    """DeviceID data: the serial number as u32 (u64 on some newer devices)."""
    if len(data) == 4:
        return struct.unpack(">I", data)[0]
    if len(data) == 8:
        return struct.unpack(">Q", data)[0]
    raise XbusError(f"DeviceID of {len(data)} bytes: expected 4 or 8")


def decode_product_code(data: bytes) -> str:
    """ProductCode data: ASCII, padded with spaces or NULs."""
    return data.decode("ascii", errors="replace").rstrip(" \x00")


def decode_firmware_rev(data: bytes) -> str:
    """FirmwareRev data: major, minor, revision (3 bytes), optionally build and SVN revision (u32 each)."""
    if len(data) < 3:
        raise XbusError(f"FirmwareRev of {len(data)} bytes: expected at least 3")
    text = f"{data[0]}.{data[1]}.{data[2]}"
    if len(data) >= 7:
        text += f" build {struct.unpack_from('>I', data, 3)[0]}"
    return text


def decode_error(data: bytes) -> tuple[int, str]:
    """Error data: (code, name), e.g. ``(4, "INVALID_MESSAGE")``."""
    if not data:
        raise XbusError("Error message without its error code byte")
    return data[0], error_name(data[0])


# --------------------------------------------------------------------------------------------------
# MTData2
# --------------------------------------------------------------------------------------------------


class DataId(IntEnum):
    """MTData2 data types (XDI with the format bits cleared)."""

    TEMPERATURE = 0x0810
    PACKET_COUNTER = 0x1020
    SAMPLE_TIME_FINE = 0x1060
    QUATERNION = 0x2010
    EULER_ANGLES = 0x2030
    BARO_PRESSURE = 0x3010
    DELTA_V = 0x4010
    ACCELERATION = 0x4020
    FREE_ACCELERATION = 0x4030
    RATE_OF_TURN = 0x8020
    DELTA_Q = 0x8030
    MAGNETIC_FIELD = 0xC020
    STATUS_WORD = 0xE020


class Precision(IntEnum):
    FLOAT32 = 0x0
    FP1220 = 0x1
    FP1632 = 0x2
    FLOAT64 = 0x3


class CoordSys(IntEnum):
    ENU = 0x0
    NED = 0x4
    NWU = 0x8


XDI_TYPE_MASK = 0xFFF0
XDI_COORD_MASK = 0x000C
XDI_PRECISION_MASK = 0x0003

# MT Manager's names, used as JSON keys (and in the golden test data)
DATA_NAMES: dict[DataId, str] = {
    DataId.TEMPERATURE: "Temperature",
    DataId.PACKET_COUNTER: "PacketCounter",
    DataId.SAMPLE_TIME_FINE: "SampleTimeFine",
    DataId.QUATERNION: "Quaternion",
    DataId.EULER_ANGLES: "EulerAngles",
    DataId.BARO_PRESSURE: "BaroPressure",
    DataId.DELTA_V: "DeltaV",
    DataId.ACCELERATION: "Acceleration",
    DataId.FREE_ACCELERATION: "FreeAcceleration",
    DataId.RATE_OF_TURN: "RateOfTurn",
    DataId.DELTA_Q: "DeltaQ",
    DataId.MAGNETIC_FIELD: "MagneticField",
    DataId.STATUS_WORD: "StatusWord",
}

# real-valued types: number of components (Temperature is a scalar)
FLOAT_COMPONENTS: dict[DataId, int] = {
    DataId.TEMPERATURE: 1,
    DataId.QUATERNION: 4,
    DataId.EULER_ANGLES: 3,
    DataId.DELTA_V: 3,
    DataId.ACCELERATION: 3,
    DataId.FREE_ACCELERATION: 3,
    DataId.RATE_OF_TURN: 3,
    DataId.DELTA_Q: 4,
    DataId.MAGNETIC_FIELD: 3,
}
# integer types: struct format (their format bits carry no meaning)
INTEGER_FORMATS: dict[DataId, str] = {
    DataId.PACKET_COUNTER: ">H",
    DataId.SAMPLE_TIME_FINE: ">I",
    DataId.BARO_PRESSURE: ">I",  # Pa
    DataId.STATUS_WORD: ">I",
}
PRECISION_BYTES: dict[Precision, int] = {Precision.FLOAT32: 4, Precision.FP1220: 4, Precision.FP1632: 6,
                                         Precision.FLOAT64: 8}
_PRECISION_NAMES = {Precision.FLOAT32: "Float32", Precision.FP1220: "Fp1220", Precision.FP1632: "Fp1632",
                    Precision.FLOAT64: "Float64"}
# earth-frame quantities: the only ones the XDI coordinate bits change (module docstring)
LOCAL_FRAME_TYPES = frozenset((DataId.QUATERNION, DataId.EULER_ANGLES, DataId.FREE_ACCELERATION))

_FP1220_SCALE = float(1 << 20)
_FP1632_SCALE = float(1 << 32)

PacketValue = int | float | tuple[float, ...] | bytes


def xdi(data_id: DataId, precision: Precision = Precision.FLOAT32, coord: CoordSys = CoordSys.ENU) -> int:
    """The full XDI of a data type in a precision and coordinate system (integer types take neither)."""
    if data_id in INTEGER_FORMATS:
        return int(data_id)
    return int(data_id) | int(coord) | int(precision)


class MtData2Packet(NamedTuple):
    """One MTData2 packet: the full XDI (format bits included) and its value: ``int`` for the integer
    types, ``float`` for Temperature, a tuple of floats for vectors and quaternions (q0 first), the raw
    ``bytes`` for an XDI this codec does not know. Values are as the device sent them (its frame, deg)."""

    xdi: int
    value: PacketValue

    @property
    def data_id(self) -> DataId | int:
        t = self.xdi & XDI_TYPE_MASK
        try:
            return DataId(t)
        except ValueError:
            return t

    @property
    def precision(self) -> Precision:
        return Precision(self.xdi & XDI_PRECISION_MASK)

    @property
    def coord(self) -> CoordSys:
        """Coordinate system bits; 0x000C (undefined by Xsens) reads as NWU's neighbour and is refused."""
        bits = self.xdi & XDI_COORD_MASK
        if bits == 0xC:
            raise XbusError(f"XDI 0x{self.xdi:04X}: coordinate system bits 0xC are undefined")
        return CoordSys(bits)

    @property
    def name(self) -> str:
        """``Quaternion|Float32|ENU``, ``PacketCounter``, ``0x1010`` (unknown)."""
        d = self.data_id
        if not isinstance(d, DataId):
            return f"0x{self.xdi:04X}"
        if d in INTEGER_FORMATS:
            return DATA_NAMES[d]
        coord_bits = self.xdi & XDI_COORD_MASK
        coord = CoordSys(coord_bits).name if coord_bits != 0xC else "0xC"
        return f"{DATA_NAMES[d]}|{_PRECISION_NAMES[self.precision]}|{coord}"


def _fp1632_pack(v: float) -> bytes:
    q = round(v * _FP1632_SCALE)
    if not -(1 << 47) <= q < (1 << 47):
        raise XbusError(f"value {v} outside the fp16.32 range [-32768, 32768)")
    q &= (1 << 48) - 1
    return struct.pack(">IH", q & 0xFFFFFFFF, q >> 32)


def _fp1632_unpack(b: bytes | memoryview, off: int, count: int) -> tuple[float, ...]:
    vals = []
    for k in range(count):
        frac, integer = struct.unpack_from(">Ih", b, off + 6 * k)
        vals.append(((integer << 32) | frac) / _FP1632_SCALE)
    return tuple(vals)


# decoders cached per full XDI: (expected size, function(payload, offset) -> value)
_DECODERS: dict[int, tuple[int, object]] = {}


def _decoder(x: int) -> tuple[int, object] | None:
    dec = _DECODERS.get(x)
    if dec is not None:
        return dec
    t = x & XDI_TYPE_MASK
    try:
        d = DataId(t)
    except ValueError:
        return None
    if d in INTEGER_FORMATS:
        st = struct.Struct(INTEGER_FORMATS[d])
        unpack = st.unpack_from

        def fn(b: bytes, off: int, _u=unpack) -> PacketValue:
            return _u(b, off)[0]

        dec = (st.size, fn)
    else:
        n = FLOAT_COMPONENTS[d]
        p = Precision(x & XDI_PRECISION_MASK)
        size = n * PRECISION_BYTES[p]
        if p is Precision.FP1632:
            def fn(b: bytes, off: int, _n=n) -> PacketValue:
                v = _fp1632_unpack(b, off, _n)
                return v[0] if _n == 1 else v
        elif p is Precision.FP1220:
            unpack = struct.Struct(f">{n}i").unpack_from

            def fn(b: bytes, off: int, _u=unpack, _n=n) -> PacketValue:
                v = tuple(k / _FP1220_SCALE for k in _u(b, off))
                return v[0] if _n == 1 else v
        else:
            unpack = struct.Struct(f">{n}{'f' if p is Precision.FLOAT32 else 'd'}").unpack_from
            if n == 1:
                def fn(b: bytes, off: int, _u=unpack) -> PacketValue:
                    return _u(b, off)[0]
            else:
                fn = unpack  # type: ignore[assignment]
        dec = (size, fn)
    _DECODERS[x] = dec
    return dec


def decode_mtdata2(payload: bytes) -> list[MtData2Packet]:
    """The packets of one MTData2 message, in the order sent. Unknown XDIs keep their raw bytes. Raises
    ``XbusError`` (naming the XDI and the byte offset) when a packet overruns the payload or a known type
    has the wrong size: the checksum was right, so the sender built it wrong."""
    out: list[MtData2Packet] = []
    n = len(payload)
    off = 0
    while off < n:
        if n - off < 3:
            raise XbusError(f"MTData2: {n - off} stray bytes at offset {off}, too short for a packet header")
        x = (payload[off] << 8) | payload[off + 1]
        size = payload[off + 2]
        start = off + 3
        off = start + size
        if off > n:
            raise XbusError(f"MTData2: packet XDI 0x{x:04X} at offset {start - 3} claims {size} bytes, "
                            f"only {n - start} left")
        dec = _decoder(x)
        if dec is None:
            out.append(MtData2Packet(x, bytes(payload[start:off])))
            continue
        expected, fn = dec
        if size != expected:
            raise XbusError(f"MTData2: {MtData2Packet(x, b'').name} (XDI 0x{x:04X}) at offset {start - 3} "
                            f"has {size} bytes, expected {expected}")
        out.append(MtData2Packet(x, fn(payload, start)))  # type: ignore[operator]
    return out


def encode_mtdata2_packet(x: int, value: PacketValue) -> bytes:
    """One packet: XDI, size, data. The value must have the shape ``decode_mtdata2`` returns."""
    if not 0 <= x <= 0xFFFF:
        raise XbusError(f"XDI 0x{x:X} does not fit in u16")
    t = x & XDI_TYPE_MASK
    name = MtData2Packet(x, b"").name
    try:
        d: DataId | None = DataId(t)
    except ValueError:
        d = None
    if d is None:
        if not isinstance(value, (bytes, bytearray)):
            raise XbusError(f"XDI 0x{x:04X} is not a type this codec knows: give its value as raw bytes")
        data = bytes(value)
    elif d in INTEGER_FORMATS:
        if not isinstance(value, int) or isinstance(value, bool):
            raise XbusError(f"{name}: value {value!r} must be an int")
        try:
            data = struct.pack(INTEGER_FORMATS[d], value)
        except struct.error:
            raise XbusError(f"{name}: value {value} does not fit in {INTEGER_FORMATS[d]}") from None
    else:
        n = FLOAT_COMPONENTS[d]
        vals = (value,) if n == 1 and isinstance(value, (int, float)) else value
        if not isinstance(vals, tuple | list) or len(vals) != n:
            raise XbusError(f"{name}: expected {n} component(s), got {value!r}")
        p = Precision(x & XDI_PRECISION_MASK)
        try:
            if p is Precision.FLOAT32:
                data = struct.pack(f">{n}f", *vals)
            elif p is Precision.FLOAT64:
                data = struct.pack(f">{n}d", *vals)
            elif p is Precision.FP1220:
                ints = [round(v * _FP1220_SCALE) for v in vals]
                data = struct.pack(f">{n}i", *ints)
            else:
                data = b"".join(_fp1632_pack(v) for v in vals)
        except (struct.error, OverflowError, ValueError) as e:
            raise XbusError(f"{name}: value {value!r} cannot be encoded ({e})") from None
    if len(data) > 255:
        raise XbusError(f"{name}: {len(data)} bytes do not fit the one-byte packet size")
    return struct.pack(">HB", x, len(data)) + data


def encode_mtdata2(packets: Iterable[MtData2Packet | tuple[int, PacketValue]]) -> bytes:
    """An MTData2 payload from packets (or ``(xdi, value)`` pairs), in the order given."""
    return b"".join(encode_mtdata2_packet(x, v) for x, v in packets)


def mtdata2_as_dict(packets: Iterable[MtData2Packet]) -> dict[str, PacketValue | str]:
    """``{"PacketCounter": 42581, "Quaternion": (...), ...}`` keyed by MT Manager's names (unknown XDIs:
    ``"0x1010"`` with the raw bytes as hex), for JSON output."""
    out: dict[str, PacketValue | str] = {}
    for p in packets:
        d = p.data_id
        if isinstance(d, DataId):
            out[DATA_NAMES[d]] = p.value
        else:
            out[f"0x{p.xdi:04X}"] = p.value.hex() if isinstance(p.value, bytes) else p.value
    return out


# --------------------------------------------------------------------------------------------------
# Frames and axes: device frames <-> NED/FRD (module docstring)
# --------------------------------------------------------------------------------------------------

_S2 = math.sqrt(0.5)
Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def quat_local_s_to_ned_frd(q: Sequence[float], coord: CoordSys) -> Quat:
    """q_LS (sensor S -> local L, scalar first) to q_ned_frd (body FRD -> NED)."""
    w, x, y, z = q
    if coord is CoordSys.ENU:
        return ((w + z) * _S2, (x + y) * _S2, (x - y) * _S2, (w - z) * _S2)
    if coord is CoordSys.NED:
        return (x, -w, -z, y)
    return (w, x, -y, -z)


def quat_ned_frd_to_local_s(q: Sequence[float], coord: CoordSys) -> Quat:
    """The exact inverse of ``quat_local_s_to_ned_frd`` (same sign, not merely the same rotation)."""
    a, b, c, d = q
    if coord is CoordSys.ENU:
        return ((a + d) * _S2, (b + c) * _S2, (b - c) * _S2, (a - d) * _S2)
    if coord is CoordSys.NED:
        return (-b, a, d, -c)
    return (a, b, -c, -d)


def vec_local_to_ned(v: Sequence[float], coord: CoordSys) -> Vec3:
    x, y, z = v
    if coord is CoordSys.ENU:
        return (y, x, -z)
    if coord is CoordSys.NED:
        return (x, y, z)
    return (x, -y, -z)


def vec_ned_to_local(v: Sequence[float], coord: CoordSys) -> Vec3:
    n, e, d = v
    if coord is CoordSys.ENU:
        return (e, n, -d)
    if coord is CoordSys.NED:
        return (n, e, d)
    return (n, -e, -d)


def vec_s_to_frd(v: Sequence[float]) -> Vec3:
    """Sensor frame (x forward, y left, z up) to FRD; its own inverse."""
    x, y, z = v
    return (x, -y, -z)


def quat_from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """q for R = Rz(yaw) Ry(pitch) Rx(roll), scalar first."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def euler_zyx_from_quat(q: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of R(q) = Rz(yaw) Ry(pitch) Rx(roll); yaw in [-pi, pi)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = ssa(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
    return roll, pitch, yaw


# --------------------------------------------------------------------------------------------------
# MTData2 <-> ImuSample
# --------------------------------------------------------------------------------------------------


class SampleTimeUnwrapper:
    """SampleTimeFine (u32, 10 kHz ticks, wraps every 4.97 days) to seconds on one monotonic timeline.

    Forward steps are taken modulo 2**32, so a wrap is seamless. With the PacketCounter (u16, one per MTData2
    message) and the message period known (``period_ticks``), each step is checked against the counter's:
    a gap (samples lost on the line, a cable pulled from a powered device) moves both clocks alike and is kept;
    a step the counter does not bear out (the clock jumped, or a corrupted time that passed the checksum)
    counts in ``jumps`` and the timeline moves by the counter's step instead (at most ``MAX_JUMP_PERIODS``,
    else one period), so it neither leaps nor runs backwards. Without the counter, a step back (the device
    restarted its clock, or a sample arrived out of order) counts in ``backward_jumps`` and re-anchors: the
    sample gets the previous time and the timeline carries on from there. ``resync(gap_s)``, from a driver
    that has just configured the device again after an outage of ``gap_s`` (by its own clock): when the next
    step is not borne out by the counter (the device rebooted: its clock and counter start again from 0),
    that sample is placed ``gap_s`` after the last one instead. No offset is subtracted: t_s starts at the
    device's own clock."""

    WRAP = 1 << 32
    COUNTER_WRAP = 1 << 16
    MAX_JUMP_PERIODS = 100  # a disagreement bigger than this (1 s at 100 Hz) is not believed from the counter

    def __init__(self, period_ticks: int | None = None) -> None:
        self.ticks = 0  # unwrapped
        self.wraps = 0
        self.backward_jumps = 0
        self.jumps = 0  # steps the packet counter did not bear out (class docstring)
        self.resyncs = 0
        self.period_ticks = period_ticks
        self._last: int | None = None
        self._last_counter: int | None = None
        self._resync_ticks: int | None = None

    def resync(self, gap_s: float) -> None:
        """After an outage of ``gap_s``: if the next step is not the device's own (class docstring), place that
        sample ``gap_s`` after the last one (rounded to the period when it is known), then go on from its clock."""
        if self._last is None:
            return
        gap = max(0, round(gap_s * SAMPLE_TIME_FINE_HZ))
        if self.period_ticks:
            gap = max(1, round(gap / self.period_ticks)) * self.period_ticks
        self._resync_ticks = gap

    def _forward(self, step: int, raw: int, last: int) -> None:
        self.ticks += step
        if raw < last:
            self.wraps += 1

    def unwrap(self, raw: int, counter: int | None = None) -> float:
        """Seconds on the timeline for one raw SampleTimeFine (and its PacketCounter, when sent)."""
        raw &= 0xFFFFFFFF
        last = self._last
        resync, self._resync_ticks = self._resync_ticks, None
        if last is None:
            self.ticks = raw
        else:
            step = (raw - last) & 0xFFFFFFFF
            period = self.period_ticks
            lc = self._last_counter
            if counter is not None and lc is not None and period:
                n = (counter - lc) & 0xFFFF
                periods = round(step / period)
                if n and abs(step - periods * period) <= period // 2 and (periods - n) % self.COUNTER_WRAP == 0:
                    self._forward(step, raw, last)
                elif resync is not None:
                    # configured again: in Config state the device's clock runs on but it counts no messages,
                    # so the counter cannot vouch for this step; its clock is kept when it agrees with the
                    # outage the driver measured, else (a reboot restarted it) the driver's measure is used
                    if 0.5 * resync - 5000 <= step <= 2 * resync + 5000:
                        self._forward(step, raw, last)
                    else:
                        self.resyncs += 1
                        self.ticks += resync
                else:
                    self.jumps += 1
                    self.ticks += (n if 1 <= n <= self.MAX_JUMP_PERIODS else 1) * period
            elif step < 0x80000000 and resync is None:
                self._forward(step, raw, last)
            elif resync is not None:
                self.resyncs += 1
                self.ticks += resync
            else:
                self.backward_jumps += 1
        self._last = raw
        self._last_counter = counter
        return self.ticks / SAMPLE_TIME_FINE_HZ

    UNWRAP_WINDOW = 4096  # samples looked at per step of ``unwrap_many`` (bounds its work to linear)

    def unwrap_many(self, raw: Sequence[int], counter: Sequence[int] | None) -> list[float]:
        """``[self.unwrap(r, c) for r, c in zip(raw, counter)]``, the same times and counts: the steps the
        counter bears out (a forward step of whole periods matching the counter's, no resync pending: ``unwrap``'s
        first branch) are taken as numpy columns, a window at a time; every other sample goes through ``unwrap``
        itself. For reading a recording's hour of samples at once (the sea-trial import)."""
        n = len(raw)
        if counter is None:
            return [self.unwrap(r) for r in raw]
        if len(counter) != n:
            raise ValueError(f"unwrap_many: {n} times but {len(counter)} counters")
        out: list[float] = []
        r_all = np.asarray(raw, dtype=np.int64) & 0xFFFFFFFF
        c_all = np.asarray(counter, dtype=np.int64)
        period = self.period_ticks
        i = 0
        while i < n:
            last, lc = self._last, self._last_counter
            if not period or last is None or lc is None or self._resync_ticks is not None:
                out.append(self.unwrap(int(r_all[i]), int(c_all[i])))
                i += 1
                continue
            r = r_all[i:i + self.UNWRAP_WINDOW]
            c = c_all[i:i + self.UNWRAP_WINDOW]
            prev_r = np.concatenate(([last], r[:-1]))
            step = (r - prev_r) & 0xFFFFFFFF
            steps_n = (c - np.concatenate(([lc], c[:-1]))) & 0xFFFF
            periods = np.round(step / period).astype(np.int64)  # Python's round: half to even, as np.round
            ok = (steps_n != 0) & (np.abs(step - periods * period) <= period // 2) & (
                (periods - steps_n) % self.COUNTER_WRAP == 0)
            k = len(ok) if ok.all() else int(np.argmin(ok))
            if k == 0:
                out.append(self.unwrap(int(r_all[i]), int(c_all[i])))
                i += 1
                continue
            ticks = self.ticks + np.cumsum(step[:k])
            out.extend((ticks / SAMPLE_TIME_FINE_HZ).tolist())
            self.wraps += int(np.count_nonzero(r[:k] < prev_r[:k]))
            self.ticks = int(ticks[-1])
            self._last, self._last_counter = int(r[k - 1]), int(c[k - 1])
            i += k
        return out


_NAN3: Vec3 = (math.nan, math.nan, math.nan)


def imu_sample_from_mtdata2(packets: Sequence[MtData2Packet], unwrapper: SampleTimeUnwrapper) -> ImuSample:
    """One ``ImuSample`` in NED/FRD from one MTData2 message (axes: module docstring).

    Needs SampleTimeFine (for ``t_s``) and an orientation (Quaternion, or EulerAngles): without them
    raises ``XbusError``. Missing RateOfTurn / Acceleration become NaN; missing FreeAcceleration /
    MagneticField keep ImuSample's zero defaults. roll, pitch and heading are derived from the quaternion.
    """
    by: dict[int, MtData2Packet] = {p.xdi & XDI_TYPE_MASK: p for p in packets}
    stf = by.get(DataId.SAMPLE_TIME_FINE)
    if stf is None:
        raise XbusError("MTData2 without SampleTimeFine: the sample cannot be placed on the navigation timeline")
    qp = by.get(DataId.QUATERNION)
    if qp is not None:
        q = quat_local_s_to_ned_frd(qp.value, qp.coord)  # type: ignore[arg-type]
    else:
        ep = by.get(DataId.EULER_ANGLES)
        if ep is None:
            raise XbusError("MTData2 without Quaternion or EulerAngles: no orientation")
        r, p_, y = (math.radians(a) for a in ep.value)  # type: ignore[union-attr]
        if not (math.isfinite(r) and math.isfinite(p_) and math.isfinite(y)):
            # an inf passes the checksum as any float does, and math.cos(inf) raises ValueError: refused here
            # the driver counts it as a bad payload instead of its reader dying (found by make fuzz)
            raise XbusError(f"MTData2: EulerAngles {tuple(ep.value)} not finite: no orientation")  # type: ignore[arg-type]
        q = quat_local_s_to_ned_frd(quat_from_euler_zyx(r, p_, y), ep.coord)
    roll, pitch, heading = euler_zyx_from_quat(q)
    gyro = by.get(DataId.RATE_OF_TURN)
    acc = by.get(DataId.ACCELERATION)
    free = by.get(DataId.FREE_ACCELERATION)
    mag = by.get(DataId.MAGNETIC_FIELD)
    status = by.get(DataId.STATUS_WORD)
    counter = by.get(DataId.PACKET_COUNTER)
    raw_t = int(stf.value)  # type: ignore[arg-type]
    extra = {}
    if free is not None:
        extra["free_accel_ned_mps2"] = vec_local_to_ned(free.value, free.coord)  # type: ignore[arg-type]
    if mag is not None:
        extra["mag_frd"] = vec_s_to_frd(mag.value)  # type: ignore[arg-type]
    return ImuSample(
        t_s=unwrapper.unwrap(raw_t, int(counter.value) if counter is not None else None),  # type: ignore[arg-type]
        quat_wxyz=q,
        roll_rad=roll,
        pitch_rad=pitch,
        heading_rad=heading,
        gyro_frd_radps=vec_s_to_frd(gyro.value) if gyro is not None else _NAN3,  # type: ignore[arg-type]
        accel_frd_mps2=vec_s_to_frd(acc.value) if acc is not None else _NAN3,  # type: ignore[arg-type]
        status_word=int(status.value) if status is not None else 0,  # type: ignore[arg-type]
        packet_counter=int(counter.value) if counter is not None else 0,  # type: ignore[arg-type]
        sample_time_fine=raw_t,
        **extra,
    )


# What the MTi emulator streams by default and the driver asks for: float32, ENU, as the device
# ships (the order is the one MT Manager uses).
IMU_XDIS: tuple[int, ...] = (
    xdi(DataId.PACKET_COUNTER),
    xdi(DataId.SAMPLE_TIME_FINE),
    xdi(DataId.QUATERNION),
    xdi(DataId.ACCELERATION),
    xdi(DataId.FREE_ACCELERATION),
    xdi(DataId.RATE_OF_TURN),
    xdi(DataId.MAGNETIC_FIELD),
    xdi(DataId.STATUS_WORD),
)
# types an ImuSample can be turned into (DeltaV / DeltaQ need the sample interval)
IMU_ENCODABLE = frozenset((DataId.PACKET_COUNTER, DataId.SAMPLE_TIME_FINE, DataId.QUATERNION,
                           DataId.EULER_ANGLES, DataId.ACCELERATION, DataId.FREE_ACCELERATION,
                           DataId.RATE_OF_TURN, DataId.MAGNETIC_FIELD, DataId.STATUS_WORD,
                           DataId.DELTA_V, DataId.DELTA_Q))


def sample_time_fine_of(t_s: float) -> int:
    """The raw SampleTimeFine a device would stamp at ``t_s`` (rounded to the tick, wrapped to u32)."""
    return round(t_s * SAMPLE_TIME_FINE_HZ) & 0xFFFFFFFF


def imu_sample_to_mtdata2(sample: ImuSample, xdis: Sequence[int] = IMU_XDIS, *, packet_counter: int | None = None,
                          dt_s: float = 0.01) -> list[MtData2Packet]:
    """The MTData2 packets a device in the frames of ``xdis`` would send for ``sample``: the inverse of
    ``imu_sample_from_mtdata2`` (same signs, so wire-representable samples round-trip bit for bit).
    ``packet_counter`` defaults to the sample's; ``dt_s`` is the interval DeltaV and DeltaQ integrate
    over. Raises ``XbusError`` for a type an ImuSample does not carry (Temperature, BaroPressure)."""
    out: list[MtData2Packet] = []
    for x in xdis:
        t = x & XDI_TYPE_MASK
        if t not in IMU_ENCODABLE:
            raise XbusError(f"{MtData2Packet(x, b'').name} (XDI 0x{x:04X}) is not carried by an ImuSample")
        coord = CoordSys(x & XDI_COORD_MASK) if (x & XDI_COORD_MASK) != 0xC else CoordSys.ENU
        v: PacketValue
        if t == DataId.PACKET_COUNTER:
            v = (sample.packet_counter if packet_counter is None else packet_counter) & 0xFFFF
        elif t == DataId.SAMPLE_TIME_FINE:
            v = sample_time_fine_of(sample.t_s)
        elif t == DataId.STATUS_WORD:
            v = sample.status_word & 0xFFFFFFFF
        elif t == DataId.QUATERNION:
            v = quat_ned_frd_to_local_s(sample.quat_wxyz, coord)
        elif t == DataId.EULER_ANGLES:
            v = tuple(math.degrees(a) for a in euler_zyx_from_quat(quat_ned_frd_to_local_s(sample.quat_wxyz,
                                                                                             coord)))
        elif t == DataId.FREE_ACCELERATION:
            v = vec_ned_to_local(sample.free_accel_ned_mps2, coord)
        elif t == DataId.ACCELERATION:
            v = vec_s_to_frd(sample.accel_frd_mps2)
        elif t == DataId.RATE_OF_TURN:
            v = vec_s_to_frd(sample.gyro_frd_radps)
        elif t == DataId.MAGNETIC_FIELD:
            v = vec_s_to_frd(sample.mag_frd)
        elif t == DataId.DELTA_V:
            v = tuple(a * dt_s for a in vec_s_to_frd(sample.accel_frd_mps2))
        else:  # DELTA_Q: the rotation over dt_s at the sample's rate of turn
            w = vec_s_to_frd(sample.gyro_frd_radps)
            rate = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
            half = 0.5 * rate * dt_s
            k = math.sin(half) / rate if rate > 0.0 else 0.5 * dt_s
            v = (math.cos(half), w[0] * k, w[1] * k, w[2] * k)
        out.append(MtData2Packet(x, v))
    return out


def encode_imu_sample(sample: ImuSample, xdis: Sequence[int] = IMU_XDIS, *, packet_counter: int | None = None,
                      dt_s: float = 0.01) -> bytes:
    """The whole MTData2 frame a device would send for ``sample`` (see ``imu_sample_to_mtdata2``)."""
    packets = imu_sample_to_mtdata2(sample, xdis, packet_counter=packet_counter, dt_s=dt_s)
    return encode_frame(MID.MT_DATA2, encode_mtdata2(packets))


class ImuFrameEncoder:
    """``encode_imu_sample`` for one output configuration, worked out once: the same bytes, in one
    ``struct`` call per sample (the SITL streams 100 frames a simulated second, at up to 50 times real time).

    Takes the float32 configurations of the types an ``ImuSample`` carries without an interval (counter,
    time, status, quaternion, acceleration, free acceleration, rate of turn, magnetic field) in any frame;
    anything else (Euler angles, DeltaV/DeltaQ, fixed-point precisions) goes through ``encode_imu_sample``."""

    _FAST = frozenset((DataId.PACKET_COUNTER, DataId.SAMPLE_TIME_FINE, DataId.STATUS_WORD, DataId.QUATERNION,
                       DataId.ACCELERATION, DataId.FREE_ACCELERATION, DataId.RATE_OF_TURN, DataId.MAGNETIC_FIELD))

    def __init__(self, xdis: Sequence[int]) -> None:
        self.xdis = tuple(xdis)
        self.fast = all((x & XDI_TYPE_MASK) in self._FAST and (
            (x & XDI_TYPE_MASK) in INTEGER_FORMATS or (x & XDI_PRECISION_MASK) == Precision.FLOAT32)
            and (x & XDI_COORD_MASK) != 0xC for x in self.xdis)
        self._plan: list[tuple[DataId, CoordSys]] = []
        fmt = [">"]
        size = 0
        for x in self.xdis if self.fast else ():
            t = DataId(x & XDI_TYPE_MASK)
            if t in INTEGER_FORMATS:
                code = INTEGER_FORMATS[t].lstrip(">")
                n_bytes = struct.calcsize(">" + code)
            else:
                code = f"{FLOAT_COMPONENTS[t]}f"
                n_bytes = 4 * FLOAT_COMPONENTS[t]
            fmt.append(f"HB{code}")
            size += 3 + n_bytes
            self._plan.append((t, CoordSys(x & XDI_COORD_MASK)))
        self._struct = struct.Struct("".join(fmt)) if self.fast else None
        self._head = (encode_frame(MID.MT_DATA2, bytes(size))[:-1 - size]) if self.fast else b""

    def encode(self, sample: ImuSample, packet_counter: int | None = None, dt_s: float = 0.01) -> bytes:
        if not self.fast:
            return encode_imu_sample(sample, self.xdis, packet_counter=packet_counter, dt_s=dt_s)
        vals: list[float | int] = []
        for x, (t, coord) in zip(self.xdis, self._plan, strict=True):
            vals.append(x)
            if t == DataId.PACKET_COUNTER:
                vals += (2, (sample.packet_counter if packet_counter is None else packet_counter) & 0xFFFF)
            elif t == DataId.SAMPLE_TIME_FINE:
                vals += (4, sample_time_fine_of(sample.t_s))
            elif t == DataId.STATUS_WORD:
                vals += (4, sample.status_word & 0xFFFFFFFF)
            elif t == DataId.QUATERNION:
                vals.append(16)
                vals += quat_ned_frd_to_local_s(sample.quat_wxyz, coord)
            elif t == DataId.FREE_ACCELERATION:
                vals.append(12)
                vals += vec_ned_to_local(sample.free_accel_ned_mps2, coord)
            else:
                v = sample.accel_frd_mps2 if t == DataId.ACCELERATION else (
                    sample.gyro_frd_radps if t == DataId.RATE_OF_TURN else sample.mag_frd)
                vals += (12, v[0], -v[1], -v[2])  # FRD -> sensor (x forward, y left, z up)
        assert self._struct is not None
        body = self._head + self._struct.pack(*vals)
        return body + bytes(((-sum(body[1:])) & 0xFF,))


class ImuFrameDecoder:
    """``imu_sample_from_mtdata2(decode_mtdata2(payload), unwrapper)`` for the MTData2 layout a device was
    configured with, in one ``struct`` call per message: the driver's path at 100 Hz (the generic one builds a
    packet object per field and a dict, about ten times the work).

    The layout is the one ``ImuFrameEncoder`` packs fast (float32 or integer types an ``ImuSample`` carries,
    any coordinate system, each type once, SampleTimeFine and Quaternion among them); the packet headers of
    each payload are checked against it, and a payload that differs (another layout, a wrong size) or a
    layout outside that set goes through the generic decoder, errors included. The conversions are the
    generic path's own functions, so the sample is the same object field for field (a test holds them equal)."""

    def __init__(self, xdis: Sequence[int] = IMU_XDIS) -> None:
        self.xdis = tuple(xdis)
        types = [x & XDI_TYPE_MASK for x in self.xdis]
        self.fast = (len(set(types)) == len(types) and DataId.SAMPLE_TIME_FINE in types
                     and DataId.QUATERNION in types and all(
                         t in ImuFrameEncoder._FAST and (x & XDI_COORD_MASK) != 0xC
                         and (t in INTEGER_FORMATS or (x & XDI_PRECISION_MASK) == Precision.FLOAT32)
                         for x, t in zip(self.xdis, types, strict=True)))
        fmt = [">"]
        heads: list[int] = []
        want: list[int] = []
        at: dict[int, tuple[int, CoordSys]] = {}  # data type -> (index of its first value, coordinate system)
        k = 0
        for x, t in zip(self.xdis, types, strict=True) if self.fast else ():
            if t in INTEGER_FORMATS:
                code, n_vals, size = INTEGER_FORMATS[DataId(t)].lstrip(">"), 1, struct.calcsize(INTEGER_FORMATS[t])
            else:
                n_vals = FLOAT_COMPONENTS[DataId(t)]
                code, size = f"{n_vals}f", 4 * n_vals
            fmt.append(f"HB{code}")
            heads += (k, k + 1)
            want += (x, size)
            at[t] = (k + 2, CoordSys(x & XDI_COORD_MASK))
            k += 2 + n_vals
        self._struct = struct.Struct("".join(fmt)) if self.fast else None
        self.size = self._struct.size if self._struct is not None else -1
        self._heads = operator.itemgetter(*heads) if heads else None
        self._want = tuple(want)

        def first(t: DataId) -> int:  # index of the type's first value in the unpacked tuple; -1: not sent
            return at[t][0] if t in at else -1

        self._q = first(DataId.QUATERNION)
        self._q_coord = at[DataId.QUATERNION][1] if self.fast else CoordSys.ENU
        self._t = first(DataId.SAMPLE_TIME_FINE)
        self._gyro, self._acc, self._mag = (first(DataId.RATE_OF_TURN), first(DataId.ACCELERATION),
                                            first(DataId.MAGNETIC_FIELD))
        self._free = first(DataId.FREE_ACCELERATION)
        self._free_coord = at[DataId.FREE_ACCELERATION][1] if self._free >= 0 else CoordSys.ENU
        self._status, self._counter = first(DataId.STATUS_WORD), first(DataId.PACKET_COUNTER)

    def sample(self, payload: bytes, unwrapper: SampleTimeUnwrapper) -> ImuSample:
        """The sample of one MTData2 payload; ``XbusError`` as the generic decoder raises it."""
        st = self._struct
        if st is None or len(payload) != self.size:
            return imu_sample_from_mtdata2(decode_mtdata2(payload), unwrapper)
        v = st.unpack(payload)
        if self._heads(v) != self._want:  # type: ignore[misc]
            return imu_sample_from_mtdata2(decode_mtdata2(payload), unwrapper)
        i = self._q
        q = quat_local_s_to_ned_frd(v[i:i + 4], self._q_coord)
        roll, pitch, heading = euler_zyx_from_quat(q)
        i = self._gyro
        gyro = (v[i], -v[i + 1], -v[i + 2]) if i >= 0 else _NAN3  # vec_s_to_frd, inlined
        i = self._acc
        acc = (v[i], -v[i + 1], -v[i + 2]) if i >= 0 else _NAN3
        i = self._mag
        mag = (v[i], -v[i + 1], -v[i + 2]) if i >= 0 else (0.0, 0.0, 0.0)
        i = self._free
        free = vec_local_to_ned(v[i:i + 3], self._free_coord) if i >= 0 else (0.0, 0.0, 0.0)
        status = v[self._status] if self._status >= 0 else 0
        counter = v[self._counter] if self._counter >= 0 else None
        raw_t = v[self._t]
        return ImuSample(unwrapper.unwrap(raw_t, counter), q, roll, pitch, heading, gyro, acc, free, mag, status,
                         counter if counter is not None else 0, raw_t)
