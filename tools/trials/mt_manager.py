"""MT Manager's ASCII export of an MTi recording, read into the samples the Xbus capture would have given.

The export (``File > Export`` in Xsens MT Manager, a ``.txt``): header lines beginning ``//`` (``// Update Rate:
100.0Hz``, ``// Filter Profile: ...``, ``// Firmware Version: ...``), then one line naming the columns, then one
line per MTData2 message, its values in those columns, tab separated (comma and semicolon exports read as
well); a value the message did not carry is an empty field. The columns read, by MT Manager's names:

- ``PacketCounter``, ``SampleTimeFine`` (10 kHz ticks): required, as in a capture; each sample is placed on the
  timeline by the driver's ``SampleTimeUnwrapper`` (wraps, gaps and clock jumps as the driver handles them);
- the orientation: ``Quat_q0`` .. ``Quat_q3``, or ``Roll``, ``Pitch``, ``Yaw`` (deg; ``Euler_X`` .. ``Euler_Z``
  in older exports);
- ``Acc_X`` .. (m/s^2), ``Gyr_X`` .. (rad/s), ``Mag_X`` .. (normalised), ``FreeAcc_E``/``_N``/``_U`` (or
  ``_X``/``_Y``/``_Z``, m/s^2), ``StatusWord`` (or ``Status``): as the MTi sends them, in its sensor frame and its
  local frame;
- ``UTC_Nano``, ``UTC_Year``, ``UTC_Month``, ``UTC_Day``, ``UTC_Hour``, ``UTC_Minute``, ``UTC_Second``,
  ``UTC_Valid``: the UtcTime packet's fields, used as a capture's are.

Each line becomes the MTData2 packets the device sent (float values, the local frame's XDI bits) and goes
through the driver's ``imu_sample_from_mtdata2``, so the conversions to NED/FRD are the driver's own. The
local frame is ENU (the MTi's default) unless a header line says otherwise (``// Coordinate system: NED``)
or the free acceleration's column names do (``FreeAcc_N``, ``_E``, ``_D``: NED). Other columns (``Mat[1][1]``,
``Temperature``, ...) are ignored and listed in ``ignored_columns``. The values are as printed: their
precision is the export's decimals (MT Manager's default 6), not the float32 of a capture.

A file that is not such an export is refused with a ``TrialInputError`` naming the file, the line and what was
expected; a line that does not read (a number that is not one, fields missing, a message without SampleTimeFine
or an orientation) is skipped and counted, its line kept in ``rejects``.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Sequence
from datetime import date
from pathlib import Path

from drivers.xbus import (
    SAMPLE_TIME_FINE_HZ,
    CoordSys,
    DataId,
    MtData2Packet,
    SampleTimeUnwrapper,
    XbusError,
    imu_sample_from_mtdata2,
    xdi,
)
from tools.trials.readers import (
    _DAY_S,
    _UTC_TIME,
    MAX_REJECTS_KEPT,
    MtiCapture,
    TrialInputError,
    _looks_like_text,
    _utc_of,
    read_mti_capture,
)

HEADER_PREFIX = "//"
REQUIRED_COLUMNS = ("PacketCounter", "SampleTimeFine")
QUAT_COLUMNS = ("Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3")
EULER_COLUMNS = (("Roll", "Pitch", "Yaw"), ("Euler_X", "Euler_Y", "Euler_Z"))
VECTOR_COLUMNS = {DataId.ACCELERATION: ("Acc_X", "Acc_Y", "Acc_Z"), DataId.RATE_OF_TURN: ("Gyr_X", "Gyr_Y", "Gyr_Z"),
                  DataId.MAGNETIC_FIELD: ("Mag_X", "Mag_Y", "Mag_Z")}
# the free acceleration's names say the local frame; _X, _Y, _Z leave it to the header (or ENU)
FREE_ACC_COLUMNS = {("FreeAcc_E", "FreeAcc_N", "FreeAcc_U"): CoordSys.ENU,
                    ("FreeAcc_N", "FreeAcc_E", "FreeAcc_D"): CoordSys.NED,
                    ("FreeAcc_N", "FreeAcc_W", "FreeAcc_U"): CoordSys.NWU,
                    ("FreeAcc_X", "FreeAcc_Y", "FreeAcc_Z"): None}
STATUS_COLUMNS = ("StatusWord", "Status")
UTC_COLUMNS = ("UTC_Nano", "UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour", "UTC_Minute", "UTC_Second", "UTC_Valid")
SEPARATORS = ("\t", ",", ";")
DEFAULT_COORD = CoordSys.ENU  # the MTi's local frame as it ships
_RATE_LINE = re.compile(r"^//\s*Update Rate:\s*([0-9.]+)\s*Hz", re.IGNORECASE)
_COORD_LINE = re.compile(r"^//\s*Coordinate system:\s*(ENU|NED|NWU)\b", re.IGNORECASE)
HEAD_BYTES = 4096  # what is looked at to tell an export from a capture


def looks_like_mt_manager_text(head: bytes) -> bool:
    """Whether a file beginning with ``head`` is MT Manager's ASCII export: text, with a ``//`` header line or
    a column line naming PacketCounter or SampleTimeFine."""
    if not _looks_like_text(head):
        return False
    lines = head.decode("ascii", errors="replace").splitlines()
    return any(ln.lstrip().startswith(HEADER_PREFIX) or any(c in ln for c in REQUIRED_COLUMNS) for ln in lines[:50])


def read_mti(path: str | Path, *, rate_hz: float) -> MtiCapture:
    """The MTi's samples from a raw Xbus capture or MT Manager's ASCII export, told apart by their content (not
    their name): an export is text with MT Manager's header or column names, anything else a capture."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            head = f.read(HEAD_BYTES)
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the MTi recording: {e.strerror}") from None
    if looks_like_mt_manager_text(head):
        return read_mt_manager_text(p, rate_hz=rate_hz)
    return read_mti_capture(p, rate_hz=rate_hz)


def _columns(names: Sequence[str], want: Sequence[str]) -> list[int] | None:
    return [names.index(w) for w in want] if all(w in names for w in want) else None


def read_mt_manager_text(path: str | Path, *, rate_hz: float) -> MtiCapture:
    """The samples of an MT Manager ASCII export (module docstring). ``rate_hz``: the output rate when the header
    has no ``// Update Rate:`` line (the config's ``sensors.ahrs.rate_hz``)."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the MT Manager export: {e.strerror}") from None
    lines = text.splitlines()
    rate, source = float(rate_hz), "config"
    coord_header: CoordSys | None = None
    k = 0
    while k < len(lines) and (not lines[k].strip() or lines[k].lstrip().startswith(HEADER_PREFIX)):
        ln = lines[k].strip()
        if m := _RATE_LINE.match(ln):
            try:
                rate, source = float(m.group(1)), "export"
            except ValueError:
                raise TrialInputError(f"{p}: line {k + 1}: update rate {m.group(1)!r}: a number of Hz "
                                      "expected") from None
        elif m := _COORD_LINE.match(ln):
            coord_header = CoordSys[m.group(1).upper()]
        k += 1
    if k >= len(lines):
        raise TrialInputError(f"{p}: line {k + 1}: expected MT Manager's column line (PacketCounter, SampleTimeFine, "
                              "Quat_q0 ... or Roll, Pitch, Yaw, ...) after the '//' header; the file ends")
    head_line = lines[k]
    sep = max(SEPARATORS, key=head_line.count)
    names = [c.strip() for c in head_line.split(sep)]
    line_no = k + 1
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    quat = _columns(names, QUAT_COLUMNS)
    euler = next((c for c in (_columns(names, e) for e in EULER_COLUMNS) if c is not None), None)
    if missing or (quat is None and euler is None):
        what = missing + ([] if quat is not None or euler is not None else
                          ["an orientation (Quat_q0..Quat_q3, or Roll, Pitch, Yaw)"])
        shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
        raise TrialInputError(f"{p}: line {line_no}: the column line ({shown}) lacks {', '.join(what)}: expected "
                              "MT Manager's ASCII export of the MTi's SampleTimeFine, PacketCounter and orientation")
    if not (math.isfinite(rate) and rate > 0):
        raise TrialInputError(f"{p}: output rate {rate!r} Hz: a positive rate is expected")
    free_cols, coord_names = None, None
    for cols, c in FREE_ACC_COLUMNS.items():
        got = _columns(names, cols)
        if got is not None:
            free_cols, coord_names = got, c
            break
    if coord_header is not None and coord_names is not None and coord_header is not coord_names:
        raise TrialInputError(f"{p}: line {line_no}: the header says the local frame is {coord_header.name} but the "
                              f"free acceleration's columns are {coord_names.name}'s: expected one frame")
    coord = coord_header or coord_names or DEFAULT_COORD
    i_counter, i_stf = names.index("PacketCounter"), names.index("SampleTimeFine")
    vectors = [(xdi(t), c) for t, cols in VECTOR_COLUMNS.items() if (c := _columns(names, cols)) is not None]
    if free_cols is not None:
        vectors.append((xdi(DataId.FREE_ACCELERATION, coord=coord), free_cols))
    orient = ((xdi(DataId.QUATERNION, coord=coord), quat) if quat is not None
              else (xdi(DataId.EULER_ANGLES, coord=coord), euler))
    i_status = next((names.index(c) for c in STATUS_COLUMNS if c in names), None)
    utc_cols = _columns(names, UTC_COLUMNS)
    used = {i_counter, i_stf, *orient[1], *(i for _, c in vectors for i in c), *(utc_cols or ())}
    if i_status is not None:
        used.add(i_status)
    unwrapper = SampleTimeUnwrapper(period_ticks=round(SAMPLE_TIME_FINE_HZ / rate))  # as read_mti_capture's
    out = MtiCapture(path=p, samples=[], rate_hz=rate, rate_source=source, output_config=[], utc_of_day_s=[],
                     utc_date=None, source="mt-manager-text",
                     ignored_columns=[n for i, n in enumerate(names) if i not in used and n])
    day0: int | None = None
    n_cols = len(names)

    def reject(why: str, line: int) -> None:
        out.skipped[f"mti: export line skipped: {why}"] += 1
        if len(out.rejects) < MAX_REJECTS_KEPT:
            out.rejects.append((why, line))

    for j in range(k + 1, len(lines)):
        raw = lines[j]
        if not raw.strip():
            continue
        if raw.lstrip().startswith(HEADER_PREFIX):
            reject("a '//' line among the data", j + 1)
            continue
        fields = [f.strip() for f in raw.split(sep)]
        if len(fields) < n_cols:
            reject("fewer fields than the column line names", j + 1)
            continue
        try:
            stf, counter = fields[i_stf], fields[i_counter]
            packets = [MtData2Packet(xdi(DataId.SAMPLE_TIME_FINE), int(stf))] if stf else []
            if counter:
                packets.append(MtData2Packet(xdi(DataId.PACKET_COUNTER), int(counter) & 0xFFFF))
            values = [fields[i] for i in orient[1]]
            if all(values):
                packets.append(MtData2Packet(orient[0], tuple(float(v) for v in values)))
            for x, cols in vectors:
                values = [fields[i] for i in cols]
                if all(values):
                    packets.append(MtData2Packet(x, tuple(float(v) for v in values)))
            if i_status is not None and fields[i_status]:
                packets.append(MtData2Packet(xdi(DataId.STATUS_WORD), int(fields[i_status]) & 0xFFFFFFFF))
            utc_raw = None
            if utc_cols is not None and all(fields[i] for i in utc_cols):
                u = [int(fields[i]) for i in utc_cols]
                try:
                    utc_raw = _UTC_TIME.pack(*u)
                except struct.error:
                    utc_raw = None  # a field out of its packet's range: no valid UTC, as a capture's would give
        except ValueError:
            reject("a value is not a number", j + 1)
            continue
        try:
            s = imu_sample_from_mtdata2(packets, unwrapper)
        except XbusError:
            reject("no SampleTimeFine or no orientation", j + 1)
            continue
        out.samples.append(s)
        got = _utc_of(utc_raw) if utc_raw is not None else None
        if got is None:
            out.utc_of_day_s.append(math.nan)
            continue
        day, tod = got
        if day0 is None:
            day0 = day
            out.utc_date = date.fromordinal(day).isoformat()
        out.utc_of_day_s.append((day - day0) * _DAY_S + tod)
    if not out.samples:
        first = out.rejects[0] if out.rejects else None
        where = f"line {first[1]}: {first[0]}" if first else f"line {line_no + 1}: no data line"
        raise TrialInputError(f"{p}: {where}: expected lines of the columns' values after the column line "
                              f"(line {line_no})")
    for name, n in (("wraps", unwrapper.wraps), ("jumps", unwrapper.jumps),
                    ("backward_jumps", unwrapper.backward_jumps)):
        if n:
            out.skipped[f"mti: SampleTimeFine {name} (placed by the counter, as the driver does)"] = n
    return out
