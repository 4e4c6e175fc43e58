"""The MTData2 payloads of a capture decoded as numpy columns, for the importer's speed.

An hour of 100 Hz MTi data is 360 000 payloads; the driver's per-message decoder (``drivers.xbus.ImuFrameDecoder``,
one ``struct`` call and the conversions in Python floats) costs about 12 us each, most of an import's time.
Here every payload of the layout the device was configured with (the first MTData2's packets: the types
``ImuFrameDecoder`` takes fast, plus UtcTime) is read at once through a numpy structured dtype, its packet
headers checked row by row, and the conversions done as ``ImuFrameDecoder`` does them: the same arithmetic
on float64 columns (IEEE operations, each rounded as Python rounds it) and the functions that are not plain
arithmetic (atan2, asin, ``ssa``) called from ``math`` per value, so each value is the driver's to the bit
(``tests/unit/test_trials_import.py`` holds the samples equal); the values stay numpy columns
(``drivers.tlog.ImuColumns``) down to the tlog writer, without an object per sample. SampleTimeFine is not
unwrapped here: the reader places every sample with the driver's ``SampleTimeUnwrapper``, in stream order,
payloads of another layout (decoded by the generic path) included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from drivers.tlog import ImuColumns
from drivers.vocab.messages import ssa
from drivers.xbus import (
    FLOAT_COMPONENTS,
    INTEGER_FORMATS,
    MID,
    XDI_COORD_MASK,
    XDI_TYPE_MASK,
    CoordSys,
    DataId,
    ImuFrameDecoder,
    XbusError,
    XbusFrame,
    XbusStreamDecoder,
    decode_mtdata2,
)

UTC_TIME_XDI = 0x1010  # MTData2 UtcTime: ns u32, year u16, month, day, hour, minute, second, flags u8
UTC_TIME_SIZE = 12
UTC_VALID_TIME_OF_DAY = 0x02
_UTC_FIELDS = (("ns", ">u4"), ("year", ">u2"), ("month", "u1"), ("day", "u1"), ("hour", "u1"), ("minute", "u1"),
               ("second", "u1"), ("flags", "u1"))
_INT_DTYPES = {">H": ">u2", ">I": ">u4"}
_S2 = math.sqrt(0.5)  # as drivers.xbus's


@dataclass
class BulkSamples:
    """The columns of the payloads of the configured layout; ``row[i]``: payload i's row, -1 for a payload the
    generic decoder takes (its packet headers differ). ``imu``: every field of ``ImuSample`` but ``t_s`` (NaN
    there: the reader places the samples), as ``drivers.tlog.ImuColumns``; ``counter`` None when the layout
    has no PacketCounter (``imu``'s is then 0, as the driver's sample holds)."""

    row: np.ndarray
    imu: ImuColumns
    counter: np.ndarray | None
    # UtcTime, when the layout carries it: the days since 0001-01-01 (-1: no valid time of day, or no valid date)
    # and the time of day (s)
    utc_ordinal: np.ndarray | None
    utc_time_of_day_s: np.ndarray | None


def utc_time_of_day_s(hour: object, minute: object, second: object, ns: object) -> object:
    """The seconds of the day of a UtcTime's fields, scalars or float64 columns, in one order of operations (so
    the per-payload and the columnar reading agree to the bit)."""
    return hour * 3600.0 + minute * 60.0 + second + ns * 1e-9  # type: ignore[operator]


def _layout(payload: bytes) -> tuple[np.dtype, list[tuple[str, int, int]], list[int]] | None:
    """The structured dtype of payloads laid out as ``payload`` is, the (field, XDI, size) of each packet header,
    and the XDIs other than UtcTime; None when that layout is not one ``ImuFrameDecoder`` takes fast."""
    try:
        packets = decode_mtdata2(payload)
    except XbusError:
        return None
    fields: list[tuple] = []
    heads: list[tuple[str, int, int]] = []
    xdis: list[int] = []
    off = 0
    utc = False
    for k, pk in enumerate(packets):
        size = payload[off + 2]
        off += 3 + size
        t = pk.xdi & XDI_TYPE_MASK
        fields += [(f"x{k}", ">u2"), (f"n{k}", "u1")]
        heads.append((f"x{k}", pk.xdi, size))
        if t == UTC_TIME_XDI and size == UTC_TIME_SIZE and not utc:
            utc = True
            fields += [(f"utc_{name}", dt) for name, dt in _UTC_FIELDS]
            continue
        xdis.append(pk.xdi)
        if t in INTEGER_FORMATS:
            fields.append((f"t{t:04x}", _INT_DTYPES[INTEGER_FORMATS[DataId(t)]]))
        elif t in FLOAT_COMPONENTS and size == 4 * FLOAT_COMPONENTS[DataId(t)]:
            fields.append((f"t{t:04x}", ">f4", (FLOAT_COMPONENTS[DataId(t)],)))
        else:
            return None
    if not ImuFrameDecoder(xdis).fast:
        return None
    dt = np.dtype(fields)
    return (dt, heads, xdis) if dt.itemsize == len(payload) else None


def _quat_to_ned_frd(q: np.ndarray, coord: CoordSys) -> np.ndarray:
    """``drivers.xbus.quat_local_s_to_ned_frd`` on rows."""
    w, x, y, z = (q[:, k] for k in range(4))
    if coord is CoordSys.ENU:
        cols = ((w + z) * _S2, (x + y) * _S2, (x - y) * _S2, (w - z) * _S2)
    elif coord is CoordSys.NED:
        cols = (x, -w, -z, y)
    else:
        cols = (w, x, -y, -z)
    return np.stack(cols, axis=1)


def _vec_to_ned(v: np.ndarray, coord: CoordSys) -> np.ndarray:
    """``drivers.xbus.vec_local_to_ned`` on rows."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    if coord is CoordSys.ENU:
        cols = (y, x, -z)
    elif coord is CoordSys.NED:
        cols = (x, y, z)
    else:
        cols = (x, -y, -z)
    return np.stack(cols, axis=1)


def _s_to_frd(v: np.ndarray) -> np.ndarray:
    return np.stack((v[:, 0], -v[:, 1], -v[:, 2]), axis=1)


def _clip1(v: np.ndarray) -> np.ndarray:
    """``max(-1.0, min(1.0, v))`` as Python evaluates it, NaN included (it gives 1.0, not NaN)."""
    m = np.where(v < 1.0, v, 1.0)
    return np.where(m > -1.0, m, -1.0)


def bulk_samples(payloads: np.ndarray, template: bytes) -> BulkSamples | None:
    """The columns of the payloads (rows of a uint8 matrix, each as long as ``template``) laid out as ``template``
    is (module docstring); None when that layout is not one to read in bulk (the caller then decodes each
    payload as the driver does)."""
    got = _layout(template)
    if got is None or payloads.shape[1] != len(template):
        return None
    dt, heads, xdis = got
    rec = np.ascontiguousarray(payloads).view(dt).reshape(-1)
    ok = np.ones(len(rec), dtype=bool)
    for name, x, n in heads:
        ok &= (rec[name] == x) & (rec[f"n{name[1:]}"] == n)
    rec = rec[ok]
    row = np.full(len(ok), -1, dtype=np.int64)
    row[ok] = np.arange(len(rec))
    n_rows = len(rec)
    coord = {x & XDI_TYPE_MASK: CoordSys(x & XDI_COORD_MASK) for x in xdis}

    def col(t: DataId) -> np.ndarray | None:
        name = f"t{int(t):04x}"
        return rec[name].astype(np.float64) if name in rec.dtype.names else None  # type: ignore[operator]

    q = _quat_to_ned_frd(col(DataId.QUATERNION), coord[DataId.QUATERNION])  # type: ignore[arg-type]
    w, x, y, z = (q[:, k] for k in range(4))
    # drivers.xbus.euler_zyx_from_quat: the arithmetic on columns, the functions per value
    roll = list(map(math.atan2, (2.0 * (w * x + y * z)).tolist(), (1.0 - 2.0 * (x * x + y * y)).tolist()))
    pitch = list(map(math.asin, _clip1(2.0 * (w * y - z * x)).tolist()))
    heading = list(map(ssa, map(math.atan2, (2.0 * (w * z + x * y)).tolist(), (1.0 - 2.0 * (y * y + z * z)).tolist())))
    nan3 = np.full((n_rows, 3), math.nan)
    zero3 = np.zeros((n_rows, 3))
    gyro, acc, mag, free = (col(DataId.RATE_OF_TURN), col(DataId.ACCELERATION), col(DataId.MAGNETIC_FIELD),
                            col(DataId.FREE_ACCELERATION))

    def ints(t: DataId) -> np.ndarray | None:
        name = f"t{int(t):04x}"
        return rec[name].astype(np.int64) if name in rec.dtype.names else None  # type: ignore[operator]

    counter, status = ints(DataId.PACKET_COUNTER), ints(DataId.STATUS_WORD)
    zeros = np.zeros(n_rows, dtype=np.int64)
    imu = ImuColumns(
        t_s=np.full(n_rows, math.nan), quat_wxyz=np.ascontiguousarray(q), roll_rad=np.array(roll, dtype=np.float64),
        pitch_rad=np.array(pitch, dtype=np.float64), heading_rad=np.array(heading, dtype=np.float64),
        gyro_frd_radps=_s_to_frd(gyro) if gyro is not None else nan3,
        accel_frd_mps2=_s_to_frd(acc) if acc is not None else nan3,
        free_accel_ned_mps2=_vec_to_ned(free, coord[DataId.FREE_ACCELERATION]) if free is not None else zero3,
        mag_frd=_s_to_frd(mag) if mag is not None else zero3,
        status_word=status if status is not None else zeros,
        packet_counter=counter if counter is not None else zeros,
        sample_time_fine=ints(DataId.SAMPLE_TIME_FINE))  # type: ignore[arg-type]
    out = BulkSamples(row=row, imu=imu, counter=counter, utc_ordinal=None, utc_time_of_day_s=None)
    if "utc_ns" in rec.dtype.names:  # type: ignore[operator]
        ordinal = np.full(n_rows, -1, dtype=np.int64)
        dates = (rec["utc_year"].astype(np.int64) * 10000 + rec["utc_month"].astype(np.int64) * 100
                 + rec["utc_day"].astype(np.int64))
        valid = (rec["utc_flags"] & UTC_VALID_TIME_OF_DAY) != 0
        for ymd in np.unique(dates[valid]).tolist():
            try:
                o = datetime(ymd // 10000, ymd // 100 % 100, ymd % 100, tzinfo=UTC).toordinal()
            except ValueError:
                continue  # not a date: no UTC for these samples, as the per-payload reading gives
            ordinal[valid & (dates == ymd)] = o
        out.utc_ordinal = ordinal
        f64 = np.float64
        out.utc_time_of_day_s = utc_time_of_day_s(rec["utc_hour"].astype(f64), rec["utc_minute"].astype(f64),
                                                  rec["utc_second"].astype(f64),
                                                  rec["utc_ns"].astype(f64))  # type: ignore[assignment]
    return out


@dataclass
class FramedCapture:
    """A capture's frames as ``XbusStreamDecoder`` finds them, in two parts: the runs of back-to-back frames
    alike (the MTData2 stream: same MID, same length, headers and checksums right) as the rows of one payload
    matrix, and the frames elsewhere (the configuration, what is around garbage or a cut) as the decoder
    gives them. ``mt`` is the MTData2 messages in stream order: a row of ``payloads`` (int) or a frame."""

    frames: list[XbusFrame]  # the frames outside the runs, every MID, stream offsets
    mt: list[XbusFrame | int]
    payloads: np.ndarray  # (rows, payload length) uint8
    row_offsets: np.ndarray  # each row's frame's stream offset
    template: bytes  # the first MTData2 payload: its layout is the rows' (a row may still differ inside)
    bad_checksum: int = 0
    truncated: int = 0
    rejects: list[tuple[str, int]] = field(default_factory=list)  # (reason, stream offset) as the decoder's

    @property
    def n_frames(self) -> int:
        return len(self.frames) + len(self.row_offsets)


RUN_MIN_FRAMES = 8  # a shorter run is left to the decoder (a run's set-up costs more than its frames)
_PROBE_BYTES = 1 << 16  # where the first MTData2 frame (the runs' template) is looked for


def _decoder_pass(dec: XbusStreamDecoder, base: int, chunk: bytes, out: FramedCapture, *, final: bool) -> None:
    frames = dec.feed(chunk)
    if final:
        frames += dec.finish()
    for f in frames:
        f = f._replace(offset=f.offset + base)
        out.frames.append(f)
        if f.mid == MID.MT_DATA2:
            out.mt.append(f)


def _close_decoder(dec: XbusStreamDecoder, base: int, out: FramedCapture) -> None:
    c = dec.counters
    out.bad_checksum += c.bad_checksum
    out.truncated += c.truncated
    out.rejects += [(kind, off + base) for kind, off, _raw in dec.rejects]


def split_capture(data: bytes) -> FramedCapture:
    """The frames of ``data`` exactly as one ``XbusStreamDecoder(keep_rejects=True)`` fed it whole finds them
    (the same frames, order, counts of bad checksums and cut frames, rejects and offsets), the long runs of
    MTData2 frames alike taken as one matrix instead of a frame object each.

    Why it is the decoder's result: the decoder is incremental, so its state after a prefix it has judged to the
    last byte (nothing held back as an unfinished frame, the last thing it met a good frame) is a fresh
    decoder's; from such a point, frames that are each valid and back to back are each found where the last
    ended, and nothing else happens. So the stream is decoded by decoders fed up to candidate frame ends; at each
    point where one has nothing held back and has just given a frame ending there, the run of valid template
    frames from there (found by numpy: header bytes and checksum, a cumulative byte sum mod 256) is taken whole,
    and a fresh decoder goes on after it."""
    arr = np.frombuffer(data, dtype=np.uint8)
    n = len(arr)
    probe = XbusStreamDecoder()
    first = next((f for f in probe.feed(data[:_PROBE_BYTES]) if f.mid == MID.MT_DATA2), None)
    out = FramedCapture(frames=[], mt=[], payloads=np.zeros((0, 0), dtype=np.uint8),
                        row_offsets=np.zeros(0, dtype=np.int64), template=first.data if first else b"")
    if first is None:  # no MTData2 in the head: no template, the decoder alone
        dec = XbusStreamDecoder(keep_rejects=True)
        _decoder_pass(dec, 0, data, out, final=True)
        _close_decoder(dec, 0, out)
        return out
    head = bytes(arr[first.offset:first.offset + (6 if first.data and len(first.data) > 254 else 4)])
    flen = len(head) + len(first.data) + 1
    # candidate frames: the template's header bytes, checksum right (bus id .. checksum sum to 0 mod 256)
    starts = np.flatnonzero(arr[:max(n - flen + 1, 0)] == head[0])
    for k in range(1, len(head)):
        starts = starts[arr[starts + k] == head[k]]
    csum = np.cumsum(arr, dtype=np.uint8)  # wraps: the sums mod 256
    starts = starts[(csum[starts + flen - 1] - csum[starts]) == 0]
    is_frame = np.zeros(n + 1, dtype=bool)
    is_frame[starts] = True
    ends = starts + flen
    blocks: list[tuple[int, int]] = []  # (start, frames) of the runs
    pos = 0
    while pos < n:
        dec = XbusStreamDecoder(keep_rejects=True)
        base = fed = pos
        handed = False
        j = int(np.searchsorted(ends, fed, side="right"))
        while j < len(ends):
            x = int(ends[j])
            _decoder_pass(dec, base, data[fed:x], out, final=False)
            fed = x
            last = out.frames[-1] if out.frames else None
            if (dec.buffered_bytes == 0 and last is not None and last.offset >= base
                    and last.offset + (6 if len(last.data) > 254 else 4) + len(last.data) + 1 == x
                    and bool(is_frame[x])):
                run = is_frame[x:n - flen + 1:flen]
                count = int(np.argmin(run)) if not run.all() else len(run)
                if count >= RUN_MIN_FRAMES:
                    handed = True
                    break
            j = int(np.searchsorted(ends, fed, side="right"))
        if not handed:
            _decoder_pass(dec, base, data[fed:], out, final=True)
            _close_decoder(dec, base, out)
            break
        _close_decoder(dec, base, out)
        row0 = sum(c for _, c in blocks)
        blocks.append((fed, count))
        out.mt.extend(range(row0, row0 + count))
        pos = fed + count * flen
    if blocks:
        out.payloads = np.concatenate([arr[s:s + c * flen].reshape(c, flen)[:, len(head):-1] for s, c in blocks])
        out.row_offsets = np.concatenate([s + flen * np.arange(c, dtype=np.int64) for s, c in blocks])
    return out
