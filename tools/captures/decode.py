"""Raw captures from a misbehaving cable decoded into samples, with what was wrong with the rest: Xbus (the
MTi) and NMEA (the GPS), each through the drivers' own stream decoders.

Input formats, detected from the content (``detect_format``):

- **hex dump**: every line that is not blank or a ``#`` comment is hex bytes (spaces optional), one
  frame or sentence per line, e.g. ``FA FF 30 00 D1``. Each line is judged on its own: a line holding
  a cut frame counts as truncated, never merged with the next line;
- **NMEA text** (``nmea`` only): sentences as a receiver sends them; ``#`` comment lines (as in gpsd's
  captures) are skipped and counted;
- **binary**: the raw byte stream, as ``cat /dev/ttyUSB0 > capture.bin`` records it.

``decode_nmea`` and ``decode_xbus`` hand each record, in stream order, to a callback: the decoded samples
(``fix`` for NMEA, built from each epoch's GGA/RMC/VTG; ``frame`` for Xbus, MTData2 decoded to MT Manager's
names, with ``ned`` also the ``ImuSample`` the driver would make), each rejected sentence or frame
(``reject``: reason and raw bytes), and return the counts: frames, good, bad checksums, truncated, (NMEA:
malformed), garbage bytes. ``json_line`` and ``text_line`` render a record (NaN as ``null`` in JSON).
A file that cannot be read, or is empty, is a ``CaptureError``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

from drivers.nmea import (
    GgaSentence,
    GpsFixCombiner,
    NmeaCounters,
    NmeaStreamDecoder,
    RmcSentence,
    Sentence,
    VtgSentence,
)
from drivers.vocab.messages import GpsFix
from drivers.xbus import (
    MID,
    SampleTimeUnwrapper,
    XbusCounters,
    XbusError,
    XbusFrame,
    XbusStreamDecoder,
    decode_error,
    decode_mtdata2,
    imu_sample_from_mtdata2,
    mtdata2_as_dict,
)
from tools.errors import InputError

PROTOCOLS = ("xbus", "nmea")
_HEX_LINE = re.compile(rb"^\s*(?:[0-9A-Fa-f]{2}\s*)+$")

Emit = Callable[[dict[str, Any]], None]


class CaptureError(InputError):
    """A capture file that cannot be decoded at all: missing, unreadable, a folder, empty."""


# --------------------------------------------------------------------------------------------------
# Input
# --------------------------------------------------------------------------------------------------


def read_capture(path: Path) -> bytes:
    """The file's bytes; CaptureError when there are none to decode."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CaptureError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise CaptureError(f"{path}: is a directory, not a capture file") from None
    except OSError as e:
        raise CaptureError(f"{path}: cannot read ({e.strerror or e})") from None
    if not data:
        raise CaptureError(f"{path}: empty file, nothing to decode")
    return data


def _content_lines(data: bytes) -> list[tuple[int, bytes]]:
    """(1-based line number, line) of the lines that are neither blank nor ``#`` comments."""
    return [(i, ln) for i, ln in enumerate(data.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith(b"#")]


def detect_format(data: bytes, protocol: str) -> str:
    """``hex``, ``text`` (NMEA only) or ``binary``."""
    lines = _content_lines(data)
    if lines and all(_HEX_LINE.match(ln) for _, ln in lines):
        return "hex"
    if protocol == "nmea" and b"$" in data:
        return "text"
    return "binary"


def _chunks(data: bytes, fmt: str) -> Iterator[tuple[int, bytes]]:
    """(line number or 0, bytes) in stream order. Text and binary go through line by line (so rejects
    and samples come out interleaved in stream order); a hex dump, one decoded line at a time."""
    if fmt == "hex":
        for n, ln in _content_lines(data):
            yield n, bytes.fromhex(ln.decode("ascii"))
    else:
        for n, ln in enumerate(data.splitlines(keepends=True), 1):
            yield n, ln


def _clean(v: Any) -> Any:
    """JSON-safe: NaN and inf to null, tuples to lists, bytes to hex, dates to ISO."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (bytes, bytearray)):
        return v.hex()
    if hasattr(v, "isoformat"):
        return v.isoformat()
    return v


def json_line(record: dict[str, Any]) -> str:
    """A record as one JSON line (NaN and inf as null, bytes as hex)."""
    return json.dumps(_clean(record), allow_nan=False)


# --------------------------------------------------------------------------------------------------
# NMEA
# --------------------------------------------------------------------------------------------------


def _raw_text(raw: bytes) -> str:
    return raw.decode("ascii", errors="backslashreplace")


def _fmt(v: float, spec: str) -> str:
    return format(v, spec) if math.isfinite(v) else "-"


def _utc_text(utc_s: float) -> str:
    if not math.isfinite(utc_s):
        return "--:--:--"
    h, rem = divmod(utc_s, 3600.0)
    m, s = divmod(rem, 60.0)
    return f"{int(h):02d}:{int(m):02d}:{s:05.2f}"


def _sentence_dict(s: Sentence) -> dict[str, Any]:
    if isinstance(s, (GgaSentence, RmcSentence, VtgSentence)):
        return {"type": "sentence", "sentence": type(s).__name__.removesuffix("Sentence").upper(), **s._asdict()}
    return {"type": "sentence", "sentence": s.address, "fields": list(s.fields)}


def _fix_row(f: dict[str, Any]) -> str:
    return (f"{_utc_text(f['utc_time_s']):>11} {_fmt(f['lat_deg'], '13.8f')} {_fmt(f['lon_deg'], '14.8f')} "
            f"{_fmt(f['alt_m'], '8.2f')} {f['fix_quality']:>2d} {f['num_sats']:>4d} {_fmt(f['hdop'], '5.2f')} "
            f"{_fmt(f['speed_mps'], '9.3f')} {_fmt(f['course_deg'], '10.2f')}")


def decode_nmea(data: bytes, fmt: str, emit: Emit, *, sentences: bool = False) -> dict[str, int]:
    """The NMEA records of a capture to ``emit`` in stream order (fixes; with ``sentences`` every sentence too);
    the counts."""
    total = NmeaCounters()
    comb = GpsFixCombiner()
    stream = NmeaStreamDecoder(keep_rejects=True)
    n = {"fixes": 0, "valid_fixes": 0, "comment_lines": 0}

    def fixes_out(fixes: list[GpsFix]) -> None:
        for fix in fixes:
            n["fixes"] += 1
            n["valid_fixes"] += fix.valid
            emit({"type": "fix", **asdict(fix), "valid": fix.valid})

    def report(line_no: int, dec: NmeaStreamDecoder, got: list[Sentence]) -> None:
        for reason, raw in dec.rejects:
            emit({"type": "reject", "line": line_no, "reason": reason, "raw": _raw_text(raw)})
        dec.rejects.clear()
        for s in got:
            if sentences:
                emit({"line": line_no, **_sentence_dict(s)})
            # a capture has no navigation timeline: t_s is the receiver's UTC time of day
            t = s.utc_time_s if isinstance(s, (GgaSentence, RmcSentence)) and s.utc_time_s is not None else math.nan
            fixes_out(comb.push(s, t))

    for line_no, chunk in _chunks(data, fmt):
        if fmt == "text" and chunk.lstrip().startswith(b"#"):
            n["comment_lines"] += 1
            continue
        if fmt == "hex":
            dec = NmeaStreamDecoder(keep_rejects=True)  # each line judged alone
            got = dec.feed(chunk)
            got += dec.finish()
            report(line_no, dec, got)
            _add(total, dec.counters)
        else:
            report(line_no, stream, stream.feed(chunk))
    if fmt != "hex":
        report(0, stream, stream.finish())
        _add(total, stream.counters)
    fixes_out(comb.flush())
    counts = {"frames": total.sentences, "good": total.good, "bad_checksum": total.bad_checksum,
              "truncated": total.truncated, "malformed": total.malformed, "garbage_bytes": total.garbage_bytes,
              "fixes": n["fixes"], "valid_fixes": n["valid_fixes"]}
    if fmt == "text":
        counts["comment_lines"] = n["comment_lines"]
    return counts


def _add(total: Any, c: Any) -> None:
    for k in c.__dataclass_fields__:
        setattr(total, k, getattr(total, k) + getattr(c, k))


# --------------------------------------------------------------------------------------------------
# Xbus
# --------------------------------------------------------------------------------------------------


def _frame_dict(frame: XbusFrame, unwrapper: SampleTimeUnwrapper | None) -> dict[str, Any]:
    d: dict[str, Any] = {"type": "frame", "offset": frame.offset, "mid": f"0x{frame.mid:02X}", "name": frame.name}
    if frame.mid == MID.MT_DATA2:
        try:
            packets = decode_mtdata2(frame.data)
        except XbusError as e:
            d["error"] = str(e)
            d["data"] = frame.data.hex()
            return d
        d["packets"] = mtdata2_as_dict(packets)
        if unwrapper is not None:
            try:
                d["imu"] = asdict(imu_sample_from_mtdata2(packets, unwrapper))
            except XbusError as e:
                d["imu_error"] = str(e)
    elif frame.mid == MID.ERROR and frame.data:
        try:
            code, text = decode_error(frame.data)
            d["error_code"], d["error"] = code, text
        except XbusError as e:
            d["error"] = str(e)
    elif frame.data:
        d["data"] = frame.data.hex()
    return d


def _frame_line(d: dict[str, Any]) -> str:
    where = f"line {d['line']}" if "line" in d else str(d["offset"])
    head = f"{where:>10} {d['name']:<24}"
    if "packets" in d:
        parts = []
        for k, v in d["packets"].items():
            if isinstance(v, (tuple, list)):
                v = "(" + ", ".join(f"{x:.6g}" for x in v) + ")"
            elif isinstance(v, float):
                v = f"{v:.6g}"
            parts.append(f"{k}={v}")
        return head + " " + " ".join(parts)
    if "error" in d:
        return head + f" ERROR {d['error']}"
    return head + (f" data={d['data']}" if "data" in d else "")


def decode_xbus(data: bytes, fmt: str, emit: Emit, *, ned: bool = False) -> dict[str, int]:
    """The Xbus records of a capture to ``emit`` in stream order (frames; with ``ned`` each MTData2 also as the
    driver's ImuSample); the counts."""
    total = XbusCounters()
    unwrapper = SampleTimeUnwrapper() if ned else None
    mtdata2 = malformed = 0

    def report(line_no: int | None, dec: XbusStreamDecoder, frames: list[XbusFrame]) -> None:
        nonlocal mtdata2, malformed
        for reason, offset, raw in dec.rejects:
            at = {"line": line_no} if line_no is not None else {}
            emit({"type": "reject", **at, "offset": offset, "reason": reason, "raw": raw.hex()})
        dec.rejects.clear()
        for f in frames:
            d = _frame_dict(f, unwrapper)
            if line_no is not None:
                d["line"] = line_no
            if f.mid == MID.MT_DATA2:
                mtdata2 += 1
                malformed += "error" in d
            emit(d)

    if fmt == "hex":
        for line_no, chunk in _chunks(data, fmt):
            dec = XbusStreamDecoder(keep_rejects=True)
            frames = dec.feed(chunk)
            frames += dec.finish()
            report(line_no, dec, frames)
            _add(total, dec.counters)
    else:
        dec = XbusStreamDecoder(keep_rejects=True)
        step = 4096
        for i in range(0, len(data), step):
            report(None, dec, dec.feed(data[i : i + step]))
        report(None, dec, dec.finish())
        _add(total, dec.counters)
    return {**total.as_dict(), "mtdata2": mtdata2, "malformed_mtdata2": malformed}


# --------------------------------------------------------------------------------------------------
# The whole capture, and its records as text
# --------------------------------------------------------------------------------------------------


def decode_capture(path: Path, protocol: str, emit: Emit, *, sentences: bool = False,
                   ned: bool = False) -> dict[str, Any]:
    """Read, detect the format and decode a capture; the ``counts`` record (protocol, format, file, counts)."""
    if protocol not in PROTOCOLS:
        raise CaptureError(f"protocol {protocol!r}: one of {', '.join(PROTOCOLS)}")
    data = read_capture(path)
    fmt = detect_format(data, protocol)
    if protocol == "nmea":
        counts = decode_nmea(data, fmt, emit, sentences=sentences)
    else:
        counts = decode_xbus(data, fmt, emit, ned=ned)
    return {"type": "counts", "protocol": protocol, "format": fmt, "file": str(path), **counts}


def no_frame_hint(path: Path, protocol: str) -> str:
    """When nothing decoded: the other protocol, if the file looks like it (else "")."""
    data = path.read_bytes()
    if protocol == "xbus" and b"$" in data and b"\xfa" not in data:
        return " (the file looks like NMEA text: try `hrc-auv decode nmea`)"
    if protocol == "nmea" and b"\xfa\xff" in data:
        return " (the file holds Xbus preambles: try `hrc-auv decode xbus`)"
    return ""


def header(protocol: str) -> str:
    """The text table's header line."""
    if protocol == "nmea":
        return (f"{'utc':>11} {'lat_deg':>13} {'lon_deg':>14} {'alt_m':>8} {'q':>2} {'sats':>4} "
                f"{'hdop':>5} {'speed_mps':>9} {'course_deg':>10}")
    return f"{'offset':>10} {'message':<24} contents"


def text_line(protocol: str, record: dict[str, Any]) -> str:
    """A record as the text table shows it."""
    kind = record.get("type")
    if kind == "reject" and protocol == "nmea":
        return f"  line {record['line']}: rejected, {record['reason']}: {record['raw'][:90]}"
    if kind == "reject":
        where = f"line {record['line']}" if "line" in record else f"offset {record['offset']}"
        return f"  {where}: rejected, {record['reason']}: {bytes.fromhex(record['raw'])[:40].hex(' ')}"
    if kind == "sentence":
        return f"  line {record['line']}: {({k: v for k, v in record.items() if k != 'line'})}"
    if kind == "fix":
        return _fix_row(record)
    if kind == "counts":
        counts = {k: v for k, v in record.items() if k not in ("type", "protocol", "format", "file")}
        return (f"{record['file']} ({record['protocol']}, {record['format']}): "
                + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return _frame_line(record)
